#!/usr/bin/env bash
# The Swimmer-v5 study (studies/swimmer.toml), its cells in the issue's order, all into
# studies/results/swimmer; finished runs are skipped, so the script resumes.
#   1. the TD3 cells: gamma 0.99 and the reference 0.9999, seeds 0-9 (no tweaker);
#   (the r~ cells follow once the tweaker budget of docs/results.md "Tweaker budget" is
#   chosen: rt and rt-calibrated-paper at 0.99, seeds 0-9; then td3 and rt at 0.97 and
#   0.9, seeds 0-4; and fresh agents at 0.99 on the frozen r~ of 3 rt runs.)
# JOBS=1 leaves a core to other studies.
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=${JOBS:-2}
rt deep sweep --study studies/swimmer.toml --jobs "$JOBS"
