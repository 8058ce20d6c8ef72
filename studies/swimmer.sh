#!/usr/bin/env bash
# The Swimmer-v5 study (studies/swimmer.toml), its cells in the issue's order, all into
# studies/results/swimmer; finished runs are skipped, so the script resumes.
#   PART=td3: the TD3 cells, gamma 0.99 and the reference 0.9999, seeds 0-9 (no tweaker);
#   PART=rt:  the r~ cells at the tweaker budget that docs/results.md "Tweaker budget"
#             chose, the paper's (the defaults; 11-14 h a run on one of these cores,
#             docs/benchmarks.md): rt and rt-calibrated-paper at 0.99, seeds 0-9, one seed
#             of each method at a time so that both cells fill up together; then td3 and rt
#             at 0.97 and 0.9, seeds 0-4, the same way;
#   PART=all (the default): td3, then rt.
# (Fresh agents at 0.99 on the frozen r~ of rt seeds 0-2 follow once those have finished:
#   rt deep sweep --study studies/swimmer-frozen.toml --jobs 2)
# JOBS=1 leaves a core to other studies; PART=td3 and PART=rt can run side by side.
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=${JOBS:-2}
PART=${PART:-all}
case "$PART" in td3|rt|all) ;; *) echo "PART=$PART, expected td3, rt or all" >&2; exit 2;; esac
if [ "$PART" != rt ]; then
    rt deep sweep --study studies/swimmer.toml --jobs "$JOBS"
fi
# A sweep that skipped a run another process is training (exit 3) goes on to the next seed:
# two copies of this script share the list run by run (studies/mujoco.sh). Any other
# failure, or SIGTERM (exit 130, the runs checkpointed), ends the script.
share() {
    local rc=0
    rt deep sweep --study studies/swimmer.toml "$@" --jobs "$JOBS" || rc=$?
    if [ "$rc" -ne 0 ] && [ "$rc" -ne 3 ]; then exit "$rc"; fi
}
if [ "$PART" != td3 ]; then
    for s in 0 1 2 3 4 5 6 7 8 9; do
        share --grid method=rt,rt-calibrated-paper gamma=0.99 --seeds "$s"
    done
    for s in 0 1 2 3 4; do
        share --grid method=td3,rt gamma=0.97,0.9 --seeds "$s"
    done
fi
