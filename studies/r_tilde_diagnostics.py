"""What r~ learned: the diagnostics of ``evals.csv`` at the last evaluation, per method.

For every finished tweaking run of the given folders (optionally only of ``--env`` and
``--gamma``): r~ on the last TD3 batch (mean, its correlation with the true r there, beside
r's mean and the mean of the critic's reward, r~ as used), the held-out ranking accuracy of
r~ beside the accuracy of the best constant r~ on the same pairs, r~'s accuracy on
equal-length pairs only (where a constant cannot help), both accuracies on the run's own
pairing (``tweak_pairing``), on MuJoCo the correlation of r~(s_t) with the forward velocity
of the evaluation episodes' steps, and, on the continuous puddles, the correlation of the
last r~ with progress (the x coordinate) over the box.
Median [min, max] over seeds, one table per (env, gamma). ``studies/testbed_study.py`` uses
the same table. The Hopper table of ``docs/results.md``::

    python studies/r_tilde_diagnostics.py studies/results/hopper-g0.97
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rt.config import flatten
from rt.deep import records
from rt.deep.config import TrainConfig
from rt.deep.envs import PUDDLE_IDS
from rt.deep.presets import describe, with_budget
from rt.deep.records import RunRecord
from rt.deep.stats import pearson

DIAGNOSTICS = (("r_tilde_mean", "mean r~ on the batch"), ("r_mean", "mean r on the batch"),
               ("used_mean", "mean critic reward on the batch (r~ as used)"),
               ("r_tilde_r_correlation", "corr(r~, r) on the batch"),
               ("r_tilde_velocity_correlation",
                "corr(r~(s_t), forward velocity) over the evaluation steps"),
               ("rank_accuracy", "held-out accuracy (paper's all-offset pairs)"),
               ("rank_accuracy_constant", "same pairs, best constant r~"),
               ("rank_accuracy_equal_length", "equal-length pairs only"),
               ("rank_accuracy_own", "held-out accuracy, the run's own pairing"),
               ("rank_accuracy_constant_own", "own pairing, best constant r~"),
               ("x_correlation", "corr(r~(s), x) over the box, t = 10"))


def x_correlation(run_dir: Path, t: int = 10, n: int = 33) -> float:
    """Correlation of the run's last r~ with the x coordinate (progress towards the goal, the
    right wall) over an n x n grid of the testbed's box at time step ``t``: a reward that pays
    progress (shaping) correlates positively; a survival bonus or a constant cost does not
    depend on x at all. NaN where r~ is constant over the grid."""
    from rt.deep.load import load_run

    fn = load_run(run_dir, "last").reward
    u = (np.arange(n) + 0.5) / n  # positions / size, in (0, 1)
    xx, yy = np.meshgrid(u, u, indexing="ij")
    obs = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float32)
    r = np.asarray(fn(obs, np.full(len(obs), t)), float)
    return pearson(r, obs[:, 0])


def used_mean(row: dict[str, float], cfg: TrainConfig) -> float:
    """The batch mean of the critic's reward, from the logged batch means of r~ and r and the
    run's options (:func:`rt.deep.tweaker.reward_as_used`): with ``tweak_standardize`` the
    standardized r~ has r's batch mean whatever r~ learned; ``combine="add"`` adds
    ``r + beta x``. Exact, since both steps are affine. The logged ``r_tilde_mean`` is
    r~ before these steps, so on a standardized run it is not what the critic sees."""
    tw = cfg.tweaker
    x = row.get("r_mean", math.nan) if tw.standardize else row.get("r_tilde_mean", math.nan)
    return row.get("r_mean", math.nan) + tw.beta * x if tw.combine == "add" else x


def last_diagnostics(run: RunRecord) -> dict[str, float]:
    """The last evaluation row of a tweaking run (a record of
    :func:`rt.deep.records.collect`), with ``used_mean`` and, on the puddles,
    ``x_correlation``."""
    cfg = run.config
    row = dict(run.evals[-1])
    row["used_mean"] = used_mean(row, cfg)
    row["x_correlation"] = x_correlation(run.path) if cfg.env in PUDDLE_IDS else math.nan
    return row


def diagnostics_table(title: str, groups: dict[str, list[dict[str, float]]]) -> str:
    """Markdown: one row per diagnostic, one column per method (median [min, max]); rows
    that no run has are left out."""
    out = [title, "| diagnostic | " + " | ".join(f"{m} (n={len(v)})" for m, v in groups.items())
           + " |", "|---" * (1 + len(groups)) + "|"]
    for key, label in DIAGNOSTICS:
        row = []
        for diags in groups.values():
            x = np.array([d.get(key, math.nan) for d in diags], float)
            x = x[np.isfinite(x)]
            row.append(f"{np.median(x):.3g} [{x.min():.3g}, {x.max():.3g}]" if x.size else "-")
        if any(cell != "-" for cell in row):
            out.append(f"| {label} | " + " | ".join(row) + " |")
    return "\n".join(out)


def matched_bonus(runs_: Sequence[RunRecord]) -> tuple[float, int, int]:
    """The constant of the matched survival-bonus control (TD3 on r + c; issue "The paper's
    claim on MuJoCo, decided", item 2), by the rule declared for ``studies/hopper-1m.toml``
    before any of its rt runs: the mean, over every evaluation row of every given run from
    its ``tweak_warmup`` on, of the excess of the critic's reward over r on the TD3 batch,
    ``used_mean - r_mean`` (:func:`used_mean`; for ``rt``, mean r~ - mean r): the survival
    bonus the critic saw on average over training. Returns (c, runs, rows); rows without
    both means are skipped; ``ValueError`` if no row is left."""
    excess, used = [], 0
    for run in runs_:
        cfg = run.config
        here = [used_mean(row, cfg) - row["r_mean"] for row in run.evals
                if row.get("step", math.nan) >= cfg.tweaker.warmup
                and math.isfinite(row.get("r_mean", math.nan))
                and math.isfinite(used_mean(row, cfg))]
        used += bool(here)
        excess += here
    if not excess:
        raise ValueError("no evaluation row with r~ and r batch means from tweak_warmup on: "
                         "no matched bonus")
    return float(np.mean(excess)), used, len(excess)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", help="folders holding run folders")
    p.add_argument("--env", default="", help="only runs of this env")
    p.add_argument("--gamma", type=float, default=None, help="only runs of this gamma")
    p.add_argument("--bonus", default="", metavar="METHOD",
                   help="print instead the matched survival bonus c of METHOD's finished "
                        "runs (matched_bonus): the constant of the control TD3 on r + c")
    args = p.parse_args(argv)
    if args.bonus:
        chosen = [r for r in records.collect(args.folders) if r.finished and r.config.tweak
                  and r.method == args.bonus and (not args.env or r.env == args.env)
                  and (args.gamma is None or r.gamma == args.gamma)]
        c, n_runs, n_rows = matched_bonus(chosen)
        print(f"matched survival bonus of {args.bonus}: c = {c:.4g} (mean of the critic's "
              f"reward minus r on the TD3 batch over {n_rows} evaluations of {n_runs} runs "
              f"from tweak_warmup on); rounded to 2 significant digits: {float(f'{c:.2g}'):g}")
        return
    cells: dict[tuple[str, float], dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for run in records.collect(args.folders):
        cfg = run.config
        if not run.finished or not cfg.tweak or (args.env and cfg.env != args.env) or \
                (args.gamma is not None and cfg.gamma != args.gamma):
            continue
        flat = flatten(cfg)
        method = with_budget(describe(flat), flat)  # two budgets of one method stay apart
        cells[(cfg.env, cfg.gamma)][method].append(last_diagnostics(run))
    for (env, gamma), groups in sorted(cells.items()):
        print(diagnostics_table(f"{env}, gamma = {gamma}, last evaluation: median [min, max] "
                                "over seeds", dict(groups)) + "\n")


if __name__ == "__main__":
    main()
