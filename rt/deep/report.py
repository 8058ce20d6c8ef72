"""Statistics, tables and figures of ``rt deep report`` (the paper's Hopper table and figure).

Pure functions, testable without the command line:

* :func:`collect` reads run folders, folders of run folders and study folders (``study.json``)
  into :class:`RunRecord` s, and scores files (:func:`read_scores`: one CSV row per run with
  its recorded final numbers, for studies whose run folders are gone);
* :func:`cell_table` groups the finished runs by (env, method, gamma) and computes, over seeds,
  the paper's columns (mean +- std and max of the best checkpoint's re-evaluation mean) and the
  interquartile mean (IQM) with a 95% bootstrap confidence interval (:func:`iqm_ci`);
* :func:`mixed_precision` names the cells whose seeds computed in different precisions
  (``auto`` resolves to bf16 with AMX, fp32 without, so a study run on two kinds of machine,
  or a run resumed on another, can mix them; :attr:`RunRecord.precision`); the command
  prints them as warnings;
* :func:`poi_table` gives the probability that one method beats another at each gamma, with its
  95% bootstrap CI (:func:`probability_of_improvement`);
* :func:`markdown_tables`, :func:`csv_text`, :func:`latex_text` format them; :func:`paper_table`
  (:func:`paper_markdown`, :func:`paper_csv_text`, :func:`paper_latex`) lays them out as the
  paper's appendix tables: one row per method, one column per gamma (decreasing);
* :func:`plot_return_vs_gamma` and :func:`plot_learning_curves` draw the figures and return the
  :class:`matplotlib.figure.Figure` (so that tests can read the plotted data).

Statistics (Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the Statistical
Precipice", NeurIPS; the ``rliable`` library):

* the final score of a seed is ``final.json``'s ``best.mean``: the best checkpoint's mean return
  over ``final_episodes`` (100 by default) fresh episodes, as in the paper's table;
* "std" is the sample standard deviation over seeds (``ddof=1``, :data:`DDOF`);
* the IQM is :func:`rliable.metrics.aggregate_iqm` (the 25% trimmed mean,
  ``scipy.stats.trim_mean(x, 0.25)``) and the probability of improvement
  :func:`rliable.metrics.probability_of_improvement` (Mann-Whitney U / (n_x n_y), i.e.
  P(X > Y) + P(X = Y) / 2);
* the 95% CIs are percentile bootstrap intervals over seeds computed with
  ``scipy.stats.bootstrap(method="percentile")``. With one task per (env, gamma) cell, this is
  rliable's stratified bootstrap (``rliable.library.get_interval_estimates``, which resamples the
  runs of each task with replacement, percentile method); for the probability of improvement
  the two methods' seeds are resampled independently, as rliable's
  ``StratifiedIndependentBootstrap`` does. scipy is used instead of
  ``rliable.library`` because the latter draws its resamples from numpy's global RNG (its
  ``random_state`` argument does not make it reproducible) and needs ``arch``, which does not
  import with pandas 3. Every CI uses the same bootstrap seed, so a cell's interval depends only
  on its own scores and the seed.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import sys
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from rt.deep import runs

__all__ = ["STUDY", "DDOF", "RunRecord", "Cell", "Poi", "collect", "read_scores",
           "SCORES_REQUIRED", "SCORES_OPTIONAL", "paper_table", "paper_markdown",
           "paper_csv_text", "paper_latex", "cell_table", "iqm_ci",
           "mean_ci", "probability_of_improvement", "poi_table", "curve", "markdown_tables",
           "csv_text", "poi_csv_text", "md_table", "latex_text", "plot_return_vs_gamma",
           "plot_learning_curves", "t_eff", "method_key", "method_label", "mixed_precision",
           "pooled_precisions",
           "gamma_position"]

#: The study file of a sweep folder (``rt.deep.study.STUDY_FILE``, written by ``rt deep sweep``).
STUDY = "study.json"
#: Delta degrees of freedom of the "± std" over seeds (1: the sample standard deviation).
DDOF = 1
NAN = float("nan")


# ----------------------------------------------------------------------------- records
@dataclass(frozen=True)
class RunRecord:
    """One run: where it is, what it is, how far it got.

    ``status`` is ``"finished"`` (``final.json`` exists), ``"unfinished"`` (config but no
    ``final.json``), ``"no final score"`` (``final.json`` without a finite ``best.mean``: trained
    with ``final_episodes=0``) or ``"not started"`` (listed in a ``study.json``, no
    ``config.json`` yet). Only finished runs enter the final-score statistics.
    ``steps`` / ``returns`` are the evaluations of ``evals.csv`` (empty if none). A run read
    from a scores file (:func:`read_scores`) has ``path`` = the file, ``line`` = its line
    (1-based; 0 for run folders), a ``final`` built from the row and no evaluations.
    """

    path: Path
    env: str
    method: str
    gamma: float
    seed: int
    status: str
    final: dict[str, Any] | None = None
    steps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    returns: np.ndarray = field(default_factory=lambda: np.zeros(0))
    study: str = ""
    line: int = 0
    #: the arithmetic it computed in (:func:`rt.deep.runs.resolved_precision`; "" if unknown)
    precision: str = ""
    #: for an agent trained on another run's frozen r~ (``reward_from``), that run's folder
    #: name: agents of different sources are different samples even where their seeds agree
    source: str = ""

    @property
    def unit(self) -> int | str:
        """The run's sample label within its cell: its seed, ``"<source>:<seed>"`` for an
        agent on a frozen r~ (``rt-g0.97-s1:0``)."""
        return f"{self.source}:{self.seed}" if self.source else self.seed

    @property
    def finished(self) -> bool:
        return self.status == "finished"

    @property
    def where(self) -> str:
        """The run's folder, or ``"<scores file>, line <n>"`` for a row of a scores file."""
        return f"{self.path}, line {self.line}" if self.line else str(self.path)

    def final_value(self, which: str, key: str) -> float:
        """``final.json``'s ``[which][key]`` as a float (NaN if absent or not finished)."""
        if self.final is None:
            return NAN
        v = self.final.get(which, {}).get(key)
        try:
            return NAN if v is None else float(v)
        except (TypeError, ValueError):
            return NAN


def collect(paths: Iterable[str | Path], scores: Iterable[str | Path] = ()) -> list[RunRecord]:
    """The runs under ``paths`` (run folders, folders of run folders, or study folders) and
    in the ``scores`` files (:func:`read_scores`), in this order.

    A folder with ``study.json`` is a study: its ``runs`` list gives each run's folder
    (relative to the study), method, gamma and seed. A folder with ``config.json`` is a run:
    method = :func:`rt.deep.presets.describe` of its flat config, env / gamma / seed from the
    config. Any other folder must hold run folders (one level down, e.g. ``runs/sweep``).

    Raises
    ------
    ValueError
        naming the path, for a path that does not exist or is neither a run nor a study
        folder, a ``config.json`` or ``final.json`` that cannot be read, a run whose config
        contradicts its study entry, a bad scores file (:func:`read_scores`), or no inputs.
    """
    out: list[RunRecord] = []
    seen: set[Path] = set()
    paths = [Path(p) for p in paths]
    scores = [Path(p) for p in scores]
    if not paths and not scores:
        raise ValueError("no inputs: pass run folders, study folders or scores files")
    for p in paths:
        if not p.is_dir():
            raise ValueError(f"{p}: no such folder (expected a run folder or a study folder)")
        if (p / STUDY).exists():
            found = _from_study(p)
        elif (p / runs.CONFIG).exists() or (p / runs.EVALS).exists():
            found = [_from_run(p)]
        else:
            subs = sorted(d for d in p.iterdir() if d.is_dir() and (d / runs.CONFIG).exists())
            if not subs:
                raise ValueError(
                    f"{p} is neither a run folder (no {runs.CONFIG}) nor a study folder (no "
                    f"{STUDY}, and no run folders in it)")
            found = [_from_run(d) for d in subs]
        for r in found:
            key = r.path.resolve()
            if key not in seen:
                seen.add(key)
                out.append(r)
    done: set[Path] = set()
    for f in scores:
        if f.resolve() not in done:  # the same file twice: once
            done.add(f.resolve())
            out.extend(read_scores(f))
    return out


#: Columns a scores file must have (:func:`read_scores`).
SCORES_REQUIRED: tuple[str, ...] = ("env", "method", "gamma", "seed", "best")
#: Columns a scores file may have.
SCORES_OPTIONAL: tuple[str, ...] = ("last", "length", "distance", "steps", "last_length",
                                    "last_distance")


def read_scores(path: str | Path) -> list[RunRecord]:
    """The runs of a scores file: a CSV with one row per finished run.

    Columns (header line, any order): ``env, method, gamma, seed, best`` (required; ``best``
    is the best checkpoint's re-evaluation mean, ``final.json``'s ``best.mean``) and optionally
    ``last`` (the last policy's re-evaluation mean, ``last.mean``), ``length`` and ``distance``
    (mean episode length and forward distance of the best checkpoint's re-evaluation),
    ``steps`` (environment steps of the run), ``last_length`` and ``last_distance`` (those of
    the last policy). A blank optional value means "not recorded".
    Lines starting with ``#`` and blank lines are skipped. Each row gives a finished
    :class:`RunRecord` with no evaluations (no learning curve), so that a study whose run
    folders are gone can be re-reported from its recorded per-run numbers.

    Raises
    ------
    ValueError
        naming the file, the line and the column: a missing or unknown column, a row with
        too many or too few values, an empty required value, a value that is not a number
        (``seed`` and ``steps``: an integer; ``gamma`` in (0, 1]; numbers finite), two rows
        with the same (env, method, gamma, seed), or no rows.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read the scores file ({e})") from None
    numbered = [(i, line) for i, line in enumerate(text.splitlines(), start=1)
                if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise ValueError(f"{path}: no header line (expected the columns "
                         f"{', '.join(SCORES_REQUIRED)})")
    head_no, head_line = numbered[0]
    header = [h.strip() for h in next(csv.reader([head_line]))]
    for col in SCORES_REQUIRED:
        if col not in header:
            raise ValueError(f"{path}, line {head_no} (header): no column {col!r} (required: "
                             f"{', '.join(SCORES_REQUIRED)})")
    for col in header:
        if col not in SCORES_REQUIRED + SCORES_OPTIONAL or header.count(col) > 1:
            why = "twice" if header.count(col) > 1 else "unknown"
            raise ValueError(f"{path}, line {head_no} (header): column {col!r} {why} "
                             f"(columns: {', '.join(SCORES_REQUIRED + SCORES_OPTIONAL)})")
    out: list[RunRecord] = []
    first: dict[tuple[str, str, float, int], int] = {}
    for no, line in numbered[1:]:
        values = [v.strip() for v in next(csv.reader([line]))]
        if len(values) != len(header):
            raise ValueError(f"{path}, line {no}: {len(values)} values, the header has "
                             f"{len(header)} columns ({', '.join(header)})")
        row = dict(zip(header, values, strict=True))

        def where(col: str, row=row, no=no) -> str:
            return f"{path}, line {no}, column {col!r}"

        for col in SCORES_REQUIRED:
            if row[col] == "":
                raise ValueError(f"{where(col)}: empty (required)")
        nums: dict[str, float] = {}
        for col in ("gamma", "seed", "best", *SCORES_OPTIONAL):
            if row.get(col, "") == "":
                continue
            try:
                v = float(row[col])
            except ValueError:
                raise ValueError(f"{where(col)}: {row[col]!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"{where(col)}: {row[col]!r}, expected a finite number")
            if col in ("seed", "steps") and not v.is_integer():
                raise ValueError(f"{where(col)}: {row[col]!r} is not an integer")
            nums[col] = v
        if not 0.0 < nums["gamma"] <= 1.0:
            raise ValueError(f"{where('gamma')}: {row['gamma']!r}, expected 0 < gamma <= 1")
        key = (row["env"], row["method"], nums["gamma"], int(nums["seed"]))
        if key in first:
            raise ValueError(f"{path}, line {no}, columns env, method, gamma, seed: "
                             f"{key[0]} {key[1]} gamma={key[2]:g} seed={key[3]} again "
                             f"(first on line {first[key]})")
        first[key] = no
        best = {"mean": nums["best"]}
        best.update({k: nums[k] for k in ("length", "distance") if k in nums})
        last = {"mean": nums.get("last", NAN)}
        last.update({k[5:]: nums[k] for k in ("last_length", "last_distance") if k in nums})
        final: dict[str, Any] = {"best": best, "last": last}
        if "steps" in nums:
            final["steps"] = int(nums["steps"])
        out.append(RunRecord(path, key[0], key[1], key[2], key[3], "finished", final,
                             line=no))
    if not out:
        raise ValueError(f"{path}: a header but no rows")
    return out


def _from_study(study_dir: Path) -> list[RunRecord]:
    """The runs of every study recorded in ``study_dir/study.json``
    (:func:`rt.deep.study.read_study_json`). Where the folder holds several studies whose
    fixed options differ, the options that differ become part of each run's method label
    (``td3 lr=0.001``), so that runs of different studies are never pooled; a line on
    stderr says which studies the report shows."""
    from rt.deep.study import read_study_json

    path = study_dir / STUDY
    studies = read_study_json(path)
    differ: set[str] = set()
    if len(studies) > 1:
        keys = {k for st in studies for k in st.get("fixed", {})}
        differ = {k for k in keys
                  if len({json.dumps(st.get("fixed", {}).get(k), sort_keys=True)
                          for st in studies}) > 1}
        print(f"[rt] {path} holds {len(studies)} studies (fixed options differ in "
              f"{', '.join(sorted(differ))}); the report shows the runs of all of them: "
              + "; ".join(f"{len(st['runs'])} runs of {st.get('command', '?')!r}"
                          for st in studies), file=sys.stderr)
    out = []
    for st in studies:
        env = st.get("env", "")
        extra = {k: st.get("fixed", {}).get(k, "default") for k in sorted(differ)}
        for entry in st["runs"]:
            run_dir = study_dir / entry["run_dir"]
            meta = {"method": method_label(entry["method"], {**entry.get("values", {}),
                                                            **extra}),
                    "gamma": float(entry["gamma"]), "seed": int(entry["seed"]),
                    "env": str(entry.get("env", env if isinstance(env, str) else ""))}
            if not (run_dir / runs.CONFIG).exists():
                out.append(RunRecord(run_dir, meta["env"], meta["method"], meta["gamma"],
                                     meta["seed"], "not started", study=str(study_dir)))
            else:
                out.append(_from_run(run_dir, meta, study=str(study_dir)))
    return out


#: Study axes that are columns of the report; any other axis becomes part of the method.
#: A frozen-r~ study's source seed (``reward_from_seed``) is a seed too: the agents paid the
#: r~ of the source runs of one method pool into one cell (a bootstrap over them treats the
#: agents that share a source as independent, which makes that cell's CI too narrow).
_COLUMN_AXES = ("method", "gamma", "env", "seed", "reward_from_seed")


def method_label(method: str, values: dict[str, Any]) -> str:
    """A study run's method as the report shows it: the method preset, followed by the values
    of the study's other axes (``rt tweak_lr=1e-05``), so that runs that differ in an axis
    are never pooled."""
    extra = [f"{k}={v}" for k, v in sorted(values.items()) if k not in _COLUMN_AXES]
    return " ".join([method, *extra])


def _from_run(run_dir: Path, meta: dict[str, Any] | None = None, study: str = "") -> RunRecord:
    from rt.config import flatten
    from rt.deep.presets import describe
    from rt.deep.train import TrainConfig

    if not (run_dir / runs.CONFIG).exists():
        raise ValueError(f"{run_dir} has {runs.EVALS} but no {runs.CONFIG}: not a run folder "
                         "this report can read")
    saved = runs.read_config(run_dir)  # RunFolderError (a ValueError) naming the file
    try:
        cfg = TrainConfig.from_saved(saved)
    except (ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"{run_dir / runs.CONFIG} cannot be read as a training config "
                         f"({e})") from None
    method = describe(flatten(cfg))
    if meta is not None:
        if (not math.isclose(meta["gamma"], cfg.gamma) or meta["seed"] != cfg.seed
                or meta["env"] not in ("", cfg.env)):
            raise ValueError(f"{run_dir}: {STUDY} says gamma={meta['gamma']}, seed="
                             f"{meta['seed']}, env={meta['env']!r}; its {runs.CONFIG} "
                             f"gamma={cfg.gamma}, seed={cfg.seed}, env={cfg.env!r}")
        method = meta["method"]
    final = None
    if (run_dir / runs.FINAL).exists():
        # strict: no booleans, no integers past a float, NaN only without episodes (the
        # record of final_episodes=0); RunFolderError naming the file and the key
        final = runs.read_final(run_dir / runs.FINAL)
    steps, rets = np.zeros(0), np.zeros(0)
    if (run_dir / runs.EVALS).exists():
        rows = runs.read_evals(run_dir)
        steps = np.array([r.get("step", NAN) for r in rows], dtype=float)
        rets = np.array([r.get("return_mean", NAN) for r in rows], dtype=float)
        ok = np.isfinite(steps) & np.isfinite(rets)
        steps, rets = steps[ok], rets[ok]
    status = "unfinished" if final is None else "finished"
    if final is not None and not math.isfinite(float(final["best"]["mean"])):
        status = "no final score"  # trained with final_episodes=0: nothing to report
    source = flatten(cfg).get("reward_from") or ""
    return RunRecord(run_dir, cfg.env, method, float(cfg.gamma), int(cfg.seed), status, final,
                     steps, rets, study,
                     precision=runs.resolved_precision(cfg, runs.read_machines(run_dir)),
                     source=Path(source).name if source else "")


def mixed_precision(records: Sequence[RunRecord]) -> list[str]:
    """One line per (env, method, gamma) whose finished runs computed in different
    precisions (``auto`` resolves to bf16 on a CPU with AMX, to fp32 elsewhere, so one study
    run on two kinds of machine can mix them): the report pools them, and says so."""
    return pooled_precisions(((r.env, r.method, r.gamma), f"{r.env} {r.method} gamma={r.gamma:g}",
                              r.unit, r.precision) for r in records if r.finished)


def pooled_precisions(items: Iterable[tuple[Any, str, int | str, str]]) -> list[str]:
    """The lines of :func:`mixed_precision` for any pooling: ``items`` are (cell key, cell
    label, seed or :attr:`RunRecord.unit`, precision) of the runs a table pools; one line
    per cell whose seeds computed in more than one precision (empty precisions, runs with
    no precision options, skipped), in the order of the cell keys."""
    groups: dict[Any, dict[str, list[int | str]]] = defaultdict(lambda: defaultdict(list))
    labels: dict[Any, str] = {}
    for key, label, seed, precision in items:
        if precision:
            groups[key][precision].append(seed if isinstance(seed, str) else int(seed))
            labels[key] = label
    return [f"{labels[key]} pools runs of different precisions: "
            + "; ".join(f"seeds {', '.join(map(str, sorted(seeds)))}: {prec}"
                        for prec, seeds in sorted(by.items()))
            for key, by in sorted(groups.items()) if len(by) > 1]


# ----------------------------------------------------------------------------- statistics
def t_eff(gamma: float | np.ndarray) -> float | np.ndarray:
    """The effective horizon :math:`T_{\\mathrm{eff}} = 1/(1-\\gamma)` (inf at gamma = 1)."""
    with np.errstate(divide="ignore"):
        out = 1.0 / (1.0 - np.asarray(gamma, dtype=float))
    return float(out) if out.ndim == 0 else out


def _bootstrap(data: tuple[np.ndarray, ...], statistic, reps: int, seed: int,
               confidence: float) -> tuple[float, float]:
    res = stats.bootstrap(data, statistic, n_resamples=int(reps), method="percentile",
                          confidence_level=confidence, vectorized=True, paired=False,
                          rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _iqm_axis(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return stats.trim_mean(x, 0.25, axis=axis)


def iqm_ci(scores: Sequence[float] | np.ndarray, reps: int = 50_000, seed: int = 0,
           confidence: float = 0.95) -> tuple[float, float, float]:
    """Interquartile mean of ``scores`` (one per seed) and its bootstrap confidence interval.

    The IQM is :func:`rliable.metrics.aggregate_iqm` (Agarwal et al. 2021, "Deep RL at the edge
    of the statistical precipice"): the mean of the middle 50% of the scores,
    ``scipy.stats.trim_mean(scores, 0.25)`` (of 5 scores: the mean of the middle 3).

    The interval is the percentile bootstrap over seeds (``scipy.stats.bootstrap``, ``reps``
    resamples, ``numpy.random.default_rng(seed)``): rliable's stratified bootstrap
    (``rliable.library.get_interval_estimates(..., method="percentile")``) for one task.

    Parameters
    ----------
    scores : (n_seeds,) array
        Final scores, one per seed.
    reps : int
        Bootstrap resamples (rliable suggests 50,000).
    seed : int
        Seed of the bootstrap's generator.
    confidence : float
        Coverage of the interval.

    Returns
    -------
    (iqm, low, high)
        ``low`` and ``high`` are NaN for fewer than 2 scores; all NaN for none.
    """
    from rliable import metrics

    x = np.asarray(scores, dtype=float).ravel()
    if x.size == 0:
        return NAN, NAN, NAN
    point = float(metrics.aggregate_iqm(x[:, None]))
    if x.size < 2:
        return point, NAN, NAN
    if np.ptp(x) == 0:
        return point, point, point
    lo, hi = _bootstrap((x,), _iqm_axis, reps, seed, confidence)
    return point, lo, hi


def mean_ci(scores: Sequence[float] | np.ndarray, reps: int = 50_000, seed: int = 0,
            confidence: float = 0.95) -> tuple[float, float, float]:
    """Mean of ``scores`` over seeds and its percentile bootstrap CI (as :func:`iqm_ci`):
    the band of :func:`plot_return_vs_gamma` (the paper's "95% confidence interval of the
    mean")."""
    x = np.asarray(scores, dtype=float).ravel()
    if x.size == 0:
        return NAN, NAN, NAN
    point = float(x.mean())
    if x.size < 2:
        return point, NAN, NAN
    if np.ptp(x) == 0:
        return point, point, point
    lo, hi = _bootstrap((x,), np.mean, reps, seed, confidence)
    return point, lo, hi


def _poi_axis(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    x = np.moveaxis(x, axis, -1)[..., :, None]
    y = np.moveaxis(y, axis, -1)[..., None, :]
    return (x > y).mean(axis=(-2, -1)) + 0.5 * (x == y).mean(axis=(-2, -1))


def probability_of_improvement(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray,
                               reps: int = 50_000, seed: int = 0, confidence: float = 0.95
                               ) -> tuple[float, float, float]:
    """P(X > Y): the probability that a seed of method X scores above a seed of method Y.

    The point estimate is :func:`rliable.metrics.probability_of_improvement` (Agarwal et al.
    2021, "Deep RL at the edge of the statistical precipice"): the Mann-Whitney U statistic
    over n_x n_y, i.e. P(X > Y) + P(X = Y) / 2 over all pairs of seeds (1.0 when every seed of
    X beats every seed of Y, 0.5 for equal samples).

    The interval is a percentile bootstrap resampling X's and Y's seeds independently
    (``scipy.stats.bootstrap(paired=False)``), as rliable's ``StratifiedIndependentBootstrap``.

    Returns
    -------
    (p, low, high)
        ``low`` and ``high`` are NaN when a side has fewer than 2 scores.
    """
    from rliable import metrics

    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.size == 0 or y.size == 0:
        return NAN, NAN, NAN
    point = float(metrics.probability_of_improvement(x[:, None], y[:, None]))
    if x.size < 2 or y.size < 2:
        return point, NAN, NAN
    if x.min() > y.max() or x.max() < y.min():  # every resample gives the same answer
        return point, point, point
    lo, hi = _bootstrap((x, y), _poi_axis, reps, seed, confidence)
    return point, lo, hi


def method_key(method: str) -> tuple[bool, str]:
    """Sort key of methods: the paper's baseline ``td3`` first, then alphabetically."""
    return (method != "td3", method)


@dataclass(frozen=True)
class Cell:
    """The statistics of one (env, method, gamma) over its finished seeds."""

    env: str
    method: str
    gamma: float
    n: int  # finished seeds
    n_unfinished: int  # unfinished or not started (excluded from the statistics)
    #: the finished runs' :attr:`RunRecord.unit`: seeds, ``"<source>:<seed>"`` for agents on
    #: a frozen r~
    seeds: tuple[int | str, ...]
    scores: np.ndarray  # (n,) best.mean per finished seed, in the order of ``seeds``
    mean: float
    std: float
    max: float
    min: float
    mean_lo: float
    mean_hi: float
    iqm: float
    iqm_lo: float
    iqm_hi: float
    last_mean: float
    last_std: float
    length: float
    distance: float
    last_length: float
    last_distance: float

    @property
    def t_eff(self) -> float:
        return float(t_eff(self.gamma))


def _std(x: np.ndarray) -> float:
    return float(np.std(x, ddof=DDOF)) if x.size > DDOF else NAN


def _nanmean(x: np.ndarray) -> float:
    """Mean over seeds of a value some runs may not report: NaN unless all report it."""
    return float(x.mean()) if x.size and np.isfinite(x).all() else NAN


def cell_table(records: Sequence[RunRecord], reps: int = 50_000, seed: int = 0,
               confidence: float = 0.95) -> list[Cell]:
    """One :class:`Cell` per (env, method, gamma), sorted by env, method, gamma.

    Statistics over the finished seeds (``final.json``): mean, std (``ddof=1``), max and min
    of ``best.mean``; its IQM and 95% CI (:func:`iqm_ci`) and the bootstrap CI of the mean
    (:func:`mean_ci`); the mean and std of ``last.mean``; the means of ``best.length`` /
    ``best.distance`` / ``last.length`` / ``last.distance`` (NaN unless every seed has them).
    Unfinished runs only count in ``n_unfinished``; a cell of unfinished runs only has n = 0
    and NaN statistics.

    Fresh agents on frozen r~ (``source`` set) are told apart by their source and seed, so
    that agents of several sources sharing agent seeds pool as distinct samples. The
    bootstrap resamples them as independent although agents on one source share its r~:
    where a source has several agents, read the CIs as too narrow.

    Raises
    ------
    ValueError
        naming both folders if two finished runs share env, method, gamma and seed (and
        source; e.g. two studies with different fixed options: report them separately).
    """
    groups: dict[tuple[str, str, float], list[RunRecord]] = defaultdict(list)
    for r in records:
        groups[(r.env, r.method, r.gamma)].append(r)
    cells = []
    def order(kv: tuple[tuple[str, str, float], list[RunRecord]]) -> tuple:
        (env, method, gamma), _ = kv
        return (env, method_key(method), gamma)

    for (env, method, gamma), items in sorted(groups.items(), key=order):
        done = sorted((r for r in items if r.finished), key=lambda r: (r.source, r.seed))
        by_unit: dict[int | str, RunRecord] = {}
        for r in done:
            if r.unit in by_unit:
                of = f" on the r~ of {r.source}" if r.source else ""
                raise ValueError(f"{by_unit[r.unit].where} and {r.where} are both {env} "
                                 f"{method} gamma={gamma} seed={r.seed}{of}: report them "
                                 "separately")
            by_unit[r.unit] = r
        best = np.array([r.final_value("best", "mean") for r in done])
        last = np.array([r.final_value("last", "mean") for r in done])
        m, lo, hi = mean_ci(best, reps, seed, confidence)
        iqm, ilo, ihi = iqm_ci(best, reps, seed, confidence)
        cells.append(Cell(
            env=env, method=method, gamma=gamma, n=len(done), n_unfinished=len(items) - len(done),
            seeds=tuple(r.unit for r in done), scores=best, mean=m,
            std=_std(best), max=float(best.max()) if best.size else NAN,
            min=float(best.min()) if best.size else NAN, mean_lo=lo, mean_hi=hi,
            iqm=iqm, iqm_lo=ilo, iqm_hi=ihi, last_mean=_nanmean(last), last_std=_std(last),
            length=_nanmean(np.array([r.final_value("best", "length") for r in done])),
            distance=_nanmean(np.array([r.final_value("best", "distance") for r in done])),
            last_length=_nanmean(np.array([r.final_value("last", "length") for r in done])),
            last_distance=_nanmean(np.array([r.final_value("last", "distance") for r in done])),
        ))
    return cells


@dataclass(frozen=True)
class Poi:
    """P(``x`` beats ``y``) at one (env, gamma), with its bootstrap CI."""

    env: str
    gamma: float
    x: str
    y: str
    n_x: int
    n_y: int
    p: float
    lo: float
    hi: float


def poi_table(cells: Sequence[Cell], baseline: str = "", reps: int = 50_000, seed: int = 0,
              confidence: float = 0.95) -> list[Poi]:
    """:func:`probability_of_improvement` per (env, gamma) and pair of methods.

    ``baseline``: every other method against it (``X`` = the method, ``Y`` = the baseline);
    ``""``: ``td3`` if some cell has it, else every pair (``X`` after ``Y`` alphabetically);
    ``"all"``: every pair. Only cells with finished seeds on both sides enter.
    """
    methods = sorted({c.method for c in cells if c.n})
    if baseline == "":
        baseline = "td3" if "td3" in methods else "all"
    by: dict[tuple[str, float], dict[str, Cell]] = defaultdict(dict)
    for c in cells:
        if c.n:
            by[(c.env, c.gamma)][c.method] = c
    out = []
    for (env, gamma), ms in sorted(by.items()):
        if baseline == "all":
            pairs = [(b, a) for i, a in enumerate(sorted(ms)) for b in sorted(ms)[i + 1:]]
        else:
            pairs = [(m, baseline) for m in sorted(ms) if m != baseline and baseline in ms]
        for x, y in pairs:
            p, lo, hi = probability_of_improvement(ms[x].scores, ms[y].scores, reps, seed,
                                                   confidence)
            out.append(Poi(env, gamma, x, y, ms[x].n, ms[y].n, p, lo, hi))
    return out


def curve(records: Sequence[RunRecord], reps: int = 2_000, seed: int = 0,
          confidence: float = 0.95
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean learning curve over seeds: ``(steps, mean, low, high, n)``.

    Seeds may be evaluated at different steps, and unfinished ones stop early. The steps are
    the union of all seeds' evaluation steps that at least half of the seeds reach; at each,
    the mean is over the seeds whose evaluations reach it (``n``), each seed linearly
    interpolated (``numpy.interp``) between its own evaluation steps and never extrapolated.
    Where all seeds share their steps this is the plain mean over seeds at the common steps.
    ``low`` / ``high``: percentile bootstrap CI of that mean over those seeds
    (``scipy.stats.bootstrap``; NaN where ``n`` < 2).
    """
    rs = [r for r in records if r.steps.size]
    if not rs:
        z = np.zeros(0)
        return z, z, z, z, z.astype(int)
    grid = np.unique(np.concatenate([r.steps for r in rs]))
    ys = np.full((len(rs), grid.size), NAN)
    for i, r in enumerate(rs):
        st, v = _sorted(r.steps, r.returns)
        inside = (grid >= st[0]) & (grid <= st[-1])
        ys[i, inside] = np.interp(grid[inside], st, v)
    keep = np.isfinite(ys).sum(axis=0) >= math.ceil(len(rs) / 2)  # no one-seed tails
    grid, ys = grid[keep], ys[:, keep]
    covered = np.isfinite(ys)
    n = covered.sum(axis=0)
    mean = np.nanmean(ys, axis=0)
    lo, hi = np.full(grid.size, NAN), np.full(grid.size, NAN)
    for pattern in {tuple(col) for col in covered.T}:  # bootstrap steps with the same seeds
        rows = np.array(pattern)
        if rows.sum() < 2:
            continue
        cols = np.flatnonzero((covered == rows[:, None]).all(axis=0))
        data = ys[np.ix_(rows, cols)]
        res = stats.bootstrap((data,), np.mean, axis=0, n_resamples=int(reps),
                              method="percentile", confidence_level=confidence, vectorized=True,
                              batch=max(1, int(2e7 // data.size)),
                              rng=np.random.default_rng(seed))
        lo[cols] = res.confidence_interval.low
        hi[cols] = res.confidence_interval.high
        flat = np.ptp(data, axis=0) == 0  # every seed equal: the interval is the point
        lo[cols[flat]], hi[cols[flat]] = mean[cols[flat]], mean[cols[flat]]
    return grid, mean, lo, hi, n


def _sorted(steps: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(steps, kind="stable")
    return steps[order], values[order]


# ----------------------------------------------------------------------------- tables
def _f(v: float, digits: int = 1) -> str:
    """A number for a table: blank if NaN, inf as ``inf``."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if math.isinf(v):
        return "inf"
    return f"{v:.{digits}f}"


def _pm(a: float, b: float, digits: int = 1, sep: str = " ± ") -> str:
    if math.isnan(a):
        return ""
    return _f(a, digits) + (sep + _f(b, digits) if not math.isnan(b) else "")


def _ci(lo: float, hi: float, digits: int = 1) -> str:
    return "" if math.isnan(lo) else f"[{_f(lo, digits)}, {_f(hi, digits)}]"


def _g(gamma: float) -> str:
    return f"{gamma:g}"


#: (header, cell -> text) of the Markdown final-score table.
MD_COLUMNS: tuple[str, ...] = (
    "env", "method", "γ", "T_eff", "n", "unfinished", "best: mean ± std", "best: max",
    "IQM [95% CI]", "last: mean ± std", "length", "distance")


def _md_row(c: Cell) -> list[str]:
    return [c.env, c.method, _g(c.gamma), _f(c.t_eff), str(c.n), str(c.n_unfinished),
            _pm(c.mean, c.std), _f(c.max), (_f(c.iqm) + " " + _ci(c.iqm_lo, c.iqm_hi)).strip(),
            _pm(c.last_mean, c.last_std), _f(c.length), _f(c.distance, 2)]


def md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A Markdown table of ``header`` and ``rows`` (texts)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def markdown_tables(cells: Sequence[Cell], pois: Sequence[Poi]) -> tuple[str, str]:
    """(final-score table, probability-of-improvement table) in Markdown."""
    main = md_table(MD_COLUMNS, (_md_row(c) for c in cells))
    poi = md_table(("env", "γ", "P(X > Y)", "X", "Y", "n_X", "n_Y", "95% CI"),
              ([p.env, _g(p.gamma), _f(p.p, 3), p.x, p.y, str(p.n_x), str(p.n_y),
                _ci(p.lo, p.hi, 3)] for p in pois))
    return main, poi


#: The columns of ``report.csv`` (numbers at full precision, blank = NaN).
CSV_COLUMNS: tuple[str, ...] = (
    "env", "method", "gamma", "t_eff", "n", "n_unfinished", "seeds", "best_mean", "best_std",
    "best_max", "best_min", "mean_ci_low", "mean_ci_high", "iqm", "iqm_ci_low", "iqm_ci_high",
    "last_mean", "last_std", "length", "distance", "last_length", "last_distance")


def _num(v: float) -> str:
    return "" if math.isnan(v) else repr(float(v))


def csv_text(cells: Sequence[Cell], command: str = "") -> str:
    """``report.csv``: one row per cell (:data:`CSV_COLUMNS`); first line ``# <command>``."""
    buf = io.StringIO()
    if command:
        buf.write(f"# regenerate with: {command}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for c in cells:
        w.writerow([c.env, c.method, repr(c.gamma), _num(c.t_eff), c.n, c.n_unfinished,
                    " ".join(map(str, c.seeds)),
                    *(_num(getattr(c, k)) for k in (
                        "mean", "std", "max", "min", "mean_lo", "mean_hi", "iqm", "iqm_lo",
                        "iqm_hi", "last_mean", "last_std", "length", "distance", "last_length",
                        "last_distance"))])
    return buf.getvalue()


def poi_csv_text(pois: Sequence[Poi], command: str = "") -> str:
    """``poi.csv``: one row per (env, gamma, X, Y); first line ``# <command>``."""
    buf = io.StringIO()
    if command:
        buf.write(f"# regenerate with: {command}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("env", "gamma", "x", "y", "n_x", "n_y", "p_x_beats_y", "ci_low", "ci_high"))
    for p in pois:
        w.writerow([p.env, repr(p.gamma), p.x, p.y, p.n_x, p.n_y, _num(p.p), _num(p.lo),
                    _num(p.hi)])
    return buf.getvalue()


def _tex(s: str) -> str:
    return re.sub(r"([&%$#_{}])", r"\\\1", s)


def latex_text(cells: Sequence[Cell], pois: Sequence[Poi], command: str = "") -> str:
    """``report.tex``: two booktabs ``tabular`` s (final scores; probability of improvement),
    one row per cell / pair, then :func:`paper_latex` (one tabular per env in the paper's
    layout); first line ``% <command>``."""
    lines = [f"% regenerate with: {command}"] if command else []
    lines += [
        "% final scores: best checkpoint's re-evaluation mean, over seeds (std: ddof=1);",
        "% IQM and 95% percentile-bootstrap CI over seeds (Agarwal et al. 2021)",
        r"\begin{tabular}{llrrrrrlrrr}", r"\toprule",
        r"Env & Method & $\gamma$ & $T_{\mathrm{eff}}$ & $n$ & Avg. & Max & IQM [95\% CI] & "
        r"Last & Length & Distance \\", r"\midrule"]
    pm = r" \pm "
    for c in cells:
        iqm = f"{_f(c.iqm)} {_ci(c.iqm_lo, c.iqm_hi)}".strip()
        lines.append(" & ".join([
            _tex(c.env), _tex(c.method), _g(c.gamma), _f(c.t_eff), str(c.n),
            f"${_pm(c.mean, c.std, sep=pm)}$" if c.n else "", _f(c.max), iqm,
            _f(c.last_mean), _f(c.length), _f(c.distance, 2)]) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", "",
              "% probability of improvement P(X > Y) over seeds, 95% bootstrap CI",
              r"\begin{tabular}{lrllrrl}", r"\toprule",
              r"Env & $\gamma$ & X & Y & $n_X$ & $n_Y$ & $P(X > Y)$ [95\% CI] \\", r"\midrule"]
    for p in pois:
        lines.append(" & ".join([_tex(p.env), _g(p.gamma), _tex(p.x), _tex(p.y), str(p.n_x),
                                 str(p.n_y), f"{_f(p.p, 3)} {_ci(p.lo, p.hi, 3)}".strip()])
                     + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", ""]
    if any(c.n for c in cells):
        lines += ["% the same numbers in the paper's appendix layout", paper_latex(cells)]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- paper layout
@dataclass(frozen=True)
class PaperTable:
    """One env's table in the paper's appendix layout: ``cells[(method, gamma)]`` (absent:
    no finished seed there), ``methods`` in :func:`method_key` order, ``gammas`` decreasing
    (1, 0.995, 0.99, ... as in the paper)."""

    env: str
    methods: tuple[str, ...]
    gammas: tuple[float, ...]
    cells: dict[tuple[str, float], Cell]

    @property
    def seeds(self) -> set[int]:
        """The distinct numbers of finished seeds of the table's cells."""
        return {c.n for c in self.cells.values()}


def paper_table(cells: Sequence[Cell]) -> list[PaperTable]:
    """The cells with finished seeds, one :class:`PaperTable` per env (sorted by env)."""
    done = [c for c in cells if c.n]
    out = []
    for env in sorted({c.env for c in done}):
        here = [c for c in done if c.env == env]
        out.append(PaperTable(
            env, tuple(sorted({c.method for c in here}, key=method_key)),
            tuple(sorted({c.gamma for c in here}, reverse=True)),
            {(c.method, c.gamma): c for c in here}))
    return out


def _paper_cell(t: PaperTable, m: str, g: float, stat: str, pm: str = " ± ",
                math_mode: bool = False) -> str:
    """``mean ± std`` or ``max`` of one cell ("" if absent), followed by `` (n=<seeds>)``
    when the table's cells differ in their numbers of seeds."""
    c = t.cells.get((m, g))
    if c is None:
        return ""
    text = _pm(c.mean, c.std, sep=pm) if stat == "mean" else _f(c.max)
    if math_mode:
        text = f"${text}$"
    return text + (f" (n={c.n})" if len(t.seeds) > 1 else "")


def _paper_caption(t: PaperTable) -> str:
    n = t.seeds
    seeds = f"{next(iter(n))} seeds per cell" if len(n) == 1 else "n: seeds of the cell"
    return f"{t.env}, final score of the best checkpoint over seeds ({seeds})"


def paper_markdown(cells: Sequence[Cell]) -> str:
    """The paper's appendix tables in Markdown: per env, a table of mean ± std (``ddof=1``)
    and one of the max over seeds, one row per method, one column per gamma (decreasing);
    the numbers of :func:`markdown_tables`' per-cell table."""
    parts = []
    for t in paper_table(cells):
        head = [f"γ = {_g(g)}" for g in t.gammas]
        for stat, name in (("mean", "mean ± std"), ("max", "max")):
            parts += [f"**{_paper_caption(t)}: {name}**", "",
                      md_table([f"{t.env}: {name}", *head],
                               ([m, *(_paper_cell(t, m, g, stat) for g in t.gammas)]
                                for m in t.methods)), ""]
    return "\n".join(parts).rstrip("\n")


def paper_csv_text(cells: Sequence[Cell], command: str = "") -> str:
    """``paper_table.csv``: the paper's layout at full precision. Columns ``env, method,
    statistic`` (``mean``, ``std``, ``max``, ``n``) and one per gamma of any env, decreasing
    (header: the gamma); blank where the cell has no finished seed. First line ``# <command>``.
    """
    tables = paper_table(cells)
    gammas = sorted({g for t in tables for g in t.gammas}, reverse=True)
    buf = io.StringIO()
    if command:
        buf.write(f"# regenerate with: {command}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["env", "method", "statistic", *(repr(g) for g in gammas)])
    for t in tables:
        for stat in ("mean", "std", "max", "n"):
            for m in t.methods:
                row = []
                for g in gammas:
                    c = t.cells.get((m, g))
                    row.append("" if c is None else str(c.n) if stat == "n"
                               else _num(getattr(c, stat)))
                w.writerow([t.env, m, stat, *row])
    return buf.getvalue()


def paper_latex(cells: Sequence[Cell]) -> str:
    """The paper's appendix tables as booktabs tabulars, one per env: a block of
    :math:`\\mathrm{mean} \\pm \\mathrm{std}` rows and a block of max rows, one row per
    method, one column per gamma (decreasing)."""
    lines = []
    pm = r" \pm "
    for t in paper_table(cells):
        lines += [f"% {_paper_caption(t)}; top: mean $\\pm$ std (ddof={DDOF}), bottom: max",
                  r"\begin{tabular}{l" + "r" * len(t.gammas) + "}", r"\toprule",
                  f"{_tex(t.env)} & " + " & ".join(f"$\\gamma = {_g(g)}$" for g in t.gammas)
                  + r" \\", r"\midrule"]
        for m in t.methods:
            lines.append(" & ".join([f"{_tex(m)} avg.", *(
                _paper_cell(t, m, g, "mean", pm, math_mode=True) for g in t.gammas)]) + r" \\")
        lines.append(r"\midrule")
        for m in t.methods:
            lines.append(" & ".join([f"{_tex(m)} max", *(
                _paper_cell(t, m, g, "max") for g in t.gammas)]) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}", ""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_legend(fig, axes, bottom: float, ncol: int | None = None,
                  fontsize: float | None = None) -> None:
    """One legend for the whole figure, below the panels: each label of ``axes`` once (the
    first handle drawn with it), in ``ncol`` columns (default: one row; matplotlib fills
    the columns first), then ``tight_layout`` above ``bottom`` (figure fraction). A legend
    wider than the figure widens the figure to fit it."""
    legend: dict[str, object] = {}  # label -> handle, over every panel
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(lab, h)
    leg = fig.legend(list(legend.values()), list(legend), loc="lower center",
                     ncol=max(1, len(legend) if ncol is None else ncol), frameon=False,
                     fontsize=fontsize)
    width = leg.get_window_extent(fig.canvas.get_renderer()).width / fig.dpi  # inches
    if width > 0.98 * fig.get_figwidth():
        fig.set_size_inches(width / 0.98, fig.get_figheight())
    fig.tight_layout(rect=(0, bottom, 1, 1))


def _recip(v):
    with np.errstate(divide="ignore"):
        return 1.0 / np.asarray(v, dtype=float)


def _colors(methods: Iterable[str]) -> dict[str, str]:
    return {m: f"C{i}" for i, m in enumerate(sorted(methods, key=method_key))}


def gamma_position(gammas: Sequence[float] | np.ndarray) -> np.ndarray:
    """Where :func:`plot_return_vs_gamma` draws each gamma: at ``1 - gamma`` (on a log axis,
    reversed); gamma = 1 (no finite 1 - gamma) at a quarter of the smallest positive
    ``1 - gamma`` (its tick says 1, its effective horizon inf)."""
    g = np.asarray(gammas, dtype=float)
    gaps = 1.0 - g
    positive = gaps[gaps > 0]
    one = (positive.min() if positive.size else 4e-3) / 4
    return np.where(gaps > 0, gaps, one)


def plot_return_vs_gamma(cells: Sequence[Cell]):
    """The paper's Hopper figure: final score against gamma, one panel per env.

    Per method (one colour): the mean over seeds (solid, label ``"<method> mean"``), its 95%
    percentile-bootstrap CI (band; :func:`mean_ci`) and the max over seeds (dashed,
    ``"<method> max"``). The x axis is :math:`1-\\gamma` on a log scale, reversed, ticks
    labelled with gamma (the plotted x data are :func:`gamma_position`: ``1 - gamma``, and
    gamma = 1 just right of the largest gamma below 1), so that 0.9, 0.99, 0.999 are evenly
    spaced and 0.3 ... 0.7 nearly so. The top axis shows
    :math:`T_{\\mathrm{eff}} = 1/(1-\\gamma)`. One legend for all panels, below them
    (:func:`figure_legend`), a column per method. Returns the Figure.
    """
    plt = _plt()
    cells = [c for c in cells if c.n]
    envs = sorted({c.env for c in cells})
    methods = {c.method for c in cells}
    colors = _colors(methods)
    fig, axes = plt.subplots(1, max(1, len(envs)), figsize=(6.4 * max(1, len(envs)), 5.6),
                             squeeze=False)
    for ax, env in zip(axes[0], envs, strict=False):
        here = [c for c in cells if c.env == env]
        gammas = np.array(sorted({c.gamma for c in here}))
        where = dict(zip(gammas.tolist(), gamma_position(gammas).tolist(), strict=True))
        for m in sorted({c.method for c in here}, key=method_key):
            cs = sorted((c for c in here if c.method == m), key=lambda c: c.gamma)
            x = np.array([where[c.gamma] for c in cs])
            ax.plot(x, [c.mean for c in cs], "-o", color=colors[m], lw=2, ms=4,
                    label=f"{m} mean")
            lo, hi = np.array([c.mean_lo for c in cs]), np.array([c.mean_hi for c in cs])
            ax.fill_between(x, lo, hi, color=colors[m], alpha=0.2, lw=0,
                            label=f"{m} 95% CI of the mean")
            if x.size == 1:  # a band of one point is invisible: a bar instead
                ax.vlines(x, lo, hi, color=colors[m], alpha=0.3, lw=8)
            ax.plot(x, [c.max for c in cs], "--x", color=colors[m], lw=1.3, ms=5,
                    label=f"{m} max")
        if gammas.size == 1:  # one gamma: a factor 2 either side, not an empty x range
            ax.set_xlim(where[gammas[0]] / 2, where[gammas[0]] * 2)
        ax.set_xscale("log")
        xt = [where[g] for g in gammas]
        ax.set_xticks(xt, [_g(g) for g in gammas])
        ax.minorticks_off()
        ax.invert_xaxis()  # gamma increases to the right
        ax.set_xlabel(r"$\gamma$ (log scale of $1-\gamma$)")
        top = ax.secondary_xaxis("top", functions=(_recip, _recip))
        top.set_xticks([1.0 / x for x in xt],
                       [f"{float(t_eff(g)):.4g}" if g < 1 else r"$\infty$" for g in gammas])
        top.minorticks_off()
        top.set_xlabel(r"$T_{\mathrm{eff}} = 1/(1-\gamma)$")
        ax.set_ylabel("return of the best checkpoint (re-evaluation)")
        ax.set_title(env)
        ax.grid(alpha=0.3)
    # below the panels, one column per method (mean, CI, max): never over the data
    figure_legend(fig, axes, bottom=0.15, ncol=max(1, len(methods)), fontsize=8)
    return fig


def plot_learning_curves(records: Sequence[RunRecord], reps: int = 2_000, seed: int = 0):
    """Evaluation return against env steps, one panel per (env, gamma), one colour per
    method: the mean over seeds (label ``"<method> (n=<seeds>)"``) and its 95% CI band
    (:func:`curve`: at each step the seeds that reached it, percentile bootstrap of the mean).
    Unfinished runs enter (their evaluations so far). Returns the Figure."""
    plt = _plt()
    from matplotlib.ticker import EngFormatter
    rs = [r for r in records if r.steps.size]
    panels = sorted({(r.env, r.gamma) for r in rs})
    colors = _colors({r.method for r in rs})
    ncols = min(4, max(1, len(panels)))
    nrows = max(1, math.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.6 * nrows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax, (env, gamma) in zip(axes.flat, panels, strict=False):
        for m in sorted({r.method for r in rs if (r.env, r.gamma) == (env, gamma)},
                        key=method_key):
            group = [r for r in rs if (r.env, r.gamma, r.method) == (env, gamma, m)]
            steps, mean, lo, hi, _ = curve(group, reps, seed)
            ax.plot(steps, mean, color=colors[m], lw=1.8, label=f"{m} (n={len(group)})")
            ax.fill_between(steps, lo, hi, color=colors[m], alpha=0.2, lw=0)
        ax.set_title(rf"{env}, $\gamma$ = {_g(gamma)} ($T_{{\mathrm{{eff}}}}$ = "
                     f"{_f(float(t_eff(gamma)))})", fontsize=10)
        ax.set_xlabel("environment steps")
        # 20k, 1M: long step numbers would run into each other on a small panel
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
