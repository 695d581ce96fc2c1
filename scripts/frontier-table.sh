#!/usr/bin/env bash
# The explorer's frontier, hand-set and learnt from labels (README, "The frontier learned
# from labels"): the two-step explorer (floor 0, deep 0.05) after 10 / 25 / 40 steps, with
# the object prior (--frontier-prior), the sight model (--frontier-sight-from), both, and
# the diagnostic explorer told where the objects are (--frontier-labels). Learnt on
# FloorPlan1-18 and measured on FloorPlan19-27 (10 episodes each), then learnt on
# FloorPlan1-27 and measured on FloorPlan28-30 (30 episodes each). Each row prints, per
# budget, Node Recall +- its standard deviation and the mean episode length. It builds the
# `small` cache of the real kitchens at runs/ithor-small.lmdb first when it is missing.
set -euo pipefail
source "$(dirname "$0")/explorer-cache.sh"
explorer() { "$bin/essg-eval" --cache "$cache" --policy explorer --frontier-floor 0 --frontier-deep 0.05 "$@"; }
row() {
    local label=$1 split=$2
    shift 2
    local out="$label |"
    for n in 10 25 40; do
        # shellcheck disable=SC2086
        out="$out $(explorer $split --max-steps "$n" "$@" | tail -1 | awk '{print $4, $5, $6, $8}') |"
    done
    echo "$out"
}
split="--episodes 10 --heldout 19-27"
held="--episodes 30"
row "1-18 on 19-27, hand-set" "$split"
row "1-18 on 19-27, worths" "$split" --frontier-prior 1-18
row "1-18 on 19-27, sight" "$split" --frontier-sight-from 1-18
row "1-18 on 19-27, both" "$split" --frontier-prior 1-18 --frontier-sight-from 1-18
row "1-27 on 28-30, hand-set" "$held"
row "1-27 on 28-30, worths" "$held" --frontier-prior 1-27
row "1-27 on 28-30, sight" "$held" --frontier-sight-from 1-27
row "1-27 on 28-30, both" "$held" --frontier-prior 1-27 --frontier-sight-from 1-27
row "28-30 told" "$held" --frontier-labels
row "28-30 told, sight bands" "$held" --frontier-labels --frontier-sight 0.32,0.72,0.91
row "28-30 told, learnt sight" "$held" --frontier-labels --frontier-sight-from 1-27
explorer $held --max-steps 25 --frontier-prior 1-27 --frontier-sight-from 1-27 | grep -E '^(object prior|sight model)'
