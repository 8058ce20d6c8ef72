#!/usr/bin/env bash
# Stage (git add) the finished runs of every study under studies/results: of each folder
# that holds final.json, config.json, evals.csv and final.json (what a study and a report
# read), and the policy / r~ files best_actor.pt and last_actor.pt of the runs that learned
# or used an r~ (what load_run, --reward-from and the r~ diagnostics read; a plain TD3
# run's actor is left out to keep the repository small); and each study.json. Runs still
# training are left out: a study resumed from a fresh clone trains them again from the
# start (checkpoints are not kept; studies/carry_unfinished.sh carries them to a machine
# that gets this checkout's untracked files). Usage:
#   bash studies/stage_finished.sh && git commit -m "studies: finished runs"
set -euo pipefail
cd "$(dirname "$0")/.."
shopt -s nullglob
n=0
for f in studies/results/*/*/final.json; do
  d=$(dirname "$f")
  git add -- "$d/config.json" "$d/final.json"
  # (the SB3 runs of studies/sb3_testbed.py have no evals.csv)
  for extra in evals.csv timing.json; do
    if [ -e "$d/$extra" ]; then git add -- "$d/$extra"; fi
  done
  if grep -q -e '"tweak": true' -e '"reward_from": "[^"]' "$d/config.json"; then
    git add -f -- "$d"/*_actor.pt  # (*.pt is ignored in studies/results)
  fi
  n=$((n + 1))
done
for f in studies/results/*/study.json; do
  git add -- "$f"
done
git add -- studies/results/.gitignore
echo "staged $n finished runs"
