#!/usr/bin/env bash
# One essg training run on a Slurm allocation: the learner on the allocation's first node
# (optionally with a GPU), listening on that node's address, and SLURM_NTASKS - 1 actor
# tasks spread over the allocation, each connecting to the learner by that address (Zenoh
# peer links, no router). The run folder must be on storage every node sees. The job is
# requeueable: requeued (node failure, preemption, `scontrol requeue`), it resumes the run
# from its latest intact checkpoint with the same logic as every restart
# (`essg-learner --resume-or-start`); SIGTERM from Slurm makes the learner checkpoint
# after the current block.
#
#   ESSG_CONFIG=configs/paper/s7.toml ESSG_RUN_DIR=/shared/runs/s7 \
#       sbatch --nodes=3 --ntasks=9 --cpus-per-task=4 deploy/slurm/essg.sbatch
#   (a GPU for the learner: add --gpus-per-task=1 to the learner line below or run the
#    learner in its own heterogeneous component; ESSG_DEVICE=cuda)
#
# Settings (environment; sbatch exports the submitting shell's by default):
#   ESSG_CONFIG       the run config (required for a new run; a resumed run uses its own
#                     config.toml)
#   ESSG_RUN_DIR      the run folder on shared storage (required)
#   ESSG_BIN          folder of the essg binaries (default: found on PATH)
#   ESSG_RUN_ID       the run's id on the network (default: the run folder's name)
#   ESSG_PORT         the learner's TCP port (default 7447)
#   ESSG_ACTOR_ENVS   envs per actor task (default 8)
#   ESSG_DEVICE       the learner's device, cpu or cuda (default cpu)
#   ESSG_BLOCKS       override the config's block budget (optional)
#   ESSG_LEARNER_ADDR the address actors connect to (default: the first node's NodeAddr)
#
#SBATCH --job-name=essg
#SBATCH --ntasks=3
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=essg-%j.out
set -euo pipefail

: "${ESSG_RUN_DIR:?set ESSG_RUN_DIR to the run folder (on shared storage)}"
bin() { if [ -n "${ESSG_BIN:-}" ]; then echo "$ESSG_BIN/$1"; else command -v "$1" || { echo "essg: $1 is not on PATH (set ESSG_BIN)" >&2; exit 2; }; fi; }
LEARNER=$(bin essg-learner)
ACTOR=$(bin essg-actor)
NTASKS="${SLURM_NTASKS:?not inside a Slurm allocation (submit with sbatch)}"
ACTORS=$((NTASKS - 1))
[ "$ACTORS" -ge 1 ] || { echo "essg: give at least 2 tasks (one learner, one or more actors)" >&2; exit 2; }
PORT="${ESSG_PORT:-7447}"
RUN_ID="${ESSG_RUN_ID:-$(basename "$ESSG_RUN_DIR")}"
first=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
ADDR="${ESSG_LEARNER_ADDR:-$(scontrol show node "$first" | tr ' ' '\n' | sed -n 's/^NodeAddr=//p' | head -n 1)}"
ADDR="${ADDR:-$first}"

args=(--run-dir "$ESSG_RUN_DIR" --device "${ESSG_DEVICE:-cpu}" --actors remote --mode peer --listen "tcp/$ADDR:$PORT" --run-id "$RUN_ID")
# The learner decides whether to resume (--resume-or-start, as Compose's learner does): it
# resumes from the newest checkpoint that verifies, recovers one whose rename a kill cut
# short, and starts over a run killed before its first checkpoint. Its log says which
# ("resuming RUN at block N" or "starting the run over").
args+=(--resume-or-start)
if [ -n "${ESSG_CONFIG:-}" ]; then
    args+=(--config "$ESSG_CONFIG")
elif [ ! -e "$ESSG_RUN_DIR/config.toml" ]; then
    echo "essg: set ESSG_CONFIG to the run config ($ESSG_RUN_DIR holds no run yet)" >&2
    exit 2
fi
echo "essg: job $SLURM_JOB_ID (restart ${SLURM_RESTART_COUNT:-0}) runs $ESSG_RUN_DIR with --resume-or-start"
[ -n "${ESSG_BLOCKS:-}" ] && args+=(--blocks "$ESSG_BLOCKS")
echo "essg: learner on $first (tcp/$ADDR:$PORT), $ACTORS actor task(s) of ${ESSG_ACTOR_ENVS:-8} envs, run id $RUN_ID"

# Steps share the allocation's CPUs (--overlap): the learner is mostly idle while actors step.
srun --nodes=1 --ntasks=1 --nodelist="$first" --overlap "$LEARNER" "${args[@]}" &
learner=$!
srun --ntasks="$ACTORS" --overlap "$ACTOR" --mode peer --connect "tcp/$ADDR:$PORT" --run-id "$RUN_ID" \
    --envs "${ESSG_ACTOR_ENVS:-8}" --threads 1 --wait-timeout 600 &
actors=$!
# Slurm's SIGTERM (scancel, requeue, time limit) goes to both steps: the learner checkpoints.
trap 'kill -TERM "$learner" "$actors" 2>/dev/null || true' TERM INT
set +e
wait "$learner"
rc=$?
# A signal interrupts the first wait; wait again for the learner's checkpoint.
if kill -0 "$learner" 2>/dev/null; then wait "$learner"; rc=$?; fi
kill -TERM "$actors" 2>/dev/null
wait "$actors"
echo "essg: learner exited with status $rc"
exit "$rc"
