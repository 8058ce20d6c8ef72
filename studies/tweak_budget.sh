#!/usr/bin/env bash
# The tweaker-budget study (studies/tweak-budget.toml), one sweep per budget point, all into
# studies/results/tweak-budget (one study.json: the points share their fixed options). A
# point is "every subsample [hidden]": tweak_every, tweak_subsample (0: every state) and,
# for the width points, tweak_hidden (the paper's 256-256-256 where not given). The
# cheapest data point and the paper's first (the two a first choice needs), then the
# others from the cheapest up. Tweaker FLOPs per environment step relative to the paper's
# budget, on segments of the full 100 states (shorter segments make the subsampled points
# relatively dearer; the puddles' 3 inputs for the widths):
#   every 12, subsample 10: 1/30;  hidden 64-64: 1/30.4;  every 4, subsample 10: 1/10;
#   hidden 128-128: 1/7.8;  every 4, subsample 25: 1/4;  every 4, all states (the paper): 1.
# (The width points were added on 2026-12-25, after the 1/30 point had failed on the base
# env; studies/tweak_budget.py, POINTS.) Finished runs are skipped, so the script resumes.
# JOBS=1 leaves a core to other studies. POINTS="4 0 64x64;4 25" runs only the points
# given, in that order (";" between points).
# Closed on 2026-12-25: every cheaper point failed a cell, and the rule chose the paper's
# budget (docs/results.md, "Tweaker budget"); run again, this completes the failed points'
# cells, which the choice does not need.
# The 10 seeds of each cell train in one process, their TD3 networks stacked
# (--stack-seeds, rt.deep.multiseed); STACK=0 trains them one process each.
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=${JOBS:-2}
stack=--stack-seeds
[ "${STACK:-1}" = 0 ] && stack=--no-stack-seeds
all=("12 10" "4 0" "4 0 64x64" "4 10" "4 0 128x128" "4 25")
if [ -n "${POINTS:-}" ]; then IFS=';' read -ra all <<< "$POINTS"; fi
for point in "${all[@]}"; do
    set -- $point
    width=()
    [ $# -ge 3 ] && width=(--grid tweak_hidden="$3")
    rt deep sweep --study studies/tweak-budget.toml --grid tweak_every="$1" \
        --grid tweak_subsample="$2" "${width[@]}" --jobs "$JOBS" "$stack"
done
