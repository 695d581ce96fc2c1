#!/usr/bin/env bash
# What seen objects add to the frontier, weighed by their kind (README, "The kinds of seen
# objects"): the two-step explorer (floor 0, deep 0.05, the sight bands 0.32,0.72,0.91) with
# near_cells C and near_worth B, without and with the kinds' weights (near_scenes): learnt on
# FloorPlan1-18 and measured on FloorPlan19-27 to choose, then learnt on FloorPlan1-27 and
# measured on FloorPlan28-30 (30 episodes per scene both). Each cell is Node Recall after
# 10 / 25 / 40 steps. It builds the `small` cache of the real kitchens at
# runs/ithor-small.lmdb first when it is missing.
set -euo pipefail
source "$(dirname "$0")/explorer-cache.sh"
ego=("floor_worth = 0.0" "deep_worth = 0.05" "sight = [0.32, 0.72, 0.91]")
# recall STEPS SPLIT [EGO LINE...]
recall() {
    local steps=$1 split=$2
    shift 2
    # shellcheck disable=SC2086
    "$bin/essg-eval" --cache "$cache" --policy explorer --episodes 30 $split \
        --config "$(config "$steps" "${ego[@]}" "$@")" | tail -1 | awk '{print $4}'
}
budgets() {
    local out=""
    for n in 10 25 40; do
        out="$out$(recall "$n" "$@")"
        [ "$n" = 40 ] || out="$out / "
    done
    echo "$out"
}
echo "| near_cells, near_worth | 19-27, same for all kinds | 19-27, kinds from 1-18 | 28-30, same for all kinds | 28-30, kinds from 1-27 |"
echo "|---|---|---|---|---|"
for cb in "1 1" "1 2" "1 4" "2 1" "2 2" "2 4" "3 1" "3 2" "3 4"; do
    set -- $cb
    near=("near_cells = $1" "near_worth = $2.0")
    echo "| $1, $2 | $(budgets "--heldout 19-27" "${near[@]}") | $(budgets "--heldout 19-27" "${near[@]}" 'near_scenes = "1-18"') | $(budgets "" "${near[@]}") | $(budgets "" "${near[@]}" 'near_scenes = "1-27"') |"
done
"$bin/essg-eval" --cache "$cache" --policy explorer --heldout 19-27 --episodes 1 \
    --config "$(config 40 "near_worth = 2.0" "near_cells = 2" 'near_scenes = "1-18"')" | grep '^near weights'
