#!/usr/bin/env bash
# The project's test command (README, .ci/run): installs what is missing, then builds once
# (release profile, shared by the binaries and the tests) and runs every test of the
# workspace. The real kitchens are read from ../shared/data/ithor-kitchens.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
# The end-to-end tests (tests/) start the binaries: every binary's crate has integration
# tests of its own, so `cargo test` builds each executable first, with the same features as
# the tests (a separate `cargo build` would resolve other features and rebuild zenoh).
cargo test --release --workspace --locked "$@"
