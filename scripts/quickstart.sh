#!/usr/bin/env bash
# The README's main job on the embedded default (procedural kitchens, no external file):
# the reference policies' held-out table (uniform random and the oracle planner, MH), then
# the recipe (configs/quickstart.toml) trained for 150 s, ending with its own held-out
# table. Extra arguments go to the training run (e.g. --seconds 600).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
# One build for everything: `cargo test --no-run` builds every binary with the features the
# tests resolve (a plain `cargo build` resolves fewer and scripts/test.sh would rebuild).
mkdir -p runs
cargo test --release --locked --workspace --no-run
"$CARGO_TARGET_DIR/release/essg-eval" --episodes 10
run="runs/quickstart-$(date +%Y%m%d-%H%M%S)"
"$CARGO_TARGET_DIR/release/essg-learner" --config configs/quickstart.toml --run-dir "$run" "$@"
echo "run folder: $run (metrics.csv, TensorBoard events, checkpoints)"
