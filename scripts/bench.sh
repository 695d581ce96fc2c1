#!/usr/bin/env bash
# Runs the benchmarks; each prints `name: value unit` lines.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo bench --locked -p essg-common --bench env_step
cargo bench --locked -p essg-common --bench cache_build
cargo run --release --locked -p essg-cache -- check-visibility
