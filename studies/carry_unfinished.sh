#!/usr/bin/env bash
# Carry the unfinished runs of studies/results to a later machine that gets this checkout's
# untracked files but not its ignored ones (checkpoints, *.pt, are ignored: see
# studies/results/.gitignore). A run too long for one session then continues instead of
# starting again.
#
#   bash studies/carry_unfinished.sh keep      # after stopping the sweeps with SIGTERM
#   bash studies/carry_unfinished.sh restore   # on the next machine, before the sweep
#
# keep: refused (exit 1, nothing split) while a run is still training (its .lock held);
# otherwise for every run folder ($RESULTS/*/*, RESULTS=studies/results unless set) with
# checkpoint.pt and no final.json, split checkpoint.pt into
# parts of 8 MiB, carry.checkpoint.part-aa, -ab, ... (untracked, not ignored; never staged
# by stage_finished.sh), and write their sha256 to carry.checkpoint.sha256.
# restore: join the parts back into checkpoint.pt where none is, check the sha256, and delete
# the parts. `rt deep sweep` then lists the run as "to resume" (before the restore it refuses
# to start a run that holds parts, rt.deep.runs.CARRIED). The checkpoint holds all a
# resume needs (networks, optimizers, replay buffer, random states, evaluations and the best
# policy, which it writes back to best_actor.pt); TensorBoard events are not carried.
set -euo pipefail
cd "$(dirname "$0")/.."
results=${RESULTS:-studies/results}
shopt -s nullglob
mode=${1:-}
n=0
case "$mode" in
  keep)
    # a run still training would go on writing checkpoints the parts do not hold: refuse
    # before splitting any while a trainer holds a run's lock (rt.deep.runs.RunLock, flock)
    busy=0
    for ck in "$results"/*/*/checkpoint.pt; do
      d=$(dirname "$ck")
      [ -e "$d/final.json" ] || [ ! -e "$d/.lock" ] && continue
      if ! flock -n "$d/.lock" true; then
        echo "$d is still training (pid $(cat "$d/.lock" 2>/dev/null)): stop the sweeps with SIGTERM and wait for their trainings to exit first" >&2
        busy=1
      fi
    done
    [ "$busy" = 0 ] || exit 1
    for ck in "$results"/*/*/checkpoint.pt; do
      d=$(dirname "$ck")
      [ -e "$d/final.json" ] && continue
      rm -f -- "$d"/carry.checkpoint.part-* "$d/carry.checkpoint.sha256"
      split -b 8M -- "$ck" "$d/carry.checkpoint.part-"
      (cd "$d" && sha256sum checkpoint.pt > carry.checkpoint.sha256)
      echo "kept $d ($(du -h "$ck" | cut -f1))"
      n=$((n + 1))
    done
    echo "kept $n unfinished runs";;
  restore)
    for sum in "$results"/*/*/carry.checkpoint.sha256; do
      d=$(dirname "$sum")
      if [ -e "$d/checkpoint.pt" ]; then
        echo "$d: checkpoint.pt exists, parts left as they are"; continue
      fi
      cat -- "$d"/carry.checkpoint.part-* > "$d/.checkpoint.pt.carry.tmp"
      mv -- "$d/.checkpoint.pt.carry.tmp" "$d/checkpoint.pt"
      if ! (cd "$d" && sha256sum --quiet -c carry.checkpoint.sha256); then
        rm -f -- "$d/checkpoint.pt"
        echo "$d: the joined checkpoint does not match carry.checkpoint.sha256" >&2; exit 1
      fi
      rm -f -- "$d"/carry.checkpoint.part-* "$sum"
      echo "restored $d"
      n=$((n + 1))
    done
    echo "restored $n runs";;
  *)
    echo "usage: bash studies/carry_unfinished.sh keep|restore" >&2; exit 2;;
esac
