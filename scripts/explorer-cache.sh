# Sourced by the explorer's table scripts (frontier-table.sh, frontier-near.sh, frontier-kinds.sh): builds
# essg-eval and essg-cache, sets `bin` to their folder and `cache` to the `small` cache of
# the real kitchens, runs/ithor-small.lmdb, building it first when it is missing.
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/env.sh
cargo build --release --locked -p essg-eval -p essg-cache --bins >&2
bin="$CARGO_TARGET_DIR/release"
cache=runs/ithor-small.lmdb
if [ ! -e "$cache" ]; then
    "$bin/essg-cache" build --config configs/cache/small.toml --kitchens ../shared/data/ithor-kitchens/kitchens --scenes 1-30 --out "$cache" >&2
fi
