#!/usr/bin/env bash
# A Stop of observed quantities fitted offline on training walks and scored on held-out ones
# (scripts/stop_fit.py; README, "A Stop fitted to what the agent observes"). Installs numpy and
# scikit-learn into a virtual environment under the cache folder once (from the machine's
# configured package index), then passes its arguments on:
#   bash scripts/stop-fit.sh --train TRAIN.jsonl... --test HELDOUT.jsonl... [--budget 25]
# The curves come from `essg-eval --curves F --stop-signals` or `essg-learner --eval-only
# --curves F --stop-signals [--scenes TRAINING]`.
set -euo pipefail
# Paths in the arguments are the caller's: the working directory stays.
here="$(cd "$(dirname "$0")/.." && pwd)"
source "$here/scripts/env.sh"
venv="$ESSG_CACHE_DIR/stopfit-venv"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import numpy, sklearn" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet numpy scikit-learn
fi
exec "$venv/bin/python" "$here/scripts/stop_fit.py" "$@"
