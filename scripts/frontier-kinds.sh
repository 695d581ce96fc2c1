#!/usr/bin/env bash
# What seen objects add to the frontier, weighed by their kind, and the explorer's imagined
# roll-outs (README, "The kinds of seen objects" and "Imagined roll-outs"): the two-step
# explorer (floor 0, deep 0.05, the sight bands 0.32,0.72,0.91) with near_cells C and
# near_worth B (--frontier-near-cells, --frontier-near), without and with the kinds'
# weights (--frontier-near-from): learnt on FloorPlan1-18 and measured on FloorPlan19-27 to
# choose, then learnt on FloorPlan1-27 and measured on FloorPlan28-30 (30 episodes per scene
# both). Each cell is Node Recall after 10 / 25 / 40 steps. Then the roll-outs (--rollout
# C,H,D) of the chosen explorer, Node Recall after 25 steps on both splits. It builds the
# `small` cache of the real kitchens at runs/ithor-small.lmdb first when it is missing.
set -euo pipefail
source "$(dirname "$0")/explorer-cache.sh"
recall() { "$bin/essg-eval" --cache "$cache" --policy explorer --frontier-floor 0 --frontier-deep 0.05 --frontier-sight 0.32,0.72,0.91 --episodes 30 "$@" | tail -1 | awk '{print $4}'; }
budgets() {
    local out=""
    for n in 10 25 40; do
        out="$out$(recall --max-steps "$n" "$@")"
        [ "$n" = 40 ] || out="$out / "
    done
    echo "$out"
}
echo "| near_cells, near_worth | 19-27, same for all kinds | 19-27, kinds from 1-18 | 28-30, same for all kinds | 28-30, kinds from 1-27 |"
echo "|---|---|---|---|---|"
for cb in "1 1" "1 2" "1 4" "2 1" "2 2" "2 4" "3 1" "3 2" "3 4"; do
    set -- $cb
    near=(--frontier-near-cells "$1" --frontier-near "$2")
    echo "| $1, $2 | $(budgets --heldout 19-27 "${near[@]}") | $(budgets --heldout 19-27 "${near[@]}" --frontier-near-from 1-18) | $(budgets "${near[@]}") | $(budgets "${near[@]}" --frontier-near-from 1-27) |"
done
"$bin/essg-eval" --cache "$cache" --policy explorer --heldout 19-27 --episodes 1 --frontier-near 2 --frontier-near-cells 2 --frontier-near-from 1-18 | grep '^near weights'
echo
echo "| roll-out (candidates, views, discount) | 19-27 after 25 steps | 28-30 after 25 steps |"
echo "|---|---|---|"
chosen=(--frontier-near-cells 2 --frontier-near 2)
for r in none 8,2,0.8 8,3,0.8 8,4,0.8 8,6,0.8 8,8,0.8 8,6,0.9 8,6,1.0 4,4,0.5 16,6,0.9; do
    roll=()
    [ "$r" = none ] || roll=(--rollout "$r")
    echo "| $r | $(recall --heldout 19-27 --max-steps 25 "${chosen[@]}" --frontier-near-from 1-18 "${roll[@]}") | $(recall --max-steps 25 "${chosen[@]}" --frontier-near-from 1-27 "${roll[@]}") |"
done
