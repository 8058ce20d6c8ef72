"""The testbed study (issues "Deep reward tweaking, measured" and "Use what a run learned").

Reads finished runs of the continuous puddle testbeds (``studies/testbed.toml``: the base env,
the absorbing-goal and the terminal-trap variants of :mod:`rt.deep.envs`; every method preset
of :mod:`rt.deep.presets` and the fresh agents on a frozen r~, ``rt deep train --reward-from
RUN --reward-from-which last``) and writes, as Markdown on stdout and, with ``--out DIR``, as
``DIR/testbed_study.md`` and ``DIR/testbed_study.png``:

1. an overview per env: per method and gamma, the IQM of the last policy's final return with
   its 95% percentile-bootstrap CI over seeds (:func:`rt.deep.stats.iqm_ci`, Agarwal et al.
   2021) and the seeds whose last policy reaches the goal (and, on the trap variant, ends in
   the trap);
2. per (env, gamma): last policy, best checkpoint (optimistic: the max over evaluations) and
   the training steps until an evaluated policy first reached the goal (see "goal" below),
   each as IQM [95% CI] (mean);
3. per (env, gamma), what r~ is at the last evaluation (``evals.csv`` diagnostics, median
   [min, max] over seeds): r~ on the TD3 batch beside r, held-out ranking accuracy beside a
   constant r~'s on the same pairs, on equal-length pairs and on the run's own pairing, and
   the correlation of the last r~ with progress (the x coordinate) over the box;
4. the figure: IQM and CI of the last return, and the fraction of seeds that reach the goal,
   against gamma, one column per env.

Outcomes (exact, from the envs' totals; the start and the evaluation are deterministic):
"goal" means the policy beats puddle-staying, a return above -50, which only a path that
reaches the goal can (one that never reaches it collects at most -0.5 a step for 100 steps,
in all three envs; a long detour that reaches the goal with less is not counted); "trap"
means, on the trap variant, that the episode ended before T = 100 with a return of at most
-60 (the trap's reward; every path to the goal totals more). Regenerate the tables and
figure of ``docs/results.md`` with::

    python studies/testbed_study.py studies/results/testbed studies/results/testbed-frozen \\
        --out docs/figures/testbed_study
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from rt.config import flatten
from rt.deep import records
from rt.deep.envs import PUDDLE_T, PUDDLE_TOTALS, PUDDLE_TRAP_ID
from rt.deep.figures import figure_legend
from rt.deep.presets import describe, method_of
from rt.deep.records import RunRecord, pooled_precisions
from rt.deep.report import publish
from rt.deep.stats import iqm_ci

sys.path.insert(0, str(Path(__file__).resolve().parent))  # run as a script or loaded by path
from r_tilde_diagnostics import diagnostics_table, last_diagnostics  # noqa: E402

T = PUDDLE_T
#: the testbeds' totals (rt.deep.envs.PUDDLE_TOTALS): puddle-staying, the trap at once
GOAL_ABOVE = PUDDLE_TOTALS[PUDDLE_TRAP_ID]["puddle"]
TRAP_AT_MOST = PUDDLE_TOTALS[PUDDLE_TRAP_ID]["trap"]
OPTIMAL = PUDDLE_TOTALS[PUDDLE_TRAP_ID]["optimal"]
ORDER = ("td3", "td3, r -1 per step", "alive-bonus", "constant-cost", "rt", "rt-calibrated",
         "frozen-last", "frozen-best", "rt-authors")



def short(env: str) -> str:
    return env.split("/")[-1]


def steps_to_goal(rows: list[dict[str, float]]) -> float:
    """First evaluation step whose policy beat puddle-staying (return above -50: it reached
    the goal); the run's last step if none did."""
    for row in rows:
        if row["return_mean"] > GOAL_ABOVE:
            return row["step"]
    return rows[-1]["step"] if rows else math.nan


def run_record(run: RunRecord) -> dict:
    """A finished run's record (of :func:`rt.deep.records.collect`): seed, last, best,
    length, steps to the goal, goal / trap flags, the precision it computed in and
    (tweaking runs) the last evaluation's diagnostics (``"diag"``).
    ``studies/tweak_budget.py`` reads its runs with it too."""
    cfg, final = run.config, run.final
    last = final["last"]
    rec = {"seed": cfg.seed, "run": str(run.path), "last": last["mean"],
           "best": final["best"]["mean"], "steps": steps_to_goal(list(run.evals)),
           "goal": last["mean"] > GOAL_ABOVE,
           "trap": cfg.env == PUDDLE_TRAP_ID and last["length"] < T
           and last["mean"] <= TRAP_AT_MOST,
           "precision": run.precision}
    if cfg.tweak:
        rec["diag"] = last_diagnostics(run)
    return rec


def method_name(cfg) -> str:
    """The testbed's name of a run's method: its preset (:func:`rt.deep.presets.method_of`),
    ``"td3, r <bonus> per step"`` for TD3 with an alive bonus added to r (the time-cost
    control), else its nearest preset and what differs (an ablation)."""
    method = method_of(flatten(cfg))
    if method == "custom" and not cfg.tweak and cfg.alive_bonus and cfg.reward_scale == 1.0:
        return f"td3, r {cfg.alive_bonus:+g} per step"  # e.g. the time-cost control
    return describe(flatten(cfg)) if method == "custom" else method


def collect(folders: list[str]) -> dict[tuple[str, float, str], list[dict]]:
    """(env, gamma, method) -> one record per finished run (:func:`run_record`) of the study
    folders or folders of run folders ``folders`` (:func:`rt.deep.records.collect`)."""
    cells: dict[tuple[str, float, str], list[dict]] = defaultdict(list)
    for run in records.collect(folders):
        if run.finished:
            cfg = run.config
            cells[(cfg.env, float(cfg.gamma), method_name(cfg))].append(run_record(run))
    for (env, gamma, method), recs in cells.items():
        seeds = [r["seed"] for r in recs]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"{env} gamma={gamma} {method}: a seed twice among "
                             f"{[r['run'] for r in recs]}")
    return cells


def _methods(cells, env: str) -> list[str]:
    here = {m for (e, _, m) in cells if e == env}
    return sorted(here, key=lambda m: (ORDER.index(m) if m in ORDER else len(ORDER), m))


def _iqm_cell(x, reps: int, digits: int = 1, mean: bool = True) -> str:
    x = np.asarray(x, float)
    iqm, lo, hi = iqm_ci(x, reps=reps, seed=0)
    ci = f" [{lo:.{digits}f}, {hi:.{digits}f}]" if np.isfinite(lo) else ""
    return f"{iqm:.{digits}f}{ci}" + (f" ({x.mean():.{digits}f})" if mean else "")


def overview(cells, env: str, reps: int) -> str:
    gammas = sorted({g for (e, g, _) in cells if e == env})
    trap = "Trap" in env
    out = [f"{short(env)}: last policy, IQM [95% CI] over seeds; goal: seeds whose last policy "
           "reaches it" + ("; trap: seeds whose last policy ends in the trap" if trap else ""),
           "| method | " + " | ".join(f"gamma = {g}" for g in gammas) + " |",
           "|---" * (1 + len(gammas)) + "|"]
    for m in _methods(cells, env):
        row = []
        for g in gammas:
            recs = cells.get((env, g, m), [])
            if not recs:
                row.append("-")
                continue
            n, goal = len(recs), sum(r["goal"] for r in recs)
            text = f"{_iqm_cell([r['last'] for r in recs], reps, mean=False)}; goal {goal}/{n}"
            if trap:
                text += f", trap {sum(r['trap'] for r in recs)}/{n}"
            row.append(text)
        out.append(f"| {m} | " + " | ".join(row) + " |")
    return "\n".join(out)


def detail(cells, env: str, gamma: float, reps: int) -> str:
    out = [f"{short(env)}, gamma = {gamma}: IQM [95% CI] (mean) over seeds",
           "| method | n | last policy | best checkpoint (optimistic) | steps until the goal is "
           "first reached | goal | trap |", "|---|---|---|---|---|---|---|"]
    for m in _methods(cells, env):
        recs = cells.get((env, gamma, m), [])
        if not recs:
            continue
        n = len(recs)
        out.append(f"| {m} | {n} | {_iqm_cell([r['last'] for r in recs], reps)} | "
                   f"{_iqm_cell([r['best'] for r in recs], reps)} | "
                   f"{_iqm_cell([r['steps'] for r in recs], reps, digits=0)} | "
                   f"{sum(r['goal'] for r in recs)}/{n} | {sum(r['trap'] for r in recs)}/{n} |")
    return "\n".join(out)


def diagnostics(cells, env: str, gamma: float) -> str:
    groups = {m: [r["diag"] for r in cells[(env, gamma, m)] if "diag" in r]
              for m in _methods(cells, env) if (env, gamma, m) in cells}
    groups = {m: v for m, v in groups.items() if v}
    if not groups:
        return ""
    return diagnostics_table(f"{short(env)}, gamma = {gamma}, what r~ is at the last "
                             "evaluation: median [min, max] over seeds", groups)


def figure(cells, reps: int):
    """IQM of the last return (95% CI bars) and the fraction of seeds reaching the goal against
    gamma, one column per env, one colour per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({e for (e, _, _) in cells})
    all_methods = sorted({m for (_, _, m) in cells},
                         key=lambda m: (ORDER.index(m) if m in ORDER else len(ORDER), m))
    color = {m: f"C{i}" for i, m in enumerate(all_methods)}
    fig, axes = plt.subplots(2, len(envs), figsize=(5.2 * len(envs), 7.4), squeeze=False,
                             sharex=True)
    for col, env in enumerate(envs):
        top, bottom = axes[0, col], axes[1, col]
        methods = _methods(cells, env)
        for k, m in enumerate(methods):
            gs = sorted(g for (e, g, mm) in cells if e == env and mm == m)
            dx = 0.008 * (k - (len(methods) - 1) / 2)  # side by side, not on top of another
            stats = [iqm_ci([r["last"] for r in cells[(env, g, m)]], reps=reps, seed=0)
                     for g in gs]
            iqm = np.array([s[0] for s in stats])
            lo, hi = np.array([s[1] for s in stats]), np.array([s[2] for s in stats])
            goal = [np.mean([r["goal"] for r in cells[(env, g, m)]]) for g in gs]
            x = np.array(gs) + dx
            top.errorbar(x, iqm, yerr=np.abs(np.vstack([iqm - lo, hi - iqm])), fmt="-o",
                         color=color[m], label=m, lw=1.6, ms=4, capsize=3)
            bottom.plot(x, goal, "-o", color=color[m], label=m, lw=1.6, ms=4)
        top.axhline(OPTIMAL, color="k", ls=":", lw=1)
        top.axhline(GOAL_ABOVE, color="0.5", ls="--", lw=1)
        top.set_title(f"{short(env)}\n(optimum {OPTIMAL:g} dotted, puddle-staying "
                      f"{GOAL_ABOVE:g} dashed)",
                      fontsize=10)
        top.set_ylabel("last policy's return: IQM, 95% CI")
        bottom.set_ylabel("fraction of seeds reaching the goal")
        bottom.set_ylim(-0.05, 1.05)
        bottom.set_xlabel(r"$\gamma$ (the testbed's $\gamma_{crit} = 1/\sqrt{2}$)")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    axes[1, 0].set_xticks(sorted({g for (_, g, _) in cells}))  # the x axis is shared
    figure_legend(fig, axes[0], bottom=0.05)
    return fig


def mixed_precision(cells) -> list[str]:
    """A line per cell (env, gamma, method) whose seeds computed in different precisions
    (``auto`` resolves per machine): the tables print them as warnings above themselves."""
    return pooled_precisions(((env, gamma, method), f"{short(env)} gamma={gamma:g} {method}",
                              r["seed"], r["precision"])
                             for (env, gamma, method), recs in cells.items()
                             for r in recs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", help="folders holding run folders")
    p.add_argument("--out", default="", help="also write testbed_study.md / .png here")
    p.add_argument("--reps", type=int, default=20_000, help="bootstrap resamples")
    args = p.parse_args(argv)
    cells = collect(args.folders)
    if not cells:
        print(f"no finished runs in {args.folders}", file=sys.stderr)
        return 1
    command = "python studies/testbed_study.py " + " ".join(
        [*args.folders, *(["--out", args.out] if args.out else []),
         *([] if args.reps == 20_000 else ["--reps", str(args.reps)])])
    parts = []
    for env in sorted({e for (e, _, _) in cells}):
        parts.append(overview(cells, env, args.reps))
        for gamma in sorted({g for (e, g, _) in cells if e == env}):
            parts.append(detail(cells, env, gamma, args.reps))
            d = diagnostics(cells, env, gamma)
            if d:
                parts.append(d)
    publish(parts, command=command, warnings=mixed_precision(cells), out=args.out,
            stem="testbed_study", figure=lambda: figure(cells, args.reps))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
