#!/usr/bin/env bash
# Builds the application image of the Docker deployment (deploy/Dockerfile) from the
# prebuilt release binaries, without a registry:
#   1. stages a build context under $ESSG_CACHE_DIR/docker/context: bin/ with essg-learner,
#      essg-actor, essg-router and essg-cache (debug info stripped), lib/ with exactly the
#      libtorch libraries these binaries load (found with ldd; symbol tables stripped,
#      symlinks resolved), nothing else;
#   2. builds the base image if missing (scripts/docker-base.sh);
#   3. docker build --build-arg BASE=essg-base:bookworm -t essg:latest.
# Build the binaries first: cargo build --release --locked -p essg-learner -p essg-actor -p essg-router
# -p essg-cache (scripts/compose-check.sh does; a test build carries the kill points).
# Environment: ESSG_IMAGE (default essg:latest), ESSG_BASE_IMAGE (default essg-base:bookworm).
# Prints `docker_image_seconds: S s` and `docker_image_mb: M MB`.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh

IMAGE="${ESSG_IMAGE:-essg:latest}"
BASE="${ESSG_BASE_IMAGE:-essg-base:bookworm}"
CTX="$ESSG_CACHE_DIR/docker/context"
BINS=(essg-learner essg-actor essg-router essg-cache)
REL="$CARGO_TARGET_DIR/release"

log() { printf '[docker-image] %s\n' "$*" >&2; }
die() { log "error: $*"; exit 1; }

t0=$(date +%s)
command -v strip >/dev/null 2>&1 || die "strip (binutils) is missing: run scripts/setup.sh"
for b in "${BINS[@]}"; do
    [ -x "$REL/$b" ] || die "$REL/$b is missing: cargo build --release --locked -p essg-learner -p essg-actor -p essg-router -p essg-cache first"
done

# Copies $1 to $2 through strip $3 unless $2 is already newer than $1.
stage() {
    local src="$1" dst="$2" how="$3"
    if [ -f "$dst" ] && [ "$dst" -nt "$src" ]; then return; fi
    strip "$how" -o "$dst.tmp" "$src"
    chmod 0755 "$dst.tmp"
    mv "$dst.tmp" "$dst"
}

mkdir -p "$CTX/bin" "$CTX/lib"
# Only what the image needs goes into the context (it is sent to the daemon whole).
find "$CTX" -mindepth 1 -maxdepth 1 ! -name bin ! -name lib -exec rm -rf {} +
find "$CTX/bin" -mindepth 1 $(printf '! -name %s ' "${BINS[@]}") -exec rm -rf {} +
for b in "${BINS[@]}"; do
    stage "$REL/$b" "$CTX/bin/$b" --strip-debug
done

# The libraries of the libtorch folder (and its CUDA runtime wheels beside it) that the
# binaries resolve through their rpath; system libraries come from the base image.
libroot="$(dirname "$LIBTORCH")"
mapfile -t libs < <(for b in "${BINS[@]}"; do ldd "$REL/$b"; done \
    | awk '$2 == "=>" && $3 ~ /^\// {print $1 " " $3}' | sort -u | grep -F " $libroot/" || true)
[ "${#libs[@]}" -gt 0 ] || die "ldd found no libtorch library in the binaries (LIBTORCH=$LIBTORCH)"
if ldd "$REL/essg-learner" | grep -q 'not found'; then die "essg-learner has unresolved libraries: $(ldd "$REL/essg-learner" | grep 'not found')"; fi
keep=()
for l in "${libs[@]}"; do
    name="${l%% *}" path="${l#* }"
    stage "$(readlink -f "$path")" "$CTX/lib/$name" --strip-unneeded
    keep+=("$name")
done
find "$CTX/lib" -mindepth 1 $(printf '! -name %s ' "${keep[@]}") -exec rm -rf {} +
log "context $CTX: bin/ $(du -sm "$CTX/bin" | cut -f1) MB (${BINS[*]}), lib/ $(du -sm "$CTX/lib" | cut -f1) MB (${keep[*]})"

bash scripts/docker-base.sh >/dev/null
log "docker build -t $IMAGE (base $BASE)"
# The classic builder: no BuildKit or buildx is needed, and --pull is never attempted.
buildlog="$ESSG_CACHE_DIR/docker/build.log"
DOCKER_BUILDKIT=0 docker build --build-arg "BASE=$BASE" -f deploy/Dockerfile -t "$IMAGE" "$CTX" >"$buildlog" 2>&1 \
    || { tail -n 30 "$buildlog" >&2; die "docker build failed (log: $buildlog)"; }
# The image this tag named before, now untagged (only images with our label are touched).
docker image prune -f --filter label=org.essg.image=app >/dev/null 2>&1 || true
docker run --rm --entrypoint /bin/sh "$IMAGE" -c 'for b in essg-learner essg-actor essg-router essg-cache; do
        ldd /opt/essg/bin/$b | grep "not found" && exit 1; done; essg-learner --version >/dev/null' \
    || die "the binaries of $IMAGE do not start (missing libraries?)"
mb=$(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f", $1/1e6}')
log "$IMAGE: $mb MB"
echo "docker_image_seconds: $(( $(date +%s) - t0 )) s"
echo "docker_image_mb: $mb MB"
