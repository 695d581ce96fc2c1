#!/usr/bin/env bash
# End-to-end check of the Docker Compose deployment (deploy/docker-compose.yml), run by CI:
#   1. builds the release binaries (cargo build --release, without the tests' kill points);
#   2. stages the image context and builds essg:latest, building the debootstrap base image
#      first when it is missing (scripts/docker-image.sh, scripts/docker-base.sh);
#   3. starts router, cache builder, learner and ESSG_ACTORS actors (default 2) in fresh
#      host folders under $ESSG_CACHE_DIR/compose-check, waits for the learner to exit
#      (at most ESSG_COMPOSE_TIMEOUT seconds, default 600; an actor that exits first fails
#      at once), stops the actors (SIGTERM: each must exit with status 0), and always runs
#      compose down (the logs are kept in $ESSG_CACHE_DIR/compose-check/compose.log);
#   4. checks the run's metrics.csv: one row per configured block, Dist/actors >= ESSG_ACTORS
#      in the last block, Dist/dropped_chunks 0, Rollout/score a finite number;
#   5. runs `up` again on the same run folder: the learner (--resume-or-start) resumes the
#      finished run at its last block and exits 0 without new rows;
#   6. prints a summary of `name: value unit` lines.
# ESSG_COMPOSE_SECURE=1 runs the secured variant instead (deploy/docker-compose.secure.yml
# over the plain file: certificates and configs from scripts/make-certs.sh, QUIC (TLS 1.3), users and
# access control at the router) and also checks that the learner went through
# quic/router:7447.
# Works with either `docker compose` (v2 plugin) or `docker-compose` (Debian's v1 package,
# installed with apt-get when neither exists). Exits non-zero with a message on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO="$(pwd)"

log() { printf '[compose-check] %s\n' "$*" >&2; }
die() { log "FAILED: $*"; exit 1; }

bash scripts/setup.sh
source scripts/env.sh

ACTORS="${ESSG_ACTORS:-2}"
TIMEOUT="${ESSG_COMPOSE_TIMEOUT:-600}"
SECURE="${ESSG_COMPOSE_SECURE:-0}"
RUN_NAME=compose
CONFIG=deploy/compose.toml
FILES=(-f deploy/docker-compose.yml)
if [ "$SECURE" = 1 ]; then
    PROJECT="${ESSG_COMPOSE_PROJECT:-essg-check-secure}"
    WORK="$ESSG_CACHE_DIR/compose-check-secure"
    FILES+=(-f deploy/docker-compose.secure.yml)
else
    PROJECT="${ESSG_COMPOSE_PROJECT:-essg-check}"
    WORK="$ESSG_CACHE_DIR/compose-check"
fi

command -v docker >/dev/null 2>&1 || die "docker is not installed"
docker info >/dev/null 2>&1 || die "the Docker Engine does not answer (is dockerd running?)"
if docker compose version >/dev/null 2>&1; then
    COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null 2>&1; then
    COMPOSE=(docker-compose)
else
    [ "$(id -u)" = 0 ] || die "neither 'docker compose' nor 'docker-compose' is installed"
    log "installing docker-compose (Debian package)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq docker-compose >/dev/null
    COMPOSE=(docker-compose)
fi
log "using: ${COMPOSE[*]} ($("${COMPOSE[@]}" version --short 2>/dev/null || echo '?'))"
dc() { "${COMPOSE[@]}" -p "$PROJECT" "${FILES[@]}" "$@"; }

summary=()
add() { summary+=("$1: $2 $3"); }

# 1. Binaries.
t=$(date +%s)
# The release build of the image's binaries: without the kill points of the fault-injection
# tests (the `failpoints` feature, which the workspace's test build turns on), as
# scripts/slurm-check.sh builds its binaries.
cargo build --release --locked -p essg-learner -p essg-actor -p essg-router -p essg-cache
add compose_cargo_build_seconds $(( $(date +%s) - t )) s

# 2. Images (the base image only when missing).
t=$(date +%s)
if docker image inspect "${ESSG_BASE_IMAGE:-essg-base:bookworm}" >/dev/null 2>&1; then
    add docker_base_seconds 0 s
else
    out=$(bash scripts/docker-base.sh) || die "building the base image (scripts/docker-base.sh)"
    add docker_base_seconds "$(echo "$out" | awk '/^docker_base_seconds:/ {print $2}')" s
fi
out=$(bash scripts/docker-image.sh) || die "building the image (scripts/docker-image.sh)"
add docker_image_seconds "$(echo "$out" | awk '/^docker_image_seconds:/ {print $2}')" s
add docker_image_mb "$(echo "$out" | awk '/^docker_image_mb:/ {print $2}')" MB

# 3. The deployment, in fresh host folders.
rm -rf "$WORK"
mkdir -p "$WORK/cache" "$WORK/runs"
if [ "$SECURE" = 1 ]; then
    bash scripts/make-certs.sh "$WORK/certs" --mount /certs >/dev/null || die "scripts/make-certs.sh failed"
    export ESSG_COMPOSE_CERTS="$WORK/certs"
fi
export ESSG_COMPOSE_CACHE="$WORK/cache" ESSG_COMPOSE_RUNS="$WORK/runs" ESSG_RUN_NAME="$RUN_NAME" ESSG_ACTORS="$ACTORS"
RUN="$WORK/runs/$RUN_NAME"
LOGS="$WORK/compose.log"
cleanup() {
    local rc=$?
    dc logs --no-color --timestamps >"$LOGS" 2>&1 || true
    log "compose down (logs: $LOGS)"
    dc down --remove-orphans --timeout 30 >/dev/null 2>&1 || log "compose down failed"
    if [ "$rc" != 0 ]; then
        log "last lines of the logs:"
        tail -n 40 "$LOGS" >&2 || true
    fi
}
trap cleanup EXIT
dc down --remove-orphans --timeout 10 >/dev/null 2>&1 || true

t=$(date +%s)
log "compose up: router, cache, learner, $ACTORS actors (timeout ${TIMEOUT} s)"
dc up -d --scale actor="$ACTORS" || die "compose up failed"
cid=$(dc ps -q learner)
[ -n "$cid" ] || die "no learner container after compose up"
while :; do
    state=$(docker inspect -f '{{.State.Status}}' "$cid")
    if [ "$state" = exited ] || [ "$state" = dead ]; then break; fi
    # Actors run until compose down: one that exits before the learner is a failure.
    for a in $(dc ps -q actor); do
        st=$(docker inspect -f '{{.State.Status}} {{.State.ExitCode}} {{.Name}}' "$a")
        case "$st" in exited*|dead*) die "actor ${st##* } exited before the learner (status $(echo "$st" | cut -d' ' -f2))";; esac
    done
    [ $(( $(date +%s) - t )) -lt "$TIMEOUT" ] || die "the learner did not exit within $TIMEOUT s"
    sleep 2
done
compose_seconds=$(( $(date +%s) - t ))
rc=$(docker inspect -f '{{.State.ExitCode}}' "$cid")
[ "$rc" = 0 ] || die "the learner exited with status $rc"
running=$(dc ps -q actor | xargs -r docker inspect -f '{{.State.Status}}' | grep -c '^running$' || true)
[ "$running" = "$ACTORS" ] || die "$running of $ACTORS actors still running when the learner exited"
add compose_seconds "$compose_seconds" s
# The actors run until compose stops them: SIGTERM must end each one cleanly (status 0).
t=$(date +%s)
dc stop --timeout 30 >/dev/null 2>&1 || die "compose stop failed"
add compose_stop_seconds $(( $(date +%s) - t )) s
for a in $(dc ps -q actor); do
    st=$(docker inspect -f '{{.State.ExitCode}} {{.Name}}' "$a")
    [ "${st%% *}" = 0 ] || die "actor ${st#* } ended with status ${st%% *} on SIGTERM"
done
add compose_actors_stopped_cleanly "$running" actors

# 4. The run's metrics.
csv="$RUN/metrics.csv"
[ -f "$csv" ] || die "$csv does not exist"
want=$(awk -F= '/^\[/ {s=$0} s=="[train]" && $1 ~ /^blocks *$/ {gsub(/[ "]/, "", $2); print $2}' "$CONFIG")
[ -n "$want" ] || die "no train.blocks in $CONFIG"
col() { awk -F, -v n="$1" 'NR==1 {for (i=1; i<=NF; i++) if ($i==n) print i}' "$csv"; }
c_actors=$(col Dist/actors) c_drop=$(col Dist/dropped_chunks) c_score=$(col Rollout/score) c_sec=$(col Block/seconds) c_sps=$(col Block/steps_per_s)
[ -n "$c_actors" ] && [ -n "$c_drop" ] && [ -n "$c_score" ] || die "$csv lacks Dist/actors, Dist/dropped_chunks or Rollout/score"
rows=$(( $(wc -l <"$csv") - 1 ))
[ "$rows" = "$want" ] || die "$csv has $rows block rows, $CONFIG asks for $want"
last=$(tail -n 1 "$csv")
field() { echo "$last" | cut -d, -f"$1"; }
actors=$(field "$c_actors") score=$(field "$c_score")
awk -v a="$actors" -v n="$ACTORS" 'BEGIN {exit !(a != "" && a + 0 >= n + 0)}' || die "Dist/actors is ${actors:-empty} in the last block, expected >= $ACTORS"
dropped=$(awk -F, -v c="$c_drop" 'NR>1 {s += $c} END {print s + 0}' "$csv")
[ "$dropped" = 0 ] || die "Dist/dropped_chunks: $dropped chunks dropped"
[[ "$score" =~ ^-?[0-9]+(\.[0-9]+)?([eE][-+]?[0-9]+)?$ ]] || die "Rollout/score of the last block is not a finite number: '${score}'"
add compose_blocks "$rows" blocks
add compose_last_block_actors "$actors" actors
add compose_dropped_chunks "$dropped" chunks
add compose_last_block_score "$score" node_recall
add compose_block_seconds_mean "$(awk -F, -v c="$c_sec" 'NR>1 {s += $c; n++} END {printf "%.2f", s / n}' "$csv")" s
add compose_steps_per_s_last "$(field "$c_sps")" steps/s

# 5. `up` again on the same run folder resumes it (--resume-or-start): the budget is spent,
# so the learner resumes at the last block, evaluates and exits 0 without new rows.
t=$(date +%s)
dc up -d --scale actor="$ACTORS" learner actor >/dev/null 2>&1 || die "the second compose up failed"
cid=$(dc ps -q learner)
while [ "$(docker inspect -f '{{.State.Status}}' "$cid")" != exited ]; do
    [ $(( $(date +%s) - t )) -lt "$TIMEOUT" ] || die "the resumed learner did not exit within $TIMEOUT s"
    sleep 1
done
[ "$(docker inspect -f '{{.State.ExitCode}}' "$cid")" = 0 ] || die "the resumed learner failed: $(docker logs "$cid" 2>&1 | tail -n 5)"
# (The logs into a variable first: `grep -q` ends the pipe early, which pipefail reports.)
out=$(docker logs "$cid" 2>&1)
grep -q "resuming /runs/$RUN_NAME at block $want" <<<"$out" || die "the second up did not resume the run at block $want: $(tail -n 5 <<<"$out")"
[ "$(( $(wc -l <"$csv") - 1 ))" = "$want" ] || die "the resumed run wrote new block rows"
add compose_resume_seconds $(( $(date +%s) - t )) s

if [ "$SECURE" = 1 ]; then
    out=$(dc logs --no-color learner 2>&1)
    grep -q 'quic/router:7447' <<<"$out" || die "the learner's log does not show the QUIC endpoint"
    summary=("${summary[@]/#compose_/compose_secure_}")
fi
log "all checks passed (run folder $RUN)"
printf '%s\n' "${summary[@]}"
