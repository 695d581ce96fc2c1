#!/usr/bin/env bash
# End-to-end check of the Slurm deployment (deploy/slurm/essg.sbatch), run by CI:
#   1. installs Slurm and munge from the distribution's packages when missing (as root);
#   2. starts munged when no munge daemon answers, and a single-node cluster on this machine
#      with its own config, state and logs under $ESSG_CACHE_DIR/slurm-check (slurmctld and
#      slurmd, 2 CPUs, the node's address 127.0.0.1, ports 16817/16818; /etc/slurm is not
#      touched);
#   3. submits the job with `sbatch --wait` (one learner and two actor tasks, overcommitted
#      on the 2 CPUs) for 2 blocks, then `scontrol requeue`s a second submission of the same
#      run folder with a budget of 4 blocks once it trained a block: the requeued job must
#      resume the run and finish it;
#   4. checks the run's metrics.csv: one row per block 0-3, Dist/actors 2 in every block,
#      a finite Rollout/score; the job logs name the resume;
#   5. stops the daemons it started (always), and prints `name: value unit` lines.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO="$(pwd)"
log() { printf '[slurm-check] %s\n' "$*" >&2; }
die() { log "FAILED: $*"; for f in "$WORK"/job-*.out "$WORK"/slurmctld.log "$WORK"/slurmd.log; do [ -f "$f" ] && { log "--- $f"; tail -n 40 "$f" >&2; }; done; exit 1; }

bash scripts/setup.sh
source scripts/env.sh
WORK="$ESSG_CACHE_DIR/slurm-check"

if ! command -v slurmctld >/dev/null 2>&1 || ! command -v slurmd >/dev/null 2>&1 || ! command -v sbatch >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
    [ "$(id -u)" = 0 ] || die "Slurm is not installed and this is not root"
    log "installing slurmctld, slurmd, slurm-client and munge (distribution packages)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge >/dev/null
fi

t0=$(date +%s)
# The binaries (nothing is rebuilt after scripts/test.sh).
cargo build --release --locked -p essg-learner -p essg-actor
BIN="$CARGO_TARGET_DIR/release"

# munge: the package's key, the daemon as the munge user.
started_munge=0
if ! munge -n </dev/null >/dev/null 2>&1; then
    [ -s /etc/munge/munge.key ] || runuser -u munge -- mungekey --create >/dev/null
    mkdir -p /run/munge && chown munge:munge /run/munge
    runuser -u munge -- /usr/sbin/munged
    started_munge=1
    for _ in $(seq 50); do munge -n </dev/null >/dev/null 2>&1 && break; sleep 0.1; done
    munge -n </dev/null >/dev/null 2>&1 || die "munged does not answer"
fi

rm -rf "$WORK" && mkdir -p "$WORK"/{state,spool,runs}
HOST=$(hostname -s)
export SLURM_CONF="$WORK/slurm.conf"
cat > "$SLURM_CONF" <<CONF
ClusterName=essgcheck
SlurmctldHost=$HOST(127.0.0.1)
SlurmctldPort=16817
SlurmdPort=16818
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$WORK/state
SlurmdSpoolDir=$WORK/spool
SlurmctldPidFile=$WORK/slurmctld.pid
SlurmdPidFile=$WORK/slurmd.pid
SlurmctldLogFile=$WORK/slurmctld.log
SlurmdLogFile=$WORK/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
KillWait=60
NodeName=essg-node NodeAddr=127.0.0.1 NodeHostname=$HOST CPUs=2 State=UNKNOWN
PartitionName=essg Nodes=essg-node Default=YES MaxTime=INFINITE State=UP
CONF
stop_daemons() {
    for p in slurmd slurmctld; do
        [ -f "$WORK/$p.pid" ] && kill "$(cat "$WORK/$p.pid")" 2>/dev/null || true
    done
    if [ "$started_munge" = 1 ]; then pkill -u munge -x munged 2>/dev/null || true; fi
}
trap stop_daemons EXIT
slurmctld -c
slurmd -N essg-node
for _ in $(seq 100); do [ "$(sinfo -h -o %T 2>/dev/null)" = idle ] && break; sleep 0.2; done
[ "$(sinfo -h -o %T)" = idle ] || die "the node did not come up: $(sinfo 2>&1)"
log "cluster up: $(sinfo -h -o '%P %D %c %T')"

RUN="$WORK/runs/essg"
sed "s#^cache = .*#cache = \"$WORK/procgen6-small.lmdb\"#" deploy/slurm/example.toml > "$WORK/example.toml"
submit() { local blocks=$1; shift; sbatch --parsable --ntasks=3 --overcommit --chdir="$REPO" --output="$WORK/job-%j.out" \
    --export=ALL,ESSG_CONFIG="$WORK/example.toml",ESSG_RUN_DIR="$RUN",ESSG_BIN="$BIN",ESSG_ACTOR_ENVS=8,ESSG_BLOCKS="$blocks",ESSG_PORT=17447 \
    "$@" deploy/slurm/essg.sbatch; }

# A first job of 2 blocks, waited for.
t=$(date +%s)
job1=$(submit 2 --wait) || die "job ${job1:-?} failed"
job1_s=$(( $(date +%s) - t ))
[ -e "$RUN/checkpoints/LATEST" ] || die "job $job1 left no checkpoint"
rows=$(( $(wc -l < "$RUN/metrics.csv") - 1 ))
[ "$rows" = 2 ] || die "job $job1: $rows metric rows, expected 2"

# A second job continues the run to 4 blocks; requeued once it trained a block of its own.
job2=$(submit 4) || die "sbatch failed"
for _ in $(seq 600); do
    [ "$(( $(wc -l < "$RUN/metrics.csv") - 1 ))" -ge 3 ] && break
    sleep 0.5
done
[ "$(( $(wc -l < "$RUN/metrics.csv") - 1 ))" -ge 3 ] || die "job $job2 trained no block"
scontrol requeue "$job2"
log "requeued job $job2 after block 2"
state=""
for _ in $(seq 1200); do
    state=$(scontrol show job "$job2" 2>/dev/null | tr ' ' '\n' | sed -n 's/^JobState=//p')
    restarts=$(scontrol show job "$job2" 2>/dev/null | tr ' ' '\n' | sed -n 's/^Restarts=//p')
    [ "$state" = COMPLETED ] && [ "${restarts:-0}" -ge 1 ] && break
    case "$state" in FAILED|CANCELLED|TIMEOUT|NODE_FAIL|OUT_OF_MEMORY) die "job $job2 ended $state";; esac
    sleep 0.5
done
[ "$state" = COMPLETED ] || die "job $job2 did not complete after its requeue (state $state)"

python3 - "$RUN/metrics.csv" <<'PY' || die "metrics check failed"
import csv, math, sys
rows = list(csv.DictReader(open(sys.argv[1])))
blocks = [int(r["block"]) for r in rows]
assert blocks == [0, 1, 2, 3], f"blocks {blocks}"
actors = [float(r["Dist/actors"]) for r in rows]
assert all(a == 2 for a in actors), f"Dist/actors {actors}"
assert all(math.isfinite(float(r["Rollout/score"] or "nan")) or float(r["Rollout/episodes"]) == 0 for r in rows)
PY
grep -q "resuming $RUN at block" "$WORK/job-$job2.out" || die "job $job2's log does not name the resume"
resumes=$(grep -c "resuming $RUN at block" "$WORK/job-$job2.out")
echo "slurm_check_job_seconds: $job1_s s"
echo "slurm_check_job2_starts_resuming: $resumes count"
echo "slurm_check_total_seconds: $(( $(date +%s) - t0 )) s"
log "ok: 4 blocks with 2 actor tasks over two jobs and a requeue"
