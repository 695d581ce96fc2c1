#!/usr/bin/env bash
# The lints of CI: formatting (rustfmt.toml) and clippy on every target with warnings as
# errors, in the release profile that scripts/test.sh builds.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo fmt --all --check
cargo clippy --release --workspace --all-targets --locked -- -D warnings
