#!/usr/bin/env bash
# Stage (git add) the finished runs of every study under studies/results: the folders that
# hold final.json (with the files studies/results/.gitignore lets through), and each
# study.json. Runs still training are left out; a study resumed from a fresh clone trains
# them again from the start (their checkpoints are not kept). Usage:
#   bash studies/stage_finished.sh && git commit -m "studies: finished runs"
set -euo pipefail
cd "$(dirname "$0")/.."
shopt -s nullglob
n=0
for f in studies/results/*/*/final.json; do
  git add -- "$(dirname "$f")"
  n=$((n + 1))
done
for f in studies/results/*/study.json; do
  git add -- "$f"
done
git add -- studies/results/.gitignore
echo "staged $n finished runs"
