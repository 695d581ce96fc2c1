#!/usr/bin/env bash
# One training run of an experiment page (docs/experiments/): the config CONFIG with its seed
# set to SEED, in the run folder runs/exp/NAME, then its held-out table. The seed is set by a
# two-line overlay of CONFIG (runs/exp/NAME.toml, `base = CONFIG`), so the run folder's
# config.toml is CONFIG resolved with that seed. Extra arguments go to essg-learner, for
# example --blocks 65 or --seconds 3600 (one thread each: the configs say `threads = 1`).
#   bash scripts/experiments/run.sh sight-7271 configs/recipe-sight.toml 7271 --seconds 3600
set -euo pipefail
cd "$(dirname "$0")/../.."
[ "$#" -ge 3 ] || { echo "usage: scripts/experiments/run.sh NAME CONFIG SEED [essg-learner flags...]" >&2; exit 2; }
name="$1" config="$2" seed="$3"
shift 3
[ -f "$config" ] || { echo "run.sh: $config: no such config" >&2; exit 2; }
[[ "$seed" =~ ^[0-9]+$ ]] || { echo "run.sh: the seed must be a whole number, not $seed" >&2; exit 2; }
source scripts/env.sh
mkdir -p runs/exp
overlay="runs/exp/$name.toml"
printf 'base = "%s"\n\n[train]\nseed = %s\n' "$(realpath "$config")" "$seed" >"$overlay"
exec "$CARGO_TARGET_DIR/release/essg-learner" --config "$overlay" --run-dir "runs/exp/$name" --resume-or-start "$@"
