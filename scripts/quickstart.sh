#!/usr/bin/env bash
# The README's main job on the embedded default: builds a cache of procedural kitchens
# (no external file needed) and evaluates the reference policies (uniform random and the
# oracle planner) on its held-out kitchens, printing the paper's final-table columns.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo run --release --locked -p essg-eval -- "$@"
