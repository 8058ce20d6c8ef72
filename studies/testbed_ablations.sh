#!/usr/bin/env bash
# Ablations on the continuous puddle testbed at gamma = 0.5 (base and trap variants, seeds
# 0-9, the settings of studies/testbed.toml), one sweep part each, all into
# studies/results/testbed-ablations (study.json merges the parts; finished runs are skipped,
# so the script resumes):
#   1. the trap mechanism: the paper's rt with r~ *added* to r (tweak_combine=add, beta 1),
#      so the trap's -60 stays in the critic's reward;
#   2-5. rt-calibrated without each of its parts: no standardization, the paper's
#      all-offset pairs, the paper's relabelled time features, no weight decay.
# Tables: python studies/testbed_study.py studies/results/testbed studies/results/testbed-ablations
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=${JOBS:-2}
part() {
    rt deep sweep --study studies/testbed.toml \
        --grid env=rt/ContinuousPuddleTrap-v0,rt/ContinuousPuddle-v0 --grid gamma=0.5 \
        --grid "$@" --out studies/results/testbed-ablations --jobs "$JOBS"
}
part method=rt tweak_combine=add
part method=rt-calibrated tweak_standardize=false
part method=rt-calibrated tweak_pairing=paper
part method=rt-calibrated tweak_time_labels=relabel
part method=rt-calibrated tweak_weight_decay=0
