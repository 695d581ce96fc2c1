#!/usr/bin/env bash
# Runs the benchmarks; each prints `name: value unit` lines. The learner benchmark also
# times the same PPO update in PyTorch (learner/benches/ppo_torch.py) on the same block;
# for that it installs the full torch 2.11.0 wheel (about 2.7 GB with its CUDA libraries)
# into a virtual environment under the cache folder once. ESSG_BENCH_NO_TORCH=1 skips it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
if [ -z "${ESSG_BENCH_NO_TORCH:-}" ]; then
    venv="$ESSG_CACHE_DIR/torch-venv"
    if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import torch, safetensors" 2>/dev/null; then
        python3 -m venv "$venv"
        "$venv/bin/pip" install --quiet torch==2.11.0 safetensors numpy
    fi
    export ESSG_TORCH_PYTHON="$venv/bin/python"
fi
cargo bench --locked -p essg-sim --bench env_step
cargo bench --locked -p essg-sim --bench cache_build
cargo bench --locked -p essg-sim --bench motion_inputs
cargo bench --locked -p essg-net --bench scorer_pieces
cargo bench --locked -p essg-learner --bench learner
cargo bench --locked -p essg-learner --bench recipe
# The distributed bench starts the workspace's binaries (built by cargo test with the
# same features as the bench).
cargo test --release --locked --workspace --no-run
cargo bench --locked -p essg-tests --bench distributed
cargo run --release --locked -p essg-cache -- check-visibility
