"""Resident memory of the training loop: nothing may grow with the steps once the replay
buffer is full.

Two causes of growth were found (the issue: about 0.9 KiB per env step on the testbed):

* every evaluation drew ``learning_curve.png`` with a fresh matplotlib figure, a reference
  cycle (about 1 MiB with its Agg canvas) that ``plt.close`` does not free: only a full
  collection of the cyclic GC does, and CPython defers those while the pending objects are
  few next to the long-lived ones (torch, gymnasium: ~40 evaluations apart here);
* a checkpoint copies the stored transitions about five times over (state dict, serialized
  bytes, the checksummed file image); :func:`rt.deep.cpu.tune_allocator` tells glibc never
  to give freed memory back, so RSS kept each checkpoint's peak, ~250 B per stored
  transition on the testbed.

The RSS checks run in a fresh interpreter, so that the heap this test process has built
up cannot absorb (or add) the growth they look for; each bound is explained where it is
set, far from both the flat line and the growth without the fix.
"""

from __future__ import annotations

import csv
import gc
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rt.deep import run_files, runs
from rt.deep.cpu import _libc

ROOT = Path(__file__).resolve().parents[1]
MiB = 2**20
glibc = pytest.mark.skipif(_libc() is None, reason="glibc malloc only (rt.deep.cpu)")


def _live_figures() -> int:
    """matplotlib figures the cyclic GC still tracks: alive, or garbage not yet collected."""
    from matplotlib.figure import Figure

    return sum(issubclass(type(o), Figure) for o in gc.get_objects())


def test_the_learning_curve_frees_its_figure_without_waiting_for_the_collector(tmp_path):
    rows = [{"step": float(s), "return_mean": -5.0, "return_std": 0.5} for s in range(0, 60, 5)]
    gc.collect()
    before = _live_figures()
    gc.disable()  # as between two of CPython's (rare) full collections in a training process
    try:
        for _ in range(3):
            run_files.plot_learning_curve(tmp_path, rows, "title")
        left = _live_figures() - before
    finally:
        gc.enable()
    assert (tmp_path / runs.CURVE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert left == 0, f"{left} learning-curve figures left for the cyclic GC"


def _python(*args: str) -> str:
    """stdout of ``python *args`` in a fresh interpreter (fails the test on an error)."""
    done = subprocess.run([sys.executable, *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


@glibc
@pytest.mark.slow
def test_rss_stays_flat_over_many_evaluations_once_the_buffer_is_full(tmp_path):
    # benchmarks/soak.py on a tiny run: the buffer (200 transitions) is full at step 200 and
    # learning starts there; from step 400 to 1600 come 24 evaluations, each with its
    # evals.csv, learning curve and TensorBoard scalars. Without the fix each left about
    # 0.7 MiB (measured: 17.4 MiB over these 24); with it RSS moved by 0.2 MiB. 6 MiB is
    # 3x below the first and far above the second.
    table = tmp_path / "soak.csv"
    _python(str(ROOT / "benchmarks" / "soak.py"), "--steps", "1600", "--sample-every", "200",
            "--buffer-size", "200", "--csv", str(table), "--run-dir", str(tmp_path / "run"),
            "--", "--hidden", "16", "16", "--batch-size", "32", "--start-steps", "200",
            "--eval-every", "50", "--eval-episodes", "1")
    rss = {int(r["step"]): int(r["rss_bytes"]) for r in csv.DictReader(table.open())}
    assert sorted(rss) == list(range(200, 1601, 200))
    growth = rss[1600] - rss[400]
    assert growth < 6 * MiB, f"RSS grew {growth / MiB:.1f} MiB over 24 evaluations"


@glibc
@pytest.mark.slow
def test_rss_does_not_keep_the_peak_of_each_checkpoint(tmp_path):
    # A trainer whose buffer pages are all written first (so that they are in RSS before
    # the first measurement), then checkpoints as if 20k, 50k, ..., 200k transitions were
    # stored (what a 200k-step run writes). Each copies ~5x its 48 B per stored transition:
    # without the fix RSS kept each peak, ~250 B x 180k extra transitions = ~43 MiB
    # (measured 42.9 MiB); with it the freed copies go back (measured: 24 KiB).
    # 12 MiB is 3.5x below the first and far above the second.
    out = _python("-c", textwrap.dedent("""
        import sys
        from pathlib import Path
        import psutil
        from rt.deep.cpu import setup_cpu
        from rt.deep.envs import PUDDLE_ID
        from rt.deep.config import TrainConfig
        from rt.deep.train import Trainer

        setup_cpu(1)  # as rt deep train: the tuned allocator
        run_dir = Path(sys.argv[1])
        cap = 200_000
        cfg = TrainConfig.flat(env=PUDDLE_ID, total_steps=cap, buffer_size=cap,
                               hidden=(16, 16), progress=False, run_dir=str(run_dir))
        run_dir.mkdir()
        trainer = Trainer(cfg, run_dir)
        b = trainer.buffer
        for name in ("obs", "action", "reward", "next_obs", "not_done", "episode"):
            getattr(b, name).fill(1)
        proc = psutil.Process()
        rss = []
        for n in (20_000, 50_000, 100_000, 150_000, 200_000):
            b.size = b.total = n
            b.ptr = n % cap
            trainer.save_checkpoint()
            rss.append(proc.memory_info().rss)
        print(rss[-1] - rss[0])
    """), str(tmp_path / "run"))
    growth = int(out.split()[-1])
    assert growth < 12 * MiB, f"RSS grew {growth / MiB:.1f} MiB over 4 checkpoints"
