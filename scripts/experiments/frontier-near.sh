#!/usr/bin/env bash
# The explorer's frontier with what seen objects add around them (README, "Seen objects and
# the frontier"): the two-step explorer (floor 0, deep 0.05) with [env.ego] near_worth B and
# near_cells C, without and with the sight bands 0.32,0.72,0.91, chosen on FloorPlan1-27 and
# measured on FloorPlan28-30 (30 episodes per scene both). Each row prints Node Recall after
# 10 / 25 / 40 steps. It builds the `small` cache of the real kitchens at
# runs/ithor-small.lmdb first when it is missing.
set -euo pipefail
source "$(dirname "$0")/explorer-cache.sh"
# recall SPLIT STEPS [EGO LINE...]
recall() {
    local split=$1 steps=$2
    shift 2
    # shellcheck disable=SC2086
    "$bin/essg-eval" --cache "$cache" --policy explorer --episodes 30 $split \
        --config "$(config "$steps" "floor_worth = 0.0" "deep_worth = 0.05" "$@")" | tail -1 | awk '{print $4}'
}
row() {
    local label=$1
    shift
    local out="| $label |"
    for split in "--heldout 1-27" ""; do
        for n in 10 25 40; do
            out="$out $(recall "$split" "$n" "$@")"
            [ "$n" = 40 ] || out="$out /"
        done
        out="$out |"
    done
    echo "$out"
}
echo "| explorer | FloorPlan1-27 | FloorPlan28-30 |"
echo "|---|---|---|"
bands=0.32,0.72,0.91
for sight in "" "sight = [$bands]"; do
    for cb in "1 0" "1 2" "1 8" "2 1" "2 2" "2 4" "3 1"; do
        set -- $cb
        row "near_cells $1, near_worth $2${sight:+, sight $bands}" "near_cells = $1" "near_worth = $2.0" ${sight:+"$sight"}
    done
done
