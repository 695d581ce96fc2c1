#!/usr/bin/env bash
# The project's test command (README, .ci/run): installs what is missing, then builds once
# (release profile, shared by the binaries and the tests) and runs every test of the
# workspace. The real kitchens are read from ../shared/data/ithor-kitchens.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
# The end-to-end tests (tests/) start the binaries, so build them first.
cargo build --release --workspace --locked
cargo test --release --workspace --locked "$@"
