"""The figures of ``rt deep report``, ``rt deep compare`` and the study scripts.

Each function returns the :class:`matplotlib.figure.Figure` (so that tests can read the
plotted data) and states what every band is, in its legend or axis label:

* :func:`plot_learning_curves`: the one style of every learning-curve figure (the report's,
  ``rt deep compare``'s, ``studies/hopper_study.py``'s): per method, the IQM over seeds at
  each evaluation step and its 95% bootstrap CI (:func:`rt.deep.stats.curve`, rliable's
  sample-efficiency curve), any column of ``evals.csv``;
* :func:`plot_return_vs_gamma`: the last policy's final score against gamma (the paper's
  Hopper figure), drawn only for envs with at least 2 gammas;
* :func:`plot_performance_profiles`: the last policies' score distributions
  (:func:`rliable.plot_utils.plot_performance_profiles` of
  :func:`rt.deep.stats.performance_profile`), on the testbeds normalized between
  puddle-staying and the optimum (:func:`normalization`);
* :func:`figure_legend` (one legend below the panels) and :func:`save` (the regenerating
  command in the file's metadata), used by the study scripts' other figures too.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rt.deep.records import RunRecord, method_key
from rt.deep.stats import Cell, curve, performance_profile, t_eff

__all__ = ["figure_legend", "colors", "gamma_position", "plot_return_vs_gamma",
           "curve_label", "plot_learning_curves", "normalization", "plot_performance_profiles",
           "save", "FORMATS"]

#: Figure formats :func:`save` writes.
FORMATS = ("png", "pdf", "svg")
#: The default metric of :func:`plot_learning_curves`: (evals.csv column, axis label).
RETURN = ("return_mean", "evaluation return")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _g(gamma: float) -> str:
    return f"{gamma:g}"


def figure_legend(fig, axes, bottom: float | None = None, ncol: int | None = None,
                  fontsize: float | None = None) -> None:
    """One legend for the whole figure, below the panels, then ``tight_layout`` above it.

    Each label of ``axes`` once; where one axis has artists of different kinds under one
    label (a curve and its band) they make one entry, drawn over each other. ``ncol``
    columns (default: one row; matplotlib fills the columns first). ``bottom`` (figure
    fraction) is where the panels start; None: just above the legend's own height. A
    legend wider than the figure widens the figure to fit it.
    """
    from matplotlib.legend_handler import HandlerTuple

    legend: dict[str, list] = {}  # label -> handles, from the first axis that has it
    for ax in np.ravel(axes):
        here: dict[str, list] = {}
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            kinds = here.setdefault(lab, [])
            if all(type(k) is not type(h) for k in kinds):
                kinds.append(h)
        for lab, hs in here.items():
            legend.setdefault(lab, hs)
    handles = [hs[0] if len(hs) == 1 else tuple(hs) for hs in legend.values()]
    leg = fig.legend(handles, list(legend), loc="lower center",
                     ncol=max(1, len(legend) if ncol is None else ncol), frameon=False,
                     fontsize=fontsize, handler_map={tuple: HandlerTuple(ndivide=None)})
    renderer = fig.canvas.get_renderer()
    box = leg.get_window_extent(renderer)
    width = box.width / fig.dpi  # inches
    if width > 0.98 * fig.get_figwidth():
        fig.set_size_inches(width / 0.98, fig.get_figheight())
    if bottom is None:
        bottom = min(0.5, (leg.get_window_extent(renderer).height / fig.dpi + 0.1)
                     / fig.get_figheight())
    fig.tight_layout(rect=(0, bottom, 1, 1))


def colors(methods: Iterable[str]) -> dict[str, str]:
    """One colour per method (``C0``, ``C1``, ... in :func:`rt.deep.records.method_key`
    order), the same in every figure of one set of methods."""
    return {m: f"C{i % 10}" for i, m in enumerate(sorted(set(methods), key=method_key))}


def _recip(v):
    with np.errstate(divide="ignore"):
        return 1.0 / np.asarray(v, dtype=float)


def gamma_position(gammas: Sequence[float] | np.ndarray) -> np.ndarray:
    """Where :func:`plot_return_vs_gamma` draws each gamma: at ``1 - gamma`` (on a log axis,
    reversed); gamma = 1 (no finite 1 - gamma) at a quarter of the smallest positive
    ``1 - gamma`` (its tick says 1, its effective horizon inf)."""
    g = np.asarray(gammas, dtype=float)
    gaps = 1.0 - g
    positive = gaps[gaps > 0]
    one = (positive.min() if positive.size else 4e-3) / 4
    return np.where(gaps > 0, gaps, one)


def plot_return_vs_gamma(cells: Sequence[Cell], color: dict[str, str] | None = None,
                         reference: tuple[str, float] | None = None):
    """The paper's Hopper figure with the last policy as the headline: final score against
    gamma, one panel per env that has at least 2 gammas, or 1 and the ``reference`` cell
    (None if none has).

    Per method (one colour, ``color`` or :func:`colors`): the mean over seeds of the last
    policy's score (solid) and its 95% percentile-bootstrap CI (band;
    :func:`rt.deep.stats.mean_ci`), one legend entry ``"<method>"`` (the y label says what
    line and band are); the mean of the best checkpoint's (dashed, ``"<method>: best
    checkpoint (optimistic), mean"``). A method
    measured at one gamma only is a point with a bar. The x axis is :math:`1-\\gamma` on a
    log scale, reversed, ticks labelled with gamma (the plotted x data are
    :func:`gamma_position`: ``1 - gamma``, and gamma = 1 just right of the largest gamma
    below 1), so that 0.9, 0.99, 0.999 are evenly spaced and 0.3 ... 0.7 nearly so. The top
    axis shows :math:`T_{\\mathrm{eff}} = 1/(1-\\gamma)`. One legend for all panels, below
    them (:func:`figure_legend`), a column per method.

    ``reference`` ``(method, gamma)``, e.g. ``("td3", 0.9999)``: that cell of each env is
    not a point of the gamma axis but a horizontal line across the panel at its last-policy
    mean, with its 95% CI as a band (``"td3 at gamma 0.9999 (reference)"``): what the long
    horizon earns, against which the short-horizon methods are read (Swimmer). With its
    reference cell, an env whose other cells are at one gamma gets a panel too (points with
    bars against the line: the question there is how far each method is from the line, not
    a trend in gamma); without one, such an env gets no panel.
    """
    cells = [c for c in cells if c.n]
    refs: dict[str, Cell] = {}
    if reference is not None:
        refs = {c.env: c for c in cells if (c.method, c.gamma) == reference}
        cells = [c for c in cells if (c.method, c.gamma) != reference]
    envs = sorted(e for e in {c.env for c in cells}
                  if len({c.gamma for c in cells if c.env == e}) >= 2 or e in refs)
    if not envs:
        return None
    plt = _plt()
    cells = [c for c in cells if c.env in envs]
    methods = {c.method for c in cells}
    color = color or colors(methods)
    fig, axes = plt.subplots(1, len(envs), figsize=(6.4 * len(envs), 5.0), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        here = [c for c in cells if c.env == env]
        gammas = np.array(sorted({c.gamma for c in here}))
        where = dict(zip(gammas.tolist(), gamma_position(gammas).tolist(), strict=True))
        for m in sorted({c.method for c in here}, key=method_key):
            cs = sorted((c for c in here if c.method == m), key=lambda c: c.gamma)
            x = np.array([where[c.gamma] for c in cs])
            ax.plot(x, [c.mean for c in cs], "-o", color=color[m], lw=2, ms=4, label=m)
            lo, hi = np.array([c.mean_lo for c in cs]), np.array([c.mean_hi for c in cs])
            ax.fill_between(x, lo, hi, color=color[m], alpha=0.15, lw=0, label=m)
            if x.size == 1:  # a band of one point is invisible: a bar instead
                ax.vlines(x, lo, hi, color=color[m], alpha=0.4, lw=6)
            ax.plot(x, [c.best_mean for c in cs], "--x", color=color[m], lw=1.1, ms=5,
                    alpha=0.8, label=f"{m}: best checkpoint (optimistic), mean")
        if env in refs:
            r = refs[env]
            what = f"{r.method} at γ = {_g(r.gamma)} (reference, {r.n} seeds)"
            ax.axhline(r.mean, color="0.2", ls="-.", lw=1.5, label=what)
            ax.axhspan(r.mean_lo, r.mean_hi, color="0.5", alpha=0.15, lw=0, label=what)
        ax.set_xscale("log")
        xt = [where[g] for g in gammas]
        ax.set_xticks(xt, [_g(g) for g in gammas])
        ax.minorticks_off()
        ax.set_xlim(max(xt) * 1.25, min(xt) / 1.25)  # reversed: gamma increases to the right
        ax.set_xlabel(r"$\gamma$ (log scale of $1-\gamma$)")
        top = ax.secondary_xaxis("top", functions=(_recip, _recip))
        top.set_xticks([1.0 / x for x in xt],
                       [f"{float(t_eff(g)):.4g}" if g < 1 else r"$\infty$" for g in gammas])
        top.minorticks_off()
        top.set_xlabel(r"$T_{\mathrm{eff}} = 1/(1-\gamma)$")
        ax.set_ylabel("last policy's return: mean over seeds\n(band: 95% bootstrap CI of the "
                      "mean)")
        ax.set_title(env)
        ax.grid(alpha=0.3)
    # below the panels, a column per method (last, best) up to 4: never over the data
    figure_legend(fig, axes, ncol=min(4, max(1, len(methods))), fontsize=8)
    return fig


def curve_label(method: str, n: np.ndarray | Sequence[int], seeds: int) -> str:
    """The legend entry of an IQM curve over ``seeds`` runs, ``n`` of them at each step:
    ``"rt: IQM, 95% bootstrap CI over 10 seeds"`` (``"over up to 10 seeds"`` where some
    stopped early; ``"rt: 1 seed (no CI)"``)."""
    if seeds < 2:
        return f"{method}: 1 seed (no CI)"
    up_to = "up to " if len(n) and int(np.min(n)) < seeds else ""
    return f"{method}: IQM, 95% bootstrap CI over {up_to}{seeds} seeds"


def _panel_title(r: RunRecord) -> str:
    return (rf"{r.env}, $\gamma$ = {_g(r.gamma)} ($T_{{\mathrm{{eff}}}}$ = "
            f"{float(t_eff(r.gamma)):.1f})")


def plot_learning_curves(records: Sequence[RunRecord], reps: int = 2_000, seed: int = 0, *,
                         metrics: Sequence[tuple[str, str]] = (RETURN,),
                         panel: Callable[[RunRecord], str] | None = None,
                         method: Callable[[RunRecord], str] | None = None,
                         color: dict[str, str] | None = None):
    """IQM learning curves: each metric against env steps, one colour per method.

    Per method and panel, the IQM over the seeds at each evaluation step and its 95%
    percentile-bootstrap CI (band) (:func:`rt.deep.stats.curve`: at each step the seeds
    that reached it; unfinished runs enter with their evaluations so far), one legend entry
    (:func:`curve_label`) below the panels.

    Parameters
    ----------
    records : the runs; those without evaluations are left out.
    reps, seed : bootstrap resamples per step and the seed of the bootstrap.
    metrics : (``evals.csv`` column, y label) per panel column; e.g. ``episode_length``.
    panel : a record's panel title; default one panel per (env, gamma),
        ``"<env>, γ = <gamma> (T_eff = ...)"``. Panels are ordered by their runs' (env,
        gamma), then title.
    method : a record's method label (default :attr:`RunRecord.method`).
    color : method -> colour (default :func:`colors` of the methods).

    Returns
    -------
    matplotlib.figure.Figure
        A panel per (panel, metric): metrics across, panels down (one metric: up to 4
        panels a row).

    Raises
    ------
    ValueError
        if no record has evaluations.
    """
    from matplotlib.ticker import EngFormatter

    panel = panel or _panel_title
    method = method or (lambda r: r.method)
    rs = [r for r in records if len(r.evals)]
    if not rs:
        raise ValueError("no run has evaluations (evals.csv): no learning curves to draw")
    groups: dict[str, dict[str, list[RunRecord]]] = defaultdict(lambda: defaultdict(list))
    order: dict[str, tuple] = {}
    for r in rs:
        title = panel(r)
        groups[title][method(r)].append(r)
        key = (r.env, -1.0 if math.isnan(r.gamma) else r.gamma)
        order[title] = min(order.get(title, key), key)
    titles = sorted(groups, key=lambda t: (order[t], t))
    color = color or colors({method(r) for r in rs})
    plt = _plt()
    if len(metrics) > 1:
        ncols, nrows = len(metrics), len(titles)
    else:
        ncols = min(4, len(titles))
        nrows = math.ceil(len(titles) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.8 * ncols, 3.7 * nrows), squeeze=False)
    slots = [(t, k) for t in titles for k in metrics]
    for ax in axes.flat[len(slots):]:
        ax.set_visible(False)
    for ax, (title, (key, ylabel)) in zip(axes.flat, slots, strict=False):
        for m in sorted(groups[title], key=method_key):
            series = [s for s in (r.series(key) for r in groups[title][m]) if s[0].size]
            steps, point, lo, hi, n = curve(series, "iqm", reps, seed)
            if not steps.size:
                continue
            label = curve_label(m, n, len(series))
            ax.plot(steps, point, color=color[m], lw=1.8, label=label)
            if len(series) > 1:
                ax.fill_between(steps, lo, hi, color=color[m], alpha=0.15, lw=0, label=label)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("environment steps")
        # 20k, 1M: long step numbers would run into each other on a small panel
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    entries = len({lab for ax in axes.flat for lab in ax.get_legend_handles_labels()[1]})
    figure_legend(fig, axes, ncol=min(entries, 2 if ncols == 1 else 3 if ncols < 3 else 4),
                  fontsize=8)
    return fig


def normalization(env: str) -> tuple[float, float, str] | None:
    """How :func:`plot_performance_profiles` normalizes ``env``'s returns: ``(low, high,
    description)`` for min-max normalization ``(x - low) / (high - low)``, None for raw
    returns. The continuous puddles (:data:`rt.deep.envs.PUDDLE_TOTALS`): between
    puddle-staying (0) and the optimum (1), exact totals of the env (below 0: worse than
    staying in the puddle, e.g. the trap). Other envs have no known bounds: raw returns."""
    from rt.deep.envs import PUDDLE_TOTALS

    totals = PUDDLE_TOTALS.get(env)
    if totals is None:
        return None
    low, high = totals["puddle"], totals["optimal"]
    return low, high, f"0: puddle-staying ({low:g}), 1: the optimum ({high:g})"


def plot_performance_profiles(cells: Sequence[Cell], reps: int = 2_000, seed: int = 0,
                              color: dict[str, str] | None = None):
    """Performance profiles of the last policies, one panel per (env, gamma).

    Per method, the fraction of its runs whose last-policy score is above each threshold
    tau and its pointwise 95% percentile-bootstrap CI over runs
    (:func:`rt.deep.stats.performance_profile`), drawn by
    :func:`rliable.plot_utils.plot_performance_profiles`; one legend entry
    ``"<method>: <n> runs, 95% bootstrap CI"``. Scores are normalized where the env has
    known bounds (:func:`normalization`: the testbeds, 0 = puddle-staying, 1 = the
    optimum), else raw returns; the x label says which. Thresholds: 201 from just below
    the panel's lowest score to just above its highest (normalized panels: the same
    thresholds for all, spanning every normalized score, 0 and 1). ``color``: method -> colour
    (default :func:`colors`). Returns the Figure.
    """
    from rliable import plot_utils

    plt = _plt()
    cells = [c for c in cells if c.n]
    panels = sorted({(c.env, c.gamma) for c in cells})
    color = color or colors({c.method for c in cells})
    ncols = min(3, max(1, len(panels)))
    nrows = max(1, math.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.0 * ncols, 3.9 * nrows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    def scaled(c: Cell) -> np.ndarray:
        n = normalization(c.env)
        x = np.asarray(c.scores, float)
        return x if n is None else (x - n[0]) / (n[1] - n[0])

    # the normalized panels share their thresholds (so that they compare at a glance)
    shared = [scaled(c) for c in cells if normalization(c.env)]
    shared_x = np.concatenate([[0.0, 1.0], *shared]) if shared else None
    for ax, (env, gamma) in zip(axes.flat, panels, strict=False):
        here = sorted((c for c in cells if (c.env, c.gamma) == (env, gamma)),
                      key=lambda c: method_key(c.method))
        norm = normalization(env)
        scores = {c.method: scaled(c) for c in here}
        allx = np.concatenate(list(scores.values())) if norm is None else shared_x
        pad = 0.05 * max(float(np.ptp(allx)), 1.0 if norm is None else 0.2,
                         abs(float(allx.max())) * 0.01 if norm is None else 0.0)
        taus = np.linspace(allx.min() - pad, allx.max() + pad, 201)
        profiles, cis, colours = {}, {}, {}
        for c in here:
            label = f"{c.method}: {c.n} run{'s' if c.n > 1 else ''}" + (
                ", 95% bootstrap CI" if c.n > 1 else "")
            p, lo, hi = performance_profile(scores[c.method], taus, reps, seed)
            profiles[label], colours[label] = p, color[c.method]
            if c.n > 1:
                cis[label] = (lo, hi)
        before = len(ax.collections)
        plot_utils.plot_performance_profiles(
            profiles, taus, performance_profile_cis=cis, ax=ax, colors=colours, alpha=0.12,
            xlabel=(f"normalized return τ ({norm[2]})" if norm else "return τ (raw)"),
            ylabel="fraction of runs above τ", labelsize="small", ticklabelsize="small")
        for coll, label in zip(ax.collections[before:], list(cis), strict=True):
            coll.set_label(label)  # the band of each curve, one legend entry with it
        ax.set_title(rf"{env}, $\gamma$ = {_g(gamma)} (last policy)", fontsize=10)
    entries = len({lab for ax in axes.flat for lab in ax.get_legend_handles_labels()[1]})
    figure_legend(fig, axes, ncol=min(max(1, entries), 4), fontsize=8)
    return fig


def save(fig: Any, path: str | Path, command: str = "", fmt: str = "", dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (format ``fmt``, default the suffix's) with ``regenerate
    with: <command>`` in its metadata (PNG text chunk, PDF subject, SVG description), close
    it, return the path."""
    plt = _plt()
    path = Path(path)
    fmt = fmt or path.suffix.lstrip(".") or "png"
    if fmt not in FORMATS:
        raise ValueError(f"format={fmt!r}, expected one of {', '.join(FORMATS)}")
    key = {"png": "Description", "pdf": "Subject", "svg": "Description"}[fmt]
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format=fmt, dpi=dpi,
                metadata={key: f"regenerate with: {command}"} if command else None)
    plt.close(fig)
    return path
