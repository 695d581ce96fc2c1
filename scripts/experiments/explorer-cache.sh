# Sourced by the explorer's experiment scripts (frontier-table.sh, frontier-near.sh,
# frontier-kinds.sh): builds essg-eval and essg-cache, sets `bin` to their folder and `cache`
# to the `small` cache of the real kitchens, runs/ithor-small.lmdb, building it first when it
# is missing, and defines `config`, which writes the run config an explorer is evaluated with.
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
source scripts/env.sh
cargo build --release --locked -p essg-eval -p essg-cache --bins >&2
bin="$CARGO_TARGET_DIR/release"
cache=runs/ithor-small.lmdb
if [ ! -e "$cache" ]; then
    "$bin/essg-cache" build --config configs/cache/small.toml --kitchens ../shared/data/ithor-kitchens/kitchens --scenes 1-30 --out "$cache" >&2
fi
configs="$(mktemp -d)"
trap 'rm -rf "$configs"' EXIT
# config STEPS [LINE...]: a complete small run config for `essg-eval --config`, a step budget
# of STEPS and the `[env.ego]` lines given ("near_worth = 2.0", ...); prints its path.
config() {
    local steps=$1 f
    shift
    f="$(mktemp -p "$configs" --suffix=.toml)"
    {
        printf '[env]\nmax_steps = %s\n[env.ego]\n' "$steps"
        printf '%s\n' "$@"
    } >"$f"
    echo "$f"
}
