"""Statistics over seeds, as rliable computes them (Agarwal et al. 2021).

Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the Statistical Precipice"
(NeurIPS), and their library ``rliable``: aggregate scores with the interquartile mean (IQM)
and a stratified bootstrap confidence interval, compare methods with the probability of
improvement, show the whole score distribution with performance profiles, and the course of
training with IQM curves over steps. Pure functions on arrays, plus :func:`cell_table` /
:func:`poi_table`, which compute them per (env, method, gamma) from
:class:`rt.deep.records.RunRecord` s:

* the final score of a seed is ``final.json``'s ``last.mean``: the **last policy**'s mean
  return over ``final_episodes`` (100 by default) fresh episodes, the headline of every
  table and figure (rliable's recommendation: report the final policy, since selecting a
  checkpoint by its evaluations is optimistic). ``best.mean``, the best checkpoint's
  re-evaluation, is secondary (the best checkpoint is the max over the periodic
  evaluations: optimistic, though re-evaluated on fresh episodes), as in the paper's table;
* "std" is the sample standard deviation over seeds (``ddof=1``, :data:`DDOF`);
* the IQM is :func:`rliable.metrics.aggregate_iqm` (the 25% trimmed mean,
  ``scipy.stats.trim_mean(x, 0.25)``) and the probability of improvement
  :func:`rliable.metrics.probability_of_improvement` (Mann-Whitney U / (n_x n_y), i.e.
  P(X > Y) + P(X = Y) / 2);
* a performance profile (:func:`performance_profile`) is rliable's score distribution
  (``rliable.library.run_score_deviation``): at each threshold tau, the fraction of runs
  whose score is above tau;
* an IQM curve (:func:`curve`) is the IQM over seeds at each evaluation step (rliable's
  sample-efficiency curve);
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

:func:`pearson`, the correlation of two paired samples, is the one every r~ diagnostic of a
run uses: discounted sums of r~ against returns (:mod:`rt.deep.tweaker`), r~ against r on
a TD3 batch (:mod:`rt.deep.train`), r~(s_t) against the forward velocity
(:mod:`rt.deep.evaluate`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rt.deep.records import RunRecord, method_key

__all__ = ["DDOF", "t_eff", "pearson", "iqm_ci", "mean_ci", "probability_of_improvement",
           "performance_profile", "curve", "Cell", "cell_table", "Poi", "poi_table"]

#: Delta degrees of freedom of the "± std" over seeds (1: the sample standard deviation).
DDOF = 1
NAN = float("nan")


def t_eff(gamma: float | np.ndarray) -> float | np.ndarray:
    """The effective horizon :math:`T_{\\mathrm{eff}} = 1/(1-\\gamma)` (inf at gamma = 1)."""
    with np.errstate(divide="ignore"):
        out = 1.0 / (1.0 - np.asarray(gamma, dtype=float))
    return float(out) if out.ndim == 0 else out


def pearson(a: np.ndarray | Sequence[float], b: np.ndarray | Sequence[float]) -> float:
    """Pearson correlation coefficient of two paired samples.

    ``sum (a_i - mean a)(b_i - mean b) / sqrt(sum (a_i - mean a)^2 sum (b_i - mean b)^2)``,
    computed in float64.

    Parameters
    ----------
    a, b : (n,) paired samples (array-like, converted to float64).

    Returns
    -------
    float
        The correlation, clipped to [-1, 1] against rounding (as ``numpy.corrcoef``); NaN
        when ``n < 2``, when either side is constant (every value equal, tested exactly, so
        that the rounding of the mean of equal values gives no spurious number) or when
        either side holds a NaN.

    Raises
    ------
    ValueError
        If ``a`` and ``b`` are not 1-D of the same length.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(f"pearson: a and b must be (n,) of the same n, got shapes {a.shape} "
                         f"and {b.shape}")
    if a.size < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return NAN
    a, b = a - a.mean(), b - b.mean()
    denom = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float(np.clip(float((a * b).sum()) / denom, -1.0, 1.0)) if denom > 0 else NAN


def _bootstrap(data: tuple[np.ndarray, ...], statistic: Callable[..., np.ndarray], reps: int,
               seed: int, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap CI of ``statistic`` (vectorized, resampling each array of
    ``data`` independently, ``numpy.random.default_rng(seed)``): ``(low, high)``."""
    from scipy import stats

    res = stats.bootstrap(data, statistic, n_resamples=int(reps), method="percentile",
                          confidence_level=confidence, vectorized=True, paired=False,
                          rng=np.random.default_rng(seed))
    return res.confidence_interval.low, res.confidence_interval.high


def _iqm_axis(x: np.ndarray, axis: int = -1) -> np.ndarray:
    from scipy import stats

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
    return point, float(lo), float(hi)


def mean_ci(scores: Sequence[float] | np.ndarray, reps: int = 50_000, seed: int = 0,
            confidence: float = 0.95) -> tuple[float, float, float]:
    """Mean of ``scores`` over seeds and its percentile bootstrap CI (as :func:`iqm_ci`):
    the band of :func:`rt.deep.figures.plot_return_vs_gamma` (the paper's "95% confidence
    interval of the mean")."""
    x = np.asarray(scores, dtype=float).ravel()
    if x.size == 0:
        return NAN, NAN, NAN
    point = float(x.mean())
    if x.size < 2:
        return point, NAN, NAN
    if np.ptp(x) == 0:
        return point, point, point
    lo, hi = _bootstrap((x,), np.mean, reps, seed, confidence)
    return point, float(lo), float(hi)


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
    return point, float(lo), float(hi)


def performance_profile(scores: Sequence[float] | np.ndarray, taus: Sequence[float] | np.ndarray,
                        reps: int = 2_000, seed: int = 0, confidence: float = 0.95
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A performance profile (score distribution) and its pointwise bootstrap CI.

    At each threshold ``tau`` the fraction of runs whose score is above it,
    ``mean(scores > tau)``: ``rliable.library.run_score_deviation`` (the profile of
    ``rliable.library.create_performance_profile(use_score_distribution=True)``, Agarwal et
    al. 2021, Sec. 4.2). The band is the percentile bootstrap over runs at each threshold
    (``scipy.stats.bootstrap``, ``reps`` resamples, ``numpy.random.default_rng(seed)``):
    rliable's stratified bootstrap for one task, computed here since rliable draws from
    numpy's global RNG.

    Parameters
    ----------
    scores : (n_runs,) array
        One score per run (normalized or raw: the thresholds are on the same scale).
    taus : (n_taus,) array
        The thresholds.
    reps, seed, confidence
        Bootstrap resamples, the seed of its generator, the coverage of the band.

    Returns
    -------
    (profile, low, high)
        Arrays of shape ``(n_taus,)``; ``low`` and ``high`` NaN for fewer than 2 runs, equal
        to the profile where every run is on one side of the threshold.
    """
    x = np.asarray(scores, dtype=float).ravel()
    tau = np.asarray(taus, dtype=float).ravel()
    if x.size == 0:
        nan = np.full(tau.size, NAN)
        return nan, nan, nan.copy()
    profile = (x[None, :] > tau[:, None]).mean(axis=1)
    if x.size < 2:
        nan = np.full(tau.size, NAN)
        return profile, nan, nan.copy()

    def fraction_above(s: np.ndarray, axis: int = -1) -> np.ndarray:
        # (..., n) -> (n_taus, ...): scipy wants the statistic's own axis first
        s = np.moveaxis(s, axis, -1)
        return np.moveaxis((s[..., None, :] > tau[:, None]).mean(axis=-1), -1, 0)

    lo, hi = np.array(profile), np.array(profile)
    open_ = (profile > 0) & (profile < 1)  # elsewhere every resample gives the profile
    if open_.any():
        blo, bhi = _bootstrap((x,), fraction_above, reps, seed, confidence)
        lo[open_], hi[open_] = np.asarray(blo)[open_], np.asarray(bhi)[open_]
    return profile, lo, hi


def _sorted(steps: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(steps, kind="stable")
    return steps[order], values[order]


#: The statistics of :func:`curve`: name -> the statistic over seeds (vectorized, ``axis``).
CURVE_STATISTICS: dict[str, Callable[..., np.ndarray]] = {"iqm": _iqm_axis, "mean": np.mean}


def curve(series: Sequence[tuple[np.ndarray, np.ndarray]], statistic: str = "iqm",
          reps: int = 2_000, seed: int = 0, confidence: float = 0.95
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A learning curve over seeds: ``(steps, point, low, high, n)``.

    ``series`` holds one ``(steps, values)`` per seed (e.g.
    :meth:`rt.deep.records.RunRecord.series`). Seeds may be evaluated at different steps,
    and unfinished ones stop early. The steps are the union of all seeds' evaluation steps
    that at least half of the seeds reach; at each, the statistic (``"iqm"``: the IQM,
    rliable's sample-efficiency curve; ``"mean"``) is over the seeds whose evaluations
    reach it (``n``), each seed linearly interpolated (``numpy.interp``) between its own
    evaluation steps and never extrapolated. Where all seeds share their steps this is the
    plain statistic over seeds at the common steps. ``low`` / ``high``: percentile bootstrap
    CI of it over those seeds (``scipy.stats.bootstrap``; NaN where ``n`` < 2).

    Raises
    ------
    ValueError
        for a ``statistic`` other than those of :data:`CURVE_STATISTICS`.
    """
    from scipy import stats

    if statistic not in CURVE_STATISTICS:
        raise ValueError(f"statistic={statistic!r}, expected one of "
                         f"{', '.join(CURVE_STATISTICS)}")
    fn = CURVE_STATISTICS[statistic]
    rs = [(np.asarray(s, float), np.asarray(v, float)) for s, v in series if len(s)]
    if not rs:
        z = np.zeros(0)
        return z, z, z, z, z.astype(int)
    grid = np.unique(np.concatenate([s for s, _ in rs]))
    ys = np.full((len(rs), grid.size), NAN)
    for i, (s, v) in enumerate(rs):
        st, vv = _sorted(s, v)
        inside = (grid >= st[0]) & (grid <= st[-1])
        ys[i, inside] = np.interp(grid[inside], st, vv)
    keep = np.isfinite(ys).sum(axis=0) >= math.ceil(len(rs) / 2)  # no one-seed tails
    grid, ys = grid[keep], ys[:, keep]
    covered = np.isfinite(ys)
    n = covered.sum(axis=0)
    point = np.full(grid.size, NAN)
    lo, hi = np.full(grid.size, NAN), np.full(grid.size, NAN)
    for pattern in {tuple(col) for col in covered.T}:  # steps with the same seeds, together
        rows = np.array(pattern)
        cols = np.flatnonzero((covered == rows[:, None]).all(axis=0))
        data = ys[np.ix_(rows, cols)]
        point[cols] = fn(data, axis=0)
        if rows.sum() < 2:
            continue
        res = stats.bootstrap((data,), fn, axis=0, n_resamples=int(reps),
                              method="percentile", confidence_level=confidence, vectorized=True,
                              batch=max(1, int(2e7 // data.size)),
                              rng=np.random.default_rng(seed))
        lo[cols] = res.confidence_interval.low
        hi[cols] = res.confidence_interval.high
        flat = np.ptp(data, axis=0) == 0  # every seed equal: the interval is the point
        lo[cols[flat]], hi[cols[flat]] = point[cols[flat]], point[cols[flat]]
    return grid, point, lo, hi, n


@dataclass(frozen=True)
class Cell:
    """The statistics of one (env, method, gamma) over its finished seeds.

    The headline is the last policy (``final.json`` ``last``): ``scores``, ``mean`` ...
    ``distance``. The best checkpoint's (``best``; optimistic: the max over evaluations) are
    the ``best_*`` fields, NaN unless every seed has one (a scores file may lack it).
    """

    env: str
    method: str
    gamma: float
    n: int  # finished seeds
    n_unfinished: int  # unfinished or not started (excluded from the statistics)
    #: the finished runs' :attr:`RunRecord.unit`: seeds, ``"<source>:<seed>"`` for agents on
    #: a frozen r~
    seeds: tuple[int | str, ...]
    scores: np.ndarray  # (n,) last.mean per finished seed, in the order of ``seeds``
    mean: float
    std: float
    max: float
    min: float
    mean_lo: float
    mean_hi: float
    iqm: float
    iqm_lo: float
    iqm_hi: float
    length: float
    distance: float
    best_scores: np.ndarray  # (n,) best.mean per finished seed
    best_mean: float
    best_std: float
    best_max: float
    best_min: float
    best_iqm: float
    best_iqm_lo: float
    best_iqm_hi: float
    best_length: float
    best_distance: float

    @property
    def t_eff(self) -> float:
        return float(t_eff(self.gamma))


def _std(x: np.ndarray) -> float:
    return float(np.std(x, ddof=DDOF)) if x.size > DDOF else NAN


def _nanmean(x: np.ndarray) -> float:
    """Mean over seeds of a value some runs may not report: NaN unless all report it."""
    return float(x.mean()) if x.size and np.isfinite(x).all() else NAN


def _summary(x: np.ndarray, reps: int, seed: int, confidence: float) -> dict[str, float]:
    """mean, std, max, min, mean CI, IQM and its CI of ``x`` over seeds; NaN unless every
    seed has a value."""
    if not x.size or not np.isfinite(x).all():
        return dict.fromkeys(("mean", "std", "max", "min", "mean_lo", "mean_hi", "iqm",
                              "iqm_lo", "iqm_hi"), NAN)
    m, lo, hi = mean_ci(x, reps, seed, confidence)
    iqm, ilo, ihi = iqm_ci(x, reps, seed, confidence)
    return {"mean": m, "std": _std(x), "max": float(x.max()), "min": float(x.min()),
            "mean_lo": lo, "mean_hi": hi, "iqm": iqm, "iqm_lo": ilo, "iqm_hi": ihi}


def cell_table(records: Sequence[RunRecord], reps: int = 50_000, seed: int = 0,
               confidence: float = 0.95) -> list[Cell]:
    """One :class:`Cell` per (env, method, gamma), sorted by env, method, gamma.

    Statistics over the finished seeds (``final.json``), of the last policy (the headline):
    mean, std (``ddof=1``), max and min of ``last.mean``; its IQM and 95% CI (:func:`iqm_ci`)
    and the bootstrap CI of the mean (:func:`mean_ci`); the means of ``last.length`` /
    ``last.distance``; and the same of the best checkpoint (``best_*``; its mean CI is not
    kept). A mean of a value some seeds lack is NaN. Unfinished runs only count in
    ``n_unfinished``; a cell of unfinished runs only has n = 0 and NaN statistics.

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
        last = np.array([r.last for r in done])
        best = np.array([r.best for r in done])
        head = _summary(last, reps, seed, confidence)
        opt = _summary(best, reps, seed, confidence)

        def mean_of(which: str, key: str, done=done) -> float:
            return _nanmean(np.array([r.final_value(which, key) for r in done]))

        cells.append(Cell(
            env=env, method=method, gamma=gamma, n=len(done), n_unfinished=len(items) - len(done),
            seeds=tuple(r.unit for r in done), scores=last, **head,
            length=mean_of("last", "length"), distance=mean_of("last", "distance"),
            best_scores=best, best_mean=opt["mean"], best_std=opt["std"],
            best_max=opt["max"], best_min=opt["min"], best_iqm=opt["iqm"],
            best_iqm_lo=opt["iqm_lo"], best_iqm_hi=opt["iqm_hi"],
            best_length=mean_of("best", "length"), best_distance=mean_of("best", "distance")))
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
    """:func:`probability_of_improvement` of the last policies' scores per (env, gamma) and
    pair of methods.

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
