"""The tweaker-budget study (issue 26, "The compute that reward tweaking needs", item 2).

Reads the finished runs of ``studies/tweak-budget.toml`` (run by ``studies/tweak_budget.sh``:
the three continuous puddle testbeds of :mod:`rt.deep.envs`, methods ``rt`` and
``rt-calibrated-paper``, gamma 0.5, seeds 0-9, at the budget points ``tweak_every`` x
``tweak_subsample`` = 12 x 10, 4 x 10, 4 x 25 and 4 x all states, the paper's, and the
paper's budget with a narrower MLP, ``tweak_hidden`` 64-64 and 128-128) and writes, as
Markdown on stdout and, with ``--out DIR``, as ``DIR/tweak_budget.md`` and
``DIR/tweak_budget.png``:

1. per env, one row per (method, budget point), the paper's point first:

   * the budget: ``tweak_every`` (env steps between tweaker updates) and ``tweak_subsample``
     (states kept per segment, "all" for 0), plus ``tweak_segments``, ``tweak_max_len`` and
     ``tweak_hidden`` where they are not the paper's (256, 100, 256-256-256);
   * tweaker FLOPs per environment step: the mean over seeds of ``final.json``'s
     ``tweak_rows`` (states the tweaker's updates evaluated, forward and backward) times
     :func:`rt.deep.tweaker.flops_per_row` of the tweaker's input width and hidden widths,
     divided by the run's ``total_steps``; the input width is that of ``rt/deep/train.py``'s
     tweaker, the env's observation with the remaining-time feature (3 on the puddles, mode
     ``finite``), and the ratio of that to the paper point's FLOPs in the same (env, method);
   * steps/s: the median over seeds of the env steps/s of the process that trained the run
     (``timing.json``'s ``steps_per_second`` times ``seeds_in_process``: a K-seed process,
     ``--stack-seeds``, shares its wall time among K runs) ("k/n" says
     how many seeds have one where not all do; "-": none, the study's first runs predate the
     file). The runs shared two cores with other training, so this is a run's cost there,
     not a clean timing of the code (``benchmarks/deep.py`` times that);
   * held-out ranking accuracy of the last r~ (``evals.csv`` ``rank_accuracy`` at the last
     evaluation, the paper's all-offset pairs on held-out episodes), median [min, max] over
     seeds, beside the median accuracy of the best constant r~ on the same pairs
     (``rank_accuracy_constant``) and the difference of the medians from the paper point's,
     in points (0.01 = 1 point);
   * corr(r~, x): the median correlation of the last r~ with progress, the x coordinate,
     over the box (:func:`r_tilde_diagnostics.x_correlation`);
   * goal and trap: seeds whose last policy reaches the goal (return above -50), and on the
     trap variant ends in the trap (:mod:`testbed_study`'s outcomes, exact from the envs'
     totals);
   * the last policy's return (``final.json`` ``last.mean``): IQM [95% CI] over seeds
     (:func:`rt.deep.stats.iqm_ci`, percentile bootstrap), and n, the number of seeds;

2. the chosen budget (:func:`choose`): the cheapest budget point whose last-policy IQM and
   the paper point's each lie inside the other's 95% CI, and whose median held-out
   accuracy is within 1 point of the paper point's, in every env and method, with at least
   10 seeds in each cell; "none yet" and the cells that still lack seeds where the data
   do not decide it;
   then the secondary analysis, named as chosen after the 64-64 point's first cell: the
   same rule with a one-sided accuracy check (no more than 1 point *less* accurate), and a
   reading aid (:func:`noise_text`): how often an identical budget fails the 1-point check
   by the seeds' spread, and each difference's permutation p;
3. the figure: per env, the IQM and CI of the last return and the median held-out accuracy
   (min-max bars; the constant r~'s dotted) against tweaker FLOPs per step on a log axis,
   one line per method, the paper's point ringed.

Regenerate the table and figure of ``docs/results.md`` ("Tweaker budget") with::

    python studies/tweak_budget.py studies/results/tweak-budget --out docs/figures/tweak_budget
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from rt.config import flatten
from rt.deep import records, run_files, runs
from rt.deep.config import TrainConfig
from rt.deep.envs import PUDDLE_IDS, make_env
from rt.deep.figures import figure_legend
from rt.deep.presets import describe
from rt.deep.records import pooled_precisions
from rt.deep.report import publish
from rt.deep.stats import iqm_ci
from rt.deep.tweaker import flops_per_row

sys.path.insert(0, str(Path(__file__).resolve().parent))  # run as a script or loaded by path
from testbed_study import GOAL_ABOVE, run_record, short  # noqa: E402


class Budget(NamedTuple):
    """A tweaker budget point: the options that set the tweaker's compute per env step."""

    every: int
    subsample: int
    segments: int
    max_len: int
    hidden: tuple[int, ...]


def budget_of(cfg: TrainConfig) -> Budget:
    """The budget point of a run's config."""
    tw = cfg.tweaker
    return Budget(int(tw.every), int(tw.subsample), int(tw.segments), int(tw.max_len),
                  tuple(int(h) for h in tw.hidden))


#: The paper's budget: the defaults of :class:`rt.deep.tweaker.TweakerConfig` (an update
#: every 4 steps over 256 segments of up to 100 states, every state, MLP 256-256-256).
PAPER = budget_of(TrainConfig())
#: The study's grid (``studies/tweak-budget.toml`` and the loop of ``studies/tweak_budget.sh``;
#: a test checks they agree): what a complete study holds.
ENVS: tuple[str, ...] = PUDDLE_IDS
METHODS: tuple[str, ...] = ("rt", "rt-calibrated-paper")
#: The first four points thin the data the paper's MLP sees (every, subsample); the two
#: width points, added on 2026-12-25 after the 1/30 point had failed on the base env (the
#: rule of :func:`choose` unchanged), keep every update and every state and narrow the MLP:
#: 64-64 is the testbed study's own tweaker width (studies/testbed.toml), at which rt
#: reached the goal on 10/10 seeds at gamma 0.5, known before this study.
POINTS: tuple[Budget, ...] = (
    *(PAPER._replace(every=e, subsample=m) for e, m in ((12, 10), (4, 10), (4, 25), (4, 0))),
    *(PAPER._replace(hidden=h) for h in ((64, 64), (128, 128))))
SEEDS = 10
#: held-out accuracy within this of the paper point's (1 point)
ACCURACY_WITHIN = 0.01
#: the tweaker's input width on the puddles (x, y, remaining time): for :func:`nominal_ratio`
PUDDLE_INPUTS = 3


def label(b: Budget) -> str:
    """``"every 4, subsample all"``, plus segments, max_len and hidden where not the paper's."""
    parts = [f"every {b.every}", f"subsample {b.subsample or 'all'}"]
    if b.segments != PAPER.segments:
        parts.append(f"segments {b.segments}")
    if b.max_len != PAPER.max_len:
        parts.append(f"max_len {b.max_len}")
    if b.hidden != PAPER.hidden:
        parts.append("hidden " + ("-".join(map(str, b.hidden)) or "none (linear)"))
    return ", ".join(parts)


def nominal_ratio(b: Budget, obs_dim: int = PUDDLE_INPUTS) -> float:
    """The FLOPs per env step of budget ``b`` over the paper's, were every segment
    ``max_len`` states long (``(4 / every) (m / L) (segments / 256)`` times the ratio of
    :func:`rt.deep.tweaker.flops_per_row`): known before any run, the order in which
    :func:`choose` tries the points. Shorter segments make a subsample relatively dearer,
    so the measured ratio (:func:`flops_per_step`) is larger."""
    def per_step(x: Budget) -> float:
        states = min(x.subsample, x.max_len) if x.subsample else x.max_len
        return x.segments * states * flops_per_row(obs_dim, x.hidden) / x.every

    return per_step(b) / per_step(PAPER)


@functools.cache
def tweaker_inputs(env: str, mode: str) -> int:
    """The tweaker's input width for ``env`` in ``mode``: as ``rt/deep/train.py``'s
    ``Trainer`` builds it, the size of :func:`rt.deep.envs.make_env`'s observation (with the
    remaining-time feature in mode ``finite``)."""
    e = make_env(env, mode)
    try:
        return int(np.prod(e.observation_space.shape))
    finally:
        e.close()


def flops_per_step(tweak_rows: float, obs_dim: int, hidden: Sequence[int],
                   total_steps: int) -> float:
    """A run's tweaker FLOPs per env step.

    Parameters
    ----------
    tweak_rows : ``final.json``'s ``tweak_rows``, the states its tweaker updates evaluated
        (forward and backward); NaN where the run recorded none.
    obs_dim : the tweaker's input width (:func:`tweaker_inputs`).
    hidden : its hidden widths (``tweak_hidden``).
    total_steps : the run's env steps.

    Returns
    -------
    float
        ``tweak_rows * flops_per_row(obs_dim, hidden) / total_steps`` (NaN for NaN rows).
    """
    return float(tweak_rows) * flops_per_row(obs_dim, tuple(hidden)) / int(total_steps)


def steps_per_second(run_dir: Path) -> float:
    """The env steps/s of the process that trained the run: ``timing.json``'s
    ``steps_per_second`` times its ``seeds_in_process`` (the K of a K-seed process, which
    shares its wall time among K runs; 1 if not recorded); NaN for a run without the file."""
    path = Path(run_dir) / runs.TIMING
    if not path.exists():
        return math.nan
    timing = run_files.read_json(path)
    return float(timing["steps_per_second"]) * int(timing.get("seeds_in_process", 1))


def collect(folders: Iterable[str]) -> dict[tuple[str, str, Budget], list[dict]]:
    """(env, method, budget) -> one record per finished tweaking run: that of
    :func:`testbed_study.run_record` (seed, last, goal, trap, precision, ``diag``), with
    ``budget``, ``flops`` (:func:`flops_per_step`) and ``steps_per_second``. The method is
    the preset (:func:`rt.deep.presets.describe`: budget options do not change it). The
    runs are read by :func:`rt.deep.records.collect`. A seed twice in a cell is refused."""
    cells: dict[tuple[str, str, Budget], list[dict]] = defaultdict(list)
    for run in records.collect(list(folders)):
        cfg = run.config
        if not run.finished or not cfg.tweak:
            continue
        rec = run_record(run)
        b = budget_of(cfg)
        rows = run.final.get("tweak_rows", math.nan)
        rec.update(budget=b, steps_per_second=steps_per_second(run.path),
                   flops=flops_per_step(rows, tweaker_inputs(cfg.env, cfg.mode), b.hidden,
                                        cfg.total_steps))
        cells[(cfg.env, describe(flatten(cfg)), b)].append(rec)
    for (env, method, b), recs in cells.items():
        seeds = [r["seed"] for r in recs]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"{env} {method} {label(b)}: a seed twice among "
                             f"{[r['run'] for r in recs]}")
    return dict(cells)


@dataclass(frozen=True)
class Cell:
    """The summary of one (env, method, budget) cell over its seeds."""

    n: int
    flops: float  #: mean tweaker FLOPs per env step
    steps_per_second: float  #: median over the seeds with a timing.json
    timed: int  #: seeds with a timing.json
    accuracy: float  #: median held-out ranking accuracy at the last evaluation
    accuracy_min: float
    accuracy_max: float
    accuracy_constant: float  #: median, the best constant r~ on the same pairs
    x_correlation: float  #: median corr(r~, x)
    goal: int
    trap: int
    iqm: float  #: IQM of the last policy's return
    lo: float  #: its 95% CI
    hi: float
    #: the seeds' held-out accuracies (finite ones), for :func:`permutation_p`
    accuracies: tuple[float, ...] = ()


def _median(x: Iterable[float]) -> float:
    a = np.asarray(list(x), float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else math.nan


def summarize(recs: Sequence[dict], reps: int = 20_000) -> Cell:
    """The summary of one cell.

    Parameters
    ----------
    recs : the cell's records (:func:`collect`).
    reps : bootstrap resamples of the IQM's CI (:func:`rt.deep.stats.iqm_ci`, seed 0).

    Returns
    -------
    Cell
        Medians over the seeds that have the value (NaN where none has); the FLOPs a mean.
    """
    diag = [r.get("diag", {}) for r in recs]
    acc = np.array([d.get("rank_accuracy", math.nan) for d in diag], float)
    sps = [r["steps_per_second"] for r in recs if math.isfinite(r["steps_per_second"])]
    iqm, lo, hi = iqm_ci([r["last"] for r in recs], reps=reps, seed=0)
    finite = acc[np.isfinite(acc)]
    return Cell(n=len(recs), flops=float(np.mean([r["flops"] for r in recs])),
                steps_per_second=_median(sps), timed=len(sps), accuracy=_median(acc),
                accuracy_min=float(finite.min()) if finite.size else math.nan,
                accuracy_max=float(finite.max()) if finite.size else math.nan,
                accuracy_constant=_median(d.get("rank_accuracy_constant", math.nan)
                                          for d in diag),
                x_correlation=_median(d.get("x_correlation", math.nan) for d in diag),
                goal=sum(bool(r["goal"]) for r in recs), trap=sum(bool(r["trap"]) for r in recs),
                iqm=iqm, lo=lo, hi=hi, accuracies=tuple(float(a) for a in finite))


def differences(cheap: Cell, paper: Cell, within: float = ACCURACY_WITHIN, *,
                one_sided: bool = False) -> list[str]:
    """Why ``cheap`` does not equal ``paper`` (empty: it does).

    Equal means: the IQM of ``cheap``'s last returns lies inside the paper point's 95% CI
    and the paper point's IQM inside ``cheap``'s (each inside the other's interval, closed;
    stricter than overlapping intervals), and the medians of the held-out accuracy differ by
    at most ``within`` either way (a cheap point 2 points more accurate is not "the same r~"
    either). A NaN (a CI of one seed, no accuracy) is a difference.

    Parameters
    ----------
    cheap, paper : the cells of a budget point and of the paper point, same env and method.
    within : the largest difference of the median accuracies (0.01: 1 point).
    one_sided : the secondary analysis (chosen after the 64-64 point's first cell,
        docs/results.md): only a cheap point *less* accurate by more than ``within`` differs.

    Returns
    -------
    list of str
        One line per difference found.
    """
    eps = 1e-9
    out = []
    if not paper.lo - eps <= cheap.iqm <= paper.hi + eps:
        out.append(f"IQM {cheap.iqm:.1f} outside the paper's CI [{paper.lo:.1f}, "
                   f"{paper.hi:.1f}]")
    if not cheap.lo - eps <= paper.iqm <= cheap.hi + eps:
        out.append(f"the paper's IQM {paper.iqm:.1f} outside its CI [{cheap.lo:.1f}, "
                   f"{cheap.hi:.1f}]")
    gap = paper.accuracy - cheap.accuracy if one_sided else abs(cheap.accuracy - paper.accuracy)
    if not gap <= within + eps:
        out.append(f"median held-out accuracy {cheap.accuracy:.3f}, "
                   f"{100 * (cheap.accuracy - paper.accuracy):+.1f} points from the paper's "
                   f"{paper.accuracy:.3f}")
    return out


def permutation_p(cheap: Cell, paper: Cell, reps: int = 20_000, seed: int = 0) -> float:
    """A reading aid added on 2026-12-25, after the 64-64 point's first cell, not part of
    :func:`choose`'s rule (nor is :func:`identical_fail_rate`): the two-sided permutation
    p-value of the difference of the median held-out accuracies, the share of ``reps``
    random relabellings of the pooled seeds (``cheap``'s and ``paper``'s) whose medians
    differ at least as much as the observed ones (+1 smoothing). Small: the difference is
    unlikely under "both budgets learn the same". NaN for cells without accuracies."""
    a, b = np.asarray(cheap.accuracies, float), np.asarray(paper.accuracies, float)
    if a.size == 0 or b.size == 0:
        return math.nan
    rng = np.random.default_rng(seed)
    observed = abs(float(np.median(a)) - float(np.median(b)))
    pooled = np.concatenate([a, b])
    relabelled = pooled[np.argsort(rng.random((reps, pooled.size)), axis=1)]
    diff = np.abs(np.median(relabelled[:, :a.size], axis=1)
                  - np.median(relabelled[:, a.size:], axis=1))
    return float((np.sum(diff >= observed - 1e-12) + 1) / (reps + 1))


def identical_fail_rate(paper: Cell, within: float = ACCURACY_WITHIN, reps: int = 20_000,
                        seed: int = 0) -> float:
    """How often a budget identical to the paper's would fail the rule's accuracy check: the
    share of ``reps`` pairs of bootstrap samples of the paper cell's own seeds (each of its
    size) whose medians differ by more than ``within``. NaN for a cell without accuracies."""
    b = np.asarray(paper.accuracies, float)
    if b.size == 0:
        return math.nan
    rng = np.random.default_rng(seed)
    x, y = rng.choice(b, (reps, b.size)), rng.choice(b, (reps, b.size))
    return float(np.mean(np.abs(np.median(x, axis=1) - np.median(y, axis=1)) > within + 1e-9))


def noise_text(stats: Mapping[tuple[str, str, Budget], Cell], within: float = ACCURACY_WITHIN,
               seeds: int = SEEDS) -> str:
    """Markdown: per (env, method) with a complete paper cell, how often an identical budget
    fails the 1-point check (:func:`identical_fail_rate`), and for each complete cheaper
    cell the permutation p of its accuracy difference (:func:`permutation_p`)."""
    out = [f"Reading aid, not part of the rule (added 2026-12-25): how often a budget "
           f"identical to the paper's fails the {100 * within:g}-point accuracy check by the "
           "seeds' spread alone (two bootstrap samples of the paper cell's seeds), and per "
           "cheaper cell the two-sided permutation p of its accuracy difference (small: "
           "unlikely if both learn the same):"]
    for env in sorted({e for (e, _, _) in stats}):
        for m in METHODS:
            paper = stats.get((env, m, PAPER))
            if paper is None or paper.n < seeds:
                continue
            cheaper = [(b, c) for (e, mm, b), c in stats.items()
                       if (e, mm) == (env, m) and b != PAPER and c.n >= seeds]
            fail = identical_fail_rate(paper, within)
            parts = [f"{label(b)}: {100 * (c.accuracy - paper.accuracy):+.1f} points, p = "
                     f"{permutation_p(c, paper):.3f}"
                     for b, c in sorted(cheaper, key=lambda bc: nominal_ratio(bc[0]))]
            out.append(f"- {short(env)} {m}: an identical budget fails with probability "
                       f"{fail:.2f}" + ("; " + "; ".join(parts) if parts else ""))
    return "\n".join(out)


@dataclass(frozen=True)
class Selection:
    """What :func:`choose` decided."""

    chosen: Budget | None  #: None: none yet
    #: (budget, "fails" / "undecided" / "chosen", why), the points tried, cheapest first
    verdicts: tuple[tuple[Budget, str, tuple[str, ...]], ...]
    #: the cells of the grid with fewer than the required seeds: (budget, env, method, n)
    missing: tuple[tuple[Budget, str, str, int], ...]


def choose(cells: Mapping[tuple[str, str, Budget], Cell], envs: Sequence[str] = ENVS,
           methods: Sequence[str] = METHODS, budgets: Iterable[Budget] = POINTS,
           seeds: int = SEEDS, within: float = ACCURACY_WITHIN, *,
           one_sided: bool = False) -> Selection:
    """The cheapest budget point whose results equal the paper point's in every env and
    method (the issue's choice).

    The points (``budgets`` and :data:`PAPER`) are tried in the order of
    :func:`nominal_ratio`, cheapest first. A point is judged on each (env, method) where
    both its cell and the paper point's have at least ``seeds`` seeds: there it must equal
    the paper point (:func:`differences`: each IQM of the last return inside the other's
    95% CI, median held-out accuracy within ``within``). A point that differs anywhere
    fails and the next is tried; one that differs nowhere but lacks seeds somewhere is
    undecided, and then nothing dearer can be chosen yet (``chosen`` None, "none yet");
    the first that equals everywhere with every cell complete is chosen. The paper point
    equals itself, so a complete study always chooses one.

    Parameters
    ----------
    cells : (env, method, budget) -> :class:`Cell`.
    envs, methods : the cells every point is judged on (the study's grid).
    budgets : the candidate points (:data:`PAPER` is always one).
    seeds : the seeds a cell needs to count.
    within : the accuracy tolerance of :func:`differences`.
    one_sided : :func:`differences`' secondary, one-sided accuracy check (not the issue's
        rule; named as chosen after seeing the 64-64 point's first cell).

    Returns
    -------
    Selection
        The chosen point (None: none yet), the verdict on each point tried and the cells of
        the grid with fewer than ``seeds`` seeds.
    """
    order = sorted(set(budgets) | {PAPER}, key=lambda b: (nominal_ratio(b), label(b)))
    have = {k: c.n for k, c in cells.items()}
    missing = tuple((b, env, m, have.get((env, m, b), 0)) for b in order for env in envs
                    for m in methods if have.get((env, m, b), 0) < seeds)
    verdicts: list[tuple[Budget, str, tuple[str, ...]]] = []
    for b in order:
        fails, open_ = [], []
        for env in envs:
            for m in methods:
                c, p = cells.get((env, m, b)), cells.get((env, m, PAPER))
                if c is None or p is None or c.n < seeds or p.n < seeds:
                    open_.append(f"{short(env)} {m}")
                    continue
                fails += [f"{short(env)} {m}: {why}"
                          for why in differences(c, p, within, one_sided=one_sided)]
        if fails:
            verdicts.append((b, "fails", tuple(fails)))
        elif open_:
            verdicts.append((b, "undecided", tuple(open_)))
            return Selection(None, tuple(verdicts), missing)
        else:
            verdicts.append((b, "chosen", ()))
            return Selection(b, tuple(verdicts), missing)
    return Selection(None, tuple(verdicts), missing)  # unreachable: the paper point decides


# ---------------------------------------------------------------------------- Markdown
def _si(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    for div, unit in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            return f"{x / div:.3g} {unit}"
    return f"{x:.3g}"


def _ratio(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.3g}" + (f" (1/{1 / x:.3g})" if 0 < x < 1 else "")


def _f(x: float, fmt: str) -> str:
    return format(x, fmt) if math.isfinite(x) else "-"


def _order(cells: Mapping[tuple[str, str, Budget], object], env: str
           ) -> list[tuple[str, Budget]]:
    """(method, budget) of ``env``: the study's methods first, the dearest budget first."""
    keys = [(m, b) for (e, m, b) in cells if e == env]
    return sorted(keys, key=lambda k: (METHODS.index(k[0]) if k[0] in METHODS else len(METHODS),
                                       k[0], -nominal_ratio(k[1]), label(k[1])))


def table(stats: Mapping[tuple[str, str, Budget], Cell], env: str) -> str:
    """Markdown: one row per (method, budget) of ``env``."""
    trap = "Trap" in env
    extra = any(label(b).count(",") > 1 for (e, _, b) in stats if e == env)
    head = ["method", "every", "subsample", *(["other"] if extra else []), "n",
            "tweaker FLOP / env step", "vs paper", "steps/s", "held-out accuracy",
            "constant r~", "vs paper (points)", "corr(r~, x)", "goal",
            *(["trap"] if trap else []), "last policy: IQM [95% CI]"]
    out = [f"{short(env)}, gamma 0.5: per method and budget point; held-out accuracy median "
           "[min, max] over seeds, constant r~ and corr(r~, x) medians",
           "| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for m, b in _order(stats, env):
        c, p = stats[(env, m, b)], stats.get((env, m, PAPER))
        sps = _f(c.steps_per_second, ".0f")
        if c.timed and c.timed < c.n:
            sps += f" ({c.timed}/{c.n})"
        acc = (f"{c.accuracy:.3f} [{c.accuracy_min:.3f}, {c.accuracy_max:.3f}]"
               if math.isfinite(c.accuracy) else "-")
        ci = f" [{c.lo:.1f}, {c.hi:.1f}]" if math.isfinite(c.lo) else ""
        row = [m, str(b.every), str(b.subsample or "all"),
               *([", ".join(label(b).split(", ")[2:]) or "-"] if extra else []), str(c.n),
               _si(c.flops), _ratio(c.flops / p.flops) if p else "-", sps, acc,
               _f(c.accuracy_constant, ".3f"),
               _f(100 * (c.accuracy - p.accuracy), "+.1f") if p else "-",
               _f(c.x_correlation, ".2f"), f"{c.goal}/{c.n}",
               *([f"{c.trap}/{c.n}"] if trap else []), f"{c.iqm:.1f}{ci}"]
        out.append("| " + " | ".join(row) + " |")
    return "\n".join(out)


def selection_text(sel: Selection, seeds: int = SEEDS, within: float = ACCURACY_WITHIN, *,
                   one_sided: bool = False) -> str:
    """Markdown: the rule, each point tried and why, the choice or "none yet" and the cells
    that lack seeds (``one_sided``: the secondary analysis's wording)."""
    if one_sided:
        out = [f"Secondary analysis (chosen after the 64-64 point's first cell; not the "
               f"issue's rule): the same, except that only a median held-out accuracy more "
               f"than {100 * within:g} point *below* the paper point's differs."]
    else:
        out = [f"The chosen budget: the cheapest point (in nominal FLOPs) whose last-policy "
               f"IQM and the paper point's each lie inside the other's 95% CI, and whose "
               f"median held-out accuracy is within {100 * within:g} point of the paper "
               f"point's, in all {len(ENVS)} envs and both methods, each cell with >= "
               f"{seeds} seeds."]
    for b, verdict, why in sel.verdicts:
        text = f"- {label(b)} (nominal {_ratio(nominal_ratio(b))} of the paper's): {verdict}"
        if verdict == "fails":
            text += ": " + "; ".join(why)
        elif verdict == "undecided":
            text += (f" (no difference yet where both it and the paper point have {seeds} "
                     "seeds); too few seeds, here or at the paper point, for " + ", ".join(why))
        out.append(text)
    what = "Chosen by the secondary analysis" if one_sided else "Chosen"
    out.append(f"\n{what}: **{label(sel.chosen) if sel.chosen else 'none yet'}**.")
    if sel.missing and not one_sided:
        out.append(f"\nCells with fewer than {seeds} seeds (seeds so far):")
        for b in dict.fromkeys(b for b, _, _, _ in sel.missing):
            out.append(f"- {label(b)}: " + ", ".join(
                f"{short(env)} {m} {n}/{seeds}" for bb, env, m, n in sel.missing if bb == b))
    return "\n".join(out)


# ---------------------------------------------------------------------------- figure
def figure(stats: Mapping[tuple[str, str, Budget], Cell]):
    """Per env (columns): IQM of the last return with its 95% CI (top) and the median
    held-out accuracy with min-max bars, the constant r~'s dotted (bottom), against tweaker
    FLOPs per env step (log), one colour per method, the paper's point ringed; the points
    that thin the data (every, subsample) solid, the narrower MLPs dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    envs = sorted({e for (e, _, _) in stats})
    methods = sorted({m for (_, m, _) in stats},
                     key=lambda m: (METHODS.index(m) if m in METHODS else len(METHODS), m))
    color = {m: f"C{i}" for i, m in enumerate(methods)}
    fig, axes = plt.subplots(2, len(envs), figsize=(5.2 * len(envs), 7.4), squeeze=False)
    for col, env in enumerate(envs):
        top, bottom = axes[0, col], axes[1, col]
        for m in methods:
            pts = sorted(((c.flops, b, c) for (e, mm, b), c in stats.items()
                          if e == env and mm == m and math.isfinite(c.flops)),
                         key=lambda t: t[0])
            if not pts:
                continue
            # Two families, each joined through the paper's point: the points that thin the
            # data the paper's MLP sees (solid, circles) and the narrower MLPs (dashed,
            # squares); one line through both would join unrelated budgets.
            data = [t for t in pts if t[1].hidden == PAPER.hidden]
            width = [t for t in pts if t[1].hidden != PAPER.hidden or t[1] == PAPER] \
                if any(t[1].hidden != PAPER.hidden for t in pts) else []
            for fam, fmt, name in ((data, "-o", m), (width, "--s", f"{m}: narrower MLP")):
                if not fam:
                    continue
                x = np.array([t[0] for t in fam])
                cs = [t[2] for t in fam]
                iqm = np.array([c.iqm for c in cs])
                lo = np.array([c.lo if math.isfinite(c.lo) else c.iqm for c in cs])
                hi = np.array([c.hi if math.isfinite(c.hi) else c.iqm for c in cs])
                top.errorbar(x, iqm, yerr=np.vstack([iqm - lo, hi - iqm]), fmt=fmt,
                             color=color[m], label=name, lw=1.6, ms=4, capsize=3)
                acc = np.array([c.accuracy for c in cs])
                amin = np.array([c.accuracy_min for c in cs])
                amax = np.array([c.accuracy_max for c in cs])
                bottom.errorbar(x, acc, yerr=np.abs(np.vstack([acc - amin, amax - acc])),
                                fmt=fmt, color=color[m], label=name, lw=1.6, ms=4,
                                capsize=3)
            cs = [t[2] for t in pts]
            bottom.plot([t[0] for t in pts], [c.accuracy_constant for c in cs], ":",
                        color=color[m], lw=1.2, label=f"{m}: constant r~")
            for f, b, c in pts:
                if b == PAPER:
                    for ax, y in ((top, c.iqm), (bottom, c.accuracy)):
                        ax.plot([f], [y], "o", ms=12, mfc="none", mec="k", mew=1.2,
                                label="the paper's budget")
        top.axhline(-4.5, color="k", ls=":", lw=1)
        top.axhline(GOAL_ABOVE, color="0.5", ls="--", lw=1)
        top.set_title(f"{short(env)}, gamma 0.5\n(optimum -4.5 dotted, puddle-staying -50 "
                      "dashed)", fontsize=10)
        top.set_ylabel("last policy's return: IQM, 95% CI")
        bottom.set_ylabel("held-out ranking accuracy: median, min-max")
        bottom.set_xlabel("tweaker FLOPs per env step")
        for ax in (top, bottom):
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.grid(alpha=0.3, which="both")
    figure_legend(fig, axes, bottom=0.07)
    return fig


def mixed_precision(cells: Mapping[tuple[str, str, Budget], list[dict]]) -> list[str]:
    """A line per cell whose seeds computed in different precisions."""
    return pooled_precisions((key, f"{short(key[0])} {key[1]} {label(key[2])}", r["seed"],
                              r["precision"]) for key, recs in cells.items() for r in recs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", help="folders holding run folders")
    p.add_argument("--out", default="", help="also write tweak_budget.md / .png here")
    p.add_argument("--reps", type=int, default=20_000, help="bootstrap resamples")
    args = p.parse_args(argv)
    cells = collect(args.folders)
    if not cells:
        print(f"no finished tweaking runs in {args.folders}", file=sys.stderr)
        return 1
    stats = {k: summarize(v, args.reps) for k, v in cells.items()}
    command = "python studies/tweak_budget.py " + " ".join(
        [*args.folders, *(["--out", args.out] if args.out else []),
         *([] if args.reps == 20_000 else ["--reps", str(args.reps)])])
    parts = [table(stats, env) for env in sorted({e for (e, _, _) in stats})]
    parts.append("steps/s: the median of the seeds' timing.json; the runs shared 2 cores with "
                 "other training, so it is a run's cost there, not a clean timing of the code "
                 "(benchmarks/deep.py times that).")
    budgets = {b for (_, _, b) in stats} | set(POINTS)
    parts.append(selection_text(choose(stats, budgets=budgets)))
    parts.append(selection_text(choose(stats, budgets=budgets, one_sided=True), one_sided=True))
    parts.append(noise_text(stats))
    publish(parts, command=command, warnings=mixed_precision(cells), out=args.out,
            stem="tweak_budget", figure=lambda: figure(stats))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
