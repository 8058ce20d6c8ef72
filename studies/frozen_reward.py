"""Issue "Use what a run learned": a fresh agent on a frozen r~ against TD3 and online RT.

Reads the testbed runs of the three methods (TD3, online reward tweaking, and TD3 trained on
the frozen last r~ of each RT run: ``rt deep train --reward-from RUN --reward-from-which
last``) and prints, per method over seeds, the final return of the last policy and of the best
checkpoint and the training steps until the evaluated policy first reached the goal (its
episode ended before the time limit T = 100 with a return above the trap's -60; "never"
counts as the run's length), each as
IQM with a 95% percentile-bootstrap CI (:func:`rt.deep.report.iqm_ci`, Agarwal et al. 2021)
and mean. Regenerate the table of ``docs/results.md`` with::

    python studies/frozen_reward.py runs/studies/testbed runs/studies/testbed-frozen \
        runs/studies/testbed-timecost

(the runs: ``/tmp/study_chain.sh`` of 2026-12-16, i.e. ``rt deep sweep --study
studies/testbed.toml --grid env=rt/ContinuousPuddle-v0 --grid gamma=0.5 --grid
method=td3,rt,rt-calibrated``, the ``--reward-from`` runs it lists, and the time-cost
control ``rt deep sweep --study studies/testbed.toml --grid env=rt/ContinuousPuddle-v0
--grid gamma=0.5 --grid method=td3 --grid alive_bonus=-1 --out runs/studies/testbed-timecost``:
TD3 on r - 1 per step, which is what a constant negative r~ ("shorter wins") amounts to).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from rt.config import flatten
from rt.deep import runs
from rt.deep.presets import method_of
from rt.deep.report import iqm_ci
from rt.deep.train import TrainConfig


def steps_to_goal(run_dir: Path, T: int = 100) -> float:
    """First evaluation step whose policy's episode ended before ``T`` with a return above the
    trap's -60 (it reached the goal: on the base testbed only the goal ends an episode early;
    on the trap variant the trap does too, with a total of at most -60); the run's last step
    if none did."""
    rows = runs.read_evals(run_dir)
    for row in rows:
        if row["episode_length"] < T and row["return_mean"] > -60:
            return row["step"]
    return rows[-1]["step"] if rows else math.nan


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", help="folders holding run folders")
    p.add_argument("--env", default="rt/ContinuousPuddle-v0")
    p.add_argument("--gamma", type=float, default=0.5)
    p.add_argument("--reps", type=int, default=20_000)
    args = p.parse_args(argv)
    table: dict[str, dict[str, list[float]]] = {}
    for folder in args.folders:
        for run_dir in sorted(Path(folder).iterdir()):
            if not (run_dir / runs.FINAL).exists():
                continue
            cfg = TrainConfig.from_saved(runs.read_config(run_dir))
            if cfg.env != args.env or cfg.gamma != args.gamma:
                continue
            final = runs.read_json(run_dir / runs.FINAL)
            name = method_of(flatten(cfg))
            if name == "custom" and cfg.alive_bonus and not cfg.tweak:
                name = f"td3, r {cfg.alive_bonus:+g} per step"  # e.g. the time-cost control
            m = table.setdefault(name, {"last": [], "best": [], "steps": []})
            m["last"].append(final["last"]["mean"])
            m["best"].append(final["best"]["mean"])
            m["steps"].append(steps_to_goal(run_dir))
    print(f"{args.env}, gamma = {args.gamma}: IQM [95% CI] (mean) over seeds")
    print("| method | n | last policy | best checkpoint | steps until the goal is first reached "
          "| seeds whose last policy reaches the goal |")
    print("|---|---|---|---|---|---|")
    for name, m in table.items():
        cells = []
        for key, digits in (("last", 1), ("best", 1), ("steps", 0)):
            x = np.asarray(m[key])
            iqm, lo, hi = iqm_ci(x, reps=args.reps, seed=0)
            cells.append(f"{iqm:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}] "
                         f"({x.mean():.{digits}f})")
        goal = sum(v > -50 for v in m["last"])
        n = len(m["last"])
        print(f"| {name} | {n} | " + " | ".join(cells) + f" | {goal}/{n} |")


if __name__ == "__main__":
    main()
