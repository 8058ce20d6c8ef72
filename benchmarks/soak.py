"""Soak check: the resident memory of one ``rt deep train`` run against its env steps.

Runs one training in this process through :func:`rt.deep.train.train` (the loop of
``rt deep train``: evaluations, ``evals.csv``, the learning-curve PNG, TensorBoard), samples
the process's RSS every ``--sample-every`` steps and prints the CPU model, a table of step
against RSS and the slope of RSS in KiB per 1k steps once the replay buffer is full.

What the numbers mean:

* the replay buffer is preallocated with ``np.zeros``, so its pages count in RSS only once
  they are written: a transition's bytes (48 B on the testbed, 124 B on Hopper) come in
  with every stored step until the buffer is full. The table shows the buffer's written
  bytes and RSS without them; the slope is fitted only to samples taken after the buffer
  is full (and after learning started), where a loop that frees what it allocates is flat
  (with ``--fit-from`` before that, to RSS less the buffer's written bytes).
  ``--buffer-size`` (default: a tenth of ``--steps``) decides where that is;
* the run is a measurement: no checkpoint is written (``--checkpoint-every`` adds periodic
  ones, to measure them too), the run ends after ``--steps`` steps without the final
  re-evaluation, and its folder (a temporary one, or a ``--run-dir`` that did not exist)
  is deleted at the end unless ``--keep-run-dir``;
* SIGTERM / Ctrl-C stop the run early (``rt deep train``'s handler) and the table so far
  is printed.

Usage (the options after ``--`` are ``rt deep train``'s, ``--preset`` included; those of
the soak itself win over them)::

    nohup python benchmarks/soak.py > soak.log 2>&1 &            # 1M testbed steps
    nohup python benchmarks/soak.py --env Hopper-v5 --steps 300000 > soak-hopper.log 2>&1 &
    python benchmarks/soak.py --steps 60000 --buffer-size 10000 -- --hidden 64 64
    python benchmarks/soak.py --steps 60000 -- --preset rt --eval-every 1000

``--max-slope K`` exits 1 when the fitted slope exceeds K KiB per 1k steps (2 when too few
samples were taken to fit one).
"""

from __future__ import annotations

import argparse
import gc
import math
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psutil

import rt.deep.train as train_module
from rt.config import MAX_STEPS, add_dataclass_args, from_namespace
from rt.deep import run_files
from rt.deep.buffer import EpisodeReplayBuffer
from rt.deep.commands.train import expand_argv
from rt.deep.config import TrainConfig

#: The arrays of :class:`rt.deep.buffer.EpisodeReplayBuffer`, one row per transition.
BUFFER_ARRAYS = ("obs", "action", "reward", "next_obs", "not_done", "episode")


@dataclass(frozen=True)
class Sample:
    """One RSS sample: after ``step`` env steps, ``seconds`` into the run."""

    step: int
    rss: int
    buffer: int
    evals: int
    full_collections: int
    seconds: float


def buffer_bytes(buffer: EpisodeReplayBuffer) -> int:
    """Bytes of ``buffer``'s arrays written so far (rows ``0 .. min(total, capacity) - 1``),
    i.e. the buffer's share of RSS: the rest of its ``np.zeros`` pages were never touched."""
    rows = min(buffer.total, buffer.capacity)
    return sum(getattr(buffer, name)[:1].nbytes * rows for name in BUFFER_ARRAYS)


def fit_slope(samples: list[Sample], start: int) -> tuple[float, int] | None:
    """Least-squares slope of RSS less the buffer's written bytes, in KiB per 1k steps, over
    the samples at steps >= ``start`` (once the buffer is full: the slope of RSS), and how
    many samples it used; None with fewer than 3."""
    used = [s for s in samples if s.step >= start]
    if len(used) < 3:
        return None
    x = np.array([s.step for s in used], dtype=np.float64)
    y = np.array([s.rss - s.buffer for s in used], dtype=np.float64)
    slope = np.polyfit(x, y, 1)[0]  # bytes per step
    return float(slope * 1000 / 1024), len(used)


def parse(argv: list[str]) -> tuple[argparse.Namespace, TrainConfig]:
    """The soak's options and the run's :class:`rt.deep.train.TrainConfig` (``argv``: the
    soak's options, then ``--`` and ``rt deep train``'s)."""
    own, train_argv = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv \
        else (argv, [])
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="options after -- go to rt deep train")
    p.add_argument("--env", default="rt/ContinuousPuddle-v0", help="gymnasium env id")
    p.add_argument("--steps", type=int, default=1_000_000, help="env steps of the run")
    p.add_argument("--sample-every", type=int, default=10_000,
                   help="env steps between RSS samples")
    p.add_argument("--buffer-size", type=int, default=None,
                   help="replay capacity (default: steps // 10, so that it fills early)")
    p.add_argument("--checkpoint-every", type=int, default=0,
                   help="periodic checkpoints every k steps (default 0: none)")
    p.add_argument("--fit-from", type=int, default=None,
                   help="fit the slope to samples from this step on (default: the first "
                        "sample after the buffer is full and learning started)")
    p.add_argument("--run-dir", default="", help="run folder (default: a temporary one)")
    p.add_argument("--keep-run-dir", action="store_true", help="keep the run folder")
    p.add_argument("--csv", default="", help="also write the table to this CSV file")
    p.add_argument("--max-slope", type=float, default=None,
                   help="exit 1 if the slope exceeds this many KiB per 1k steps")
    ns = p.parse_args(own)
    for name in ("steps", "sample_every"):
        if getattr(ns, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if ns.buffer_size is None:
        ns.buffer_size = max(1, ns.steps // 10)
    tp = argparse.ArgumentParser(prog="rt deep train (after --)")
    add_dataclass_args(tp, TrainConfig)
    base = from_namespace(TrainConfig, tp.parse_args(expand_argv(train_argv)))
    # total_steps one past --steps and stop_at=--steps (main): the loop stops there without
    # the final evaluation and the final checkpoint
    cfg = base.replace(env=ns.env, total_steps=ns.steps + 1, buffer_size=ns.buffer_size,
                       checkpoint_every=ns.checkpoint_every or MAX_STEPS, progress=False,
                       resume=False, overwrite=False)
    return ns, cfg


def main(argv: list[str] | None = None) -> int:
    ns, cfg = parse(sys.argv[1:] if argv is None else argv)
    run_dir = Path(ns.run_dir) if ns.run_dir else Path(tempfile.mkdtemp(prefix="rt-soak-"))
    # only a folder made for this soak is deleted (rt deep train refuses one holding a run)
    ours = not ns.run_dir or not run_dir.exists()
    cfg = cfg.replace(run_dir=str(run_dir))
    proc = psutil.Process()
    samples: list[Sample] = []
    full = [0]

    def count_full_collections(phase: str, info: dict) -> None:
        full[0] += phase == "stop" and info["generation"] == 2

    gc.callbacks.append(count_full_collections)
    t0 = time.perf_counter()
    real_step = train_module._train_step

    def step(trainer, *args, **kwargs) -> None:
        real_step(trainer, *args, **kwargs)
        if trainer.step % ns.sample_every == 0:
            samples.append(Sample(trainer.step, proc.memory_info().rss,
                                  buffer_bytes(trainer.buffer), len(trainer.evals), full[0],
                                  time.perf_counter() - t0))
            s = samples[-1]
            print(f"{s.step:>10} {s.rss / 2**20:10.1f} {s.buffer / 2**20:8.1f} "
                  f"{(s.rss - s.buffer) / 2**20:12.1f} {s.evals:6d} {s.full_collections:5d} "
                  f"{s.seconds:8.0f}", flush=True)

    print(f"cpu: {run_files.cpu_model()}  ({psutil.cpu_count()} logical CPUs)")
    print(f"python {platform.python_version()}, libc {' '.join(platform.libc_ver())}, "
          f"torch {run_files.versions().get('torch', '?')}")
    print(f"run: {cfg.command(run_dir)}  (stops at step {ns.steps})")
    print(f"start: rss {proc.memory_info().rss / 2**20:.1f} MiB, buffer capacity "
          f"{min(cfg.buffer_size, cfg.total_steps)} transitions")
    print(f"{'step':>10} {'RSS MiB':>10} {'buf MiB':>8} {'RSS-buf MiB':>12} {'evals':>6} "
          f"{'fullGC':>5} {'seconds':>8}", flush=True)
    train_module._train_step = step
    try:
        train_module.train(cfg, stop_at=ns.steps)
    finally:
        train_module._train_step = real_step
        gc.callbacks.remove(count_full_collections)
        if ours and not ns.keep_run_dir:
            shutil.rmtree(run_dir, ignore_errors=True)

    capacity = min(cfg.buffer_size, cfg.total_steps)
    learning = max(cfg.start_steps, cfg.tweaker.warmup if cfg.tweak else 0)
    start = ns.fit_from
    if start is None:
        after = [s.step for s in samples if s.step > max(capacity, learning)]
        start = after[0] if after else math.inf
    if ns.csv:
        lines = ["step,rss_bytes,buffer_bytes,evals,full_collections,seconds"]
        lines += [f"{s.step},{s.rss},{s.buffer},{s.evals},{s.full_collections},"
                  f"{s.seconds:.1f}" for s in samples]
        Path(ns.csv).write_text("\n".join(lines) + "\n")
    fit = fit_slope(samples, start) if math.isfinite(start) else None
    if fit is None:
        print(f"slope: not fitted (fewer than 3 samples after step {start}: the buffer of "
              f"{capacity} transitions fills at that step; use a smaller --buffer-size or "
              "more --steps)")
        return 0 if ns.max_slope is None else 2
    slope, n = fit
    used = [s for s in samples if s.step >= start]
    first, last = used[0], used[-1]
    filled = first.step >= capacity
    print(f"slope of RSS{'' if filled else ' less the buffer'} "
          f"{'after the buffer is full' if filled else 'from --fit-from on'} (steps "
          f"{first.step}-{last.step}, {n} samples): {slope:.2f} KiB per 1k steps = "
          f"{slope * 1000 / 1024:.1f} MiB per 1M steps; RSS {first.rss / 2**20:.1f} -> "
          f"{last.rss / 2**20:.1f} MiB, less the buffer {(first.rss - first.buffer) / 2**20:.1f}"
          f" -> {(last.rss - last.buffer) / 2**20:.1f} MiB")
    if ns.max_slope is not None and slope > ns.max_slope:
        print(f"FAIL: slope {slope:.2f} > --max-slope {ns.max_slope}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
