#!/usr/bin/env bash
# The MuJoCo studies of issue "The paper's claim on MuJoCo, decided" (docs/results.md,
# "Swimmer-v5" and "Hopper-v5 at gamma 0.97, 1M steps"), in the background, one core each,
# across sessions: one command starts or continues them, one stops them losing nothing.
#
#   bash studies/mujoco.sh start    # restore carried checkpoints, start both queues
#   bash studies/mujoco.sh status   # each queue's state and every unfinished run's progress
#   bash studies/mujoco.sh stop     # SIGTERM, wait for the checkpoints, carry, stage
#
# Two queues, each a process group at nice 10 with its log in $QUEUES
# (studies/results/.queues, ignored):
#   a: the Swimmer r~ cells (PART=rt bash studies/swimmer.sh: rt and rt-calibrated-paper at
#      0.99, then td3 and rt at 0.97 and 0.9);
#   b: the Hopper-v5 td3 cell at 1M steps (studies/hopper-1m.toml), then the same Swimmer
#      list as a: the two share it run by run (a sweep skips a run the other is training).
# The trainings import the rt of this checkout (PYTHONPATH), so the code can be edited in
# another checkout while they run (a git worktree: never remove it while they run).
# stop: SIGTERM to both groups (each sweep passes it on; every training checkpoints and
# exits), wait for them, then studies/carry_unfinished.sh keep (the unfinished runs'
# checkpoints in untracked parts for the next machine) and studies/stage_finished.sh (git add
# the finished runs; commit them yourself).
# (RESULTS, QUEUE_A and QUEUE_B replace the results folder and the queues' commands, and
# STOP_WAIT the seconds stop waits, 900, for the tests; stop then stages nothing unless
# RESULTS is studies/results.)
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=${RESULTS:-studies/results}
QUEUES=${QUEUES:-$RESULTS/.queues}
export RESULTS
if [ -x .venv/bin/rt ]; then PATH="$PWD/.venv/bin:$PATH"; fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
mode=${1:-}

queue_a=${QUEUE_A:-'PART=rt JOBS=1 bash studies/swimmer.sh'}
queue_b=${QUEUE_B:-'rt deep sweep --study studies/hopper-1m.toml --jobs 1 && PART=rt JOBS=1 bash studies/swimmer.sh'}

running() {  # the queue's process group still has a process
  local pid
  pid=$(cat "$QUEUES/$1.pid" 2>/dev/null) || return 1
  pgrep -g "$pid" >/dev/null 2>&1
}

case "$mode" in
  start)
    mkdir -p "$QUEUES"
    for q in a b; do
      if running "$q"; then echo "queue $q is running (pid $(cat "$QUEUES/$q.pid")): stop it first" >&2; exit 1; fi
    done
    bash studies/carry_unfinished.sh restore
    for q in a b; do
      cmd=$queue_a; [ "$q" = b ] && cmd=$queue_b
      echo "=== $(date -u '+%F %T') queue $q: $cmd" >> "$QUEUES/$q.log"
      setsid nohup nice -n 10 bash -c "$cmd" >> "$QUEUES/$q.log" 2>&1 < /dev/null &
      echo $! > "$QUEUES/$q.pid"
      echo "started queue $q (pid $!, log $QUEUES/$q.log): $cmd"
      sleep 2  # the first sweep takes its run's lock before the other queue plans
    done;;
  status)
    for q in a b; do
      if running "$q"; then echo "queue $q: running (pid $(cat "$QUEUES/$q.pid"))"
      else echo "queue $q: not running"; fi
    done
    python - "$RESULTS" <<'EOF'
import sys
from pathlib import Path

from rt.deep import planning, run_files, runs
from rt.deep.config import TrainConfig

def speed(d: Path, total: int) -> str:
    """The run's latest steps/s (TensorBoard's charts/steps_per_second, per 10k steps; its
    events stay on the machine that wrote them) and the hours left at that speed."""
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        acc = EventAccumulator(str(d / runs.TB), size_guidance={"scalars": 0})
        acc.Reload()
        last = acc.Scalars("charts/steps_per_second")[-1]
    except (ImportError, KeyError, IndexError, OSError):
        return ""
    return (f"; {last.value:.1f} steps/s at step {last.step}, about "
            f"{(total - last.step) / last.value / 3600:.1f} h to go at that speed")


for d in sorted(Path(sys.argv[1]).glob("*/*/")):
    if (d / runs.CHECKPOINT).exists() and not (d / runs.FINAL).exists():
        total = TrainConfig.from_saved(run_files.read_config(d)).total_steps
        try:  # a trainer holds the run's lock while it trains
            runs.RunLock(d).acquire().release()
            held = "stopped"
        except runs.RunFolderError:
            held = "training"
        print(f"{held:>8}  {d}  ({planning.progress(d, total)}{speed(d, total)})")
EOF
    ;;
  stop)
    for q in a b; do
      if running "$q"; then kill -TERM -- "-$(cat "$QUEUES/$q.pid")" 2>/dev/null || true; fi
    done
    wait_s=${STOP_WAIT:-900}  # a checkpoint of a 1M-step Hopper buffer takes seconds
    for _ in $(seq 1 "$wait_s"); do
      running a || running b || break
      sleep 1
    done
    for q in a b; do
      if running "$q"; then echo "queue $q did not exit within $wait_s s" >&2; exit 1; fi
      echo "=== $(date -u '+%F %T') queue $q stopped" >> "$QUEUES/$q.log"
    done
    bash studies/carry_unfinished.sh keep
    # a run that finished keeps no carry parts (the sweep left its checkpoint; it is ignored)
    for d in "$RESULTS"/*/*/; do
      if [ -e "$d/final.json" ]; then rm -f -- "$d"/carry.checkpoint.*; fi
    done
    if [ "$RESULTS" = studies/results ]; then bash studies/stage_finished.sh; fi;;
  *)
    echo "usage: bash studies/mujoco.sh start|status|stop" >&2; exit 2;;
esac
