#!/usr/bin/env bash
# Ablations on the continuous puddle testbed (seeds 0-9, the settings of
# studies/testbed.toml), one sweep part each, all into
# studies/results/testbed-ablations (study.json merges the parts; finished runs are skipped,
# so the script resumes):
#   1. the trap mechanism: the paper's rt with r~ *added* to r (tweak_combine=add, beta 1),
#      so the trap's -60 stays in the critic's reward (gamma = 0.5, base and trap);
#   2-5. rt-calibrated without each of its parts: no standardization, the paper's
#      all-offset pairs, the paper's relabelled time features, no weight decay (gamma = 0.5,
#      base and trap);
#   6. rt and rt-calibrated with r~ added to r on the trap variant at gamma = 0.7;
#   7. rt-calibrated with the paper's all-offset pairs there;
#   8. TD3 on r - 5 per step there (the time-cost control of part 6's rt);
#   9. rt-calibrated with all-offset pairs on every env and gamma of the study.
# Tables (docs/results.md, "Ablations"):
#   python studies/testbed_study.py studies/results/testbed-ablations
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=${JOBS:-2}
sweep() {  # one part: the study's settings, its grid narrowed by "$@"
    rt deep sweep --study studies/testbed.toml "$@" \
        --out studies/results/testbed-ablations --jobs "$JOBS"
}
part() {  # parts 1-5: gamma 0.5, base and trap
    sweep --grid env=rt/ContinuousPuddleTrap-v0,rt/ContinuousPuddle-v0 --grid gamma=0.5 \
        --grid "$@"
}
part method=rt tweak_combine=add
part method=rt-calibrated tweak_standardize=false
part method=rt-calibrated tweak_pairing=paper
part method=rt-calibrated tweak_time_labels=relabel
part method=rt-calibrated tweak_weight_decay=0
# 6. r~ added to r at gamma = 0.7 on the trap variant, where both rt and rt-calibrated
#    (r~ replacing r) enter the trap on some seeds.
sweep --grid env=rt/ContinuousPuddleTrap-v0 --grid gamma=0.7 \
    --grid method=rt,rt-calibrated --grid tweak_combine=add
# 7. rt-calibrated with the paper's all-offset pairs on the trap variant at gamma = 0.7 (at
#    0.5 that pairing did as well as same-time pairs).
sweep --grid env=rt/ContinuousPuddleTrap-v0 --grid gamma=0.7 \
    --grid method=rt-calibrated --grid tweak_pairing=paper
# 8. The control of part 6's rt: TD3 on r - 5 per step (a time cost of that r~'s batch mean,
#    -5.1, added to r) on the trap variant at gamma = 0.7.
sweep --grid env=rt/ContinuousPuddleTrap-v0 --grid gamma=0.7 \
    --grid method=td3 --grid alive_bonus=-5
# 9. Part 7's variant (rt-calibrated with all-offset pairs) on every env and gamma of the study.
sweep --grid method=rt-calibrated --grid tweak_pairing=paper
