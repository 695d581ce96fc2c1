#!/usr/bin/env bash
# The explorer's hand-set frontier beside the diagnostic explorer told where the objects are
# (--frontier-labels; README, "The frontier learned from labels", whose object prior and
# sight model were removed as measured no gain): the two-step explorer (floor 0, deep 0.05)
# after 10 / 25 / 40 steps on FloorPlan19-27 (10 episodes each) and FloorPlan28-30 (30
# episodes each). Each row prints, per budget, Node Recall +- its standard deviation and the
# mean episode length. It builds the `small` cache of the real kitchens at
# runs/ithor-small.lmdb first when it is missing.
set -euo pipefail
source "$(dirname "$0")/explorer-cache.sh"
# row LABEL SPLIT FLAGS [EGO LINE...]
row() {
    local label=$1 split=$2 flags=$3
    shift 3
    local out="$label |"
    for n in 10 25 40; do
        # shellcheck disable=SC2086
        out="$out $("$bin/essg-eval" --cache "$cache" --policy explorer $split $flags \
            --config "$(config "$n" "floor_worth = 0.0" "deep_worth = 0.05" "$@")" | tail -1 | awk '{print $4, $5, $6, $8}') |"
    done
    echo "$out"
}
split="--episodes 10 --heldout 19-27"
held="--episodes 30"
row "19-27, hand-set" "$split" ""
row "28-30, hand-set" "$held" ""
row "28-30 told" "$held" --frontier-labels
row "28-30 told, sight bands" "$held" --frontier-labels "sight = [0.32, 0.72, 0.91]"
