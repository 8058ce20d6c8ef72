#!/usr/bin/env bash
# The tweaker-budget study (studies/tweak-budget.toml), one sweep per budget point, all into
# studies/results/tweak-budget (one study.json: the points share their fixed options): the
# cheapest, then the paper's (the two a choice by studies/tweak_budget.py needs first), then
# the two between. FLOPs per environment step relative to the paper's budget, on segments of
# the full 100 states (shorter segments make the subsampled points relatively dearer):
#   every 12, subsample 10: 1/30;  every 4, subsample 10: 1/10;
#   every 4, subsample 25:  1/4;   every 4, all states (the paper): 1.
# Finished runs are skipped, so the script resumes. JOBS=1 leaves a core to other studies.
# The 10 seeds of each cell train in one process, their TD3 networks stacked
# (--stack-seeds, rt.deep.multiseed); STACK=0 trains them one process each.
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=${JOBS:-2}
stack=--stack-seeds
[ "${STACK:-1}" = 0 ] && stack=--no-stack-seeds
for point in "12 10" "4 0" "4 10" "4 25"; do
    set -- $point
    rt deep sweep --study studies/tweak-budget.toml --grid tweak_every="$1" \
        --grid tweak_subsample="$2" --jobs "$JOBS" "$stack"
done
