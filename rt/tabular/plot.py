"""Plots of surrogate rewards and of the total reward against gamma (paper, Sec. 3 figure and
the Sec. 5.1 puddle figure).  matplotlib only; nothing needs a display (the
figure writer :mod:`rt.tabular.figures` selects the ``Agg`` backend; notebooks keep theirs).

Every plotting function takes ``ax=None`` (a new figure is made when omitted) and returns the
Axes (or the Figure for multi-panel plots); the arrays drawn stay inspectable on the returned
artists (``ax.images[0].get_array()``, quiver ``U``/``V``), which the tests use.

Heatmaps (:func:`plot_surrogate_heatmap`)
-----------------------------------------
A time-dependent surrogate ``r~`` (T + 1, S) (row ``T`` the terminal reward) is shown at the
**minimal reaching time** of every cell, ``r~(s, d(s, s_0))`` with ``d`` the Manhattan
distance from the start (clipped to ``T``), as in the paper's puddle figure.  Cells follow
:class:`rt.tabular.worlds.GridSpec`: image ``[y, x]`` drawn with ``origin="lower"``, so
``y = 0`` is the bottom row and "up" points up.  Colours: a diverging map centred at 0
(:func:`reward_norm`, a :class:`~matplotlib.colors.CenteredNorm`), red negative, blue
positive; the colour bar spans the data.

Arrows (:func:`myopic_actions`): "the gradient of the reward", i.e. the policy of a myopic
agent.  At time ``t = d(s)`` the arrow points to the move whose expected next cell has the
largest surrogate reward one step later, ``argmax_a sum_s' P(s' | s, a) r~(s', t + 1)`` (a
move into a wall keeps the agent in ``s``; ties go to the smallest action index, as in
:func:`rt.tabular.solve.greedy`).  This is the gamma -> 0+ limit of the r~-optimal policy; for
the Theorem 1 state-only surrogate at gamma = 0, ``r~_t = v*_t`` and the arrows are a
total-optimal policy.  Optionally a second set of arrows shows a given policy (e.g. the
gamma-optimal policy for ``r~``, :func:`rt.tabular.surrogate.gamma_optimal_policy`) at the
same time index.
Goal (terminal) cells have no arrows.

Total reward against gamma (:func:`total_reward_curve`, :func:`plot_total_reward_vs_gamma`)
-------------------------------------------------------------------------------------------
``v_1^{pi_gamma}`` (from ``mu``) by exact backward induction on a gamma grid, merged with the
exact breakpoints of :func:`rt.tabular.critical.critical_discount` and points just either side
of them, so the steps are drawn where they are.  ``gamma_crit`` is a dashed vertical line.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import CenteredNorm, SymLogNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from rt.tabular.mdp import MDP, check_gamma
from rt.tabular.solve import backward_induction, greedy, policy_value
from rt.tabular.worlds import GRID_MOVES, GridSpec

#: Diverging colour map for rewards (red negative, white 0, blue positive).
REWARD_CMAP = "RdBu"
#: Offset either side of every breakpoint at which the total reward is also evaluated.
BREAKPOINT_EPS = 1e-9


# ----------------------------------------------------------------------------- helpers
def _new_ax(ax: Axes | None, figsize: tuple[float, float] = (5.0, 4.2)) -> Axes:
    if ax is None:
        _, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax


def reward_norm(values: np.ndarray) -> CenteredNorm:
    """Diverging colour norm centred at 0 whose half range covers ``values`` (any shape).

    All-zero data gets a half range of 1 (matplotlib needs a positive one).
    """
    v = np.asarray(values, dtype=float)
    finite = v[np.isfinite(v)]
    half = float(np.abs(finite).max()) if finite.size else 0.0
    return CenteredNorm(vcenter=0.0, halfrange=half if half > 0 else 1.0)


def symlog_reward_norm(values: np.ndarray, linthresh: float = 1.0) -> SymLogNorm:
    """Diverging symmetric-log norm centred at 0 (linear within ``+-linthresh``), for learned
    rewards ``r~ = u / gamma^t`` whose magnitudes span many decades."""
    v = np.asarray(values, dtype=float)
    finite = v[np.isfinite(v)]
    half = float(np.abs(finite).max()) if finite.size else 0.0
    half = max(half, 2.0 * linthresh)
    return SymLogNorm(linthresh=linthresh, vmin=-half, vmax=half, base=10)


def full_reward(
    r_tilde: np.ndarray, T: int, S: int, r_tilde_T: np.ndarray | None = None
) -> np.ndarray:
    """A time-state reward as (T + 1, S): ``r_tilde`` (T + 1, S), or (T, S) plus ``r_tilde_T``
    (S,) (the form of :func:`rt.tabular.surrogate.kappa_pi_reward` with ``form="state"``)."""
    r = np.asarray(r_tilde, dtype=float)
    if r.shape == (T + 1, S):
        if r_tilde_T is not None:
            raise ValueError("r_tilde has T + 1 rows and r_tilde_T is given: pass one of them")
        return r
    if r.shape == (T, S):
        if r_tilde_T is None:
            raise ValueError(f"r_tilde has shape {r.shape} = (T, S), expected r_tilde_T (S,) too")
        rT = np.asarray(r_tilde_T, dtype=float)
        if rT.shape != (S,):
            raise ValueError(f"r_tilde_T has shape {rT.shape}, expected (S,) = {(S,)}")
        return np.vstack([r, rT[None]])
    raise ValueError(
        f"r_tilde has shape {r.shape}, expected (T + 1, S) = {(T + 1, S)} or (T, S) = {(T, S)}"
    )


def reaching_time(grid: GridSpec, T: int) -> np.ndarray:
    """(S,) int, the minimal reaching time ``d(s, s_0)`` (Manhattan) clipped to ``T``."""
    return np.minimum(grid.distance_from_start(), T)


def at_reaching_time(grid: GridSpec, r_full: np.ndarray) -> np.ndarray:
    """(S,) ``r~(s, d(s, s_0))`` from a (T + 1, S) reward."""
    t = reaching_time(grid, r_full.shape[0] - 1)
    return r_full[t, np.arange(grid.S)]


def myopic_actions(mdp: MDP, r_full: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(S,) the myopic move of every state at its own time ``t[s]`` (module docstring).

    ``argmax_a sum_s' P(s' | s, a) r~(s', t[s] + 1)``, smallest index among ties; ``t`` is
    clipped to ``T - 1``.  ``r_full``: (T + 1, S).
    """
    T, S = mdp.T, mdp.S
    if r_full.shape != (T + 1, S):
        raise ValueError(f"r_full has shape {r_full.shape}, expected (T + 1, S) = {(T + 1, S)}")
    tt = np.minimum(np.asarray(t, dtype=np.int64), T - 1)
    nxt = mdp.expect(r_full[1:].T)  # (S, A, T): expected r~ at t + 1 after (s, a) at t
    q = nxt[np.arange(S), :, tt]  # (S, A)
    return greedy(q)


def grid_arrows(grid: GridSpec, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(U, V) (S,) each: the move ``GRID_MOVES[a]`` of every state, 0 on goal cells."""
    a = np.asarray(actions, dtype=np.int64)
    if a.shape != (grid.S,):
        raise ValueError(f"actions has shape {a.shape}, expected (S,) = {(grid.S,)}")
    moves = GRID_MOVES[a].astype(float)
    moves[grid.goal_mask] = 0.0
    return moves[:, 0], moves[:, 1]


def _mark_grid(ax: Axes, grid: GridSpec) -> list:
    """Draw goal (hatched), puddle (dotted outline) and start (circle); return legend handles."""
    for x, y in grid.goal:
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, fill=False, hatch="//",
                               edgecolor="0.25", linewidth=0))
    for x, y in grid.puddle:
        ax.add_patch(Rectangle((x - 0.48, y - 0.48), 0.96, 0.96, fill=False,
                               edgecolor="k", linestyle=":", linewidth=1.2))
    sx, sy = grid.start
    ax.plot([sx], [sy], marker="o", markersize=11, markerfacecolor="none",
            markeredgecolor="k", markeredgewidth=1.6, linestyle="none")
    return [
        Patch(facecolor="none", edgecolor="0.25", hatch="//", label="goal"),
        Patch(facecolor="none", edgecolor="k", linestyle=":", label="puddle"),
        Line2D([], [], marker="o", markerfacecolor="none", markeredgecolor="k",
               linestyle="none", label="start"),
    ]


# ----------------------------------------------------------------------------- heatmaps
def plot_surrogate_heatmap(
    grid: GridSpec,
    mdp: MDP,
    r_tilde: np.ndarray,
    *,
    r_tilde_T: np.ndarray | None = None,
    gamma: float | None = None,
    policy: np.ndarray | None = None,
    ax: Axes | None = None,
    title: str | None = None,
    colorbar: bool = True,
    legend: bool = True,
    annotate: bool = False,
    hide: np.ndarray | None = None,
    scale: str = "linear",
) -> Axes:
    """Heatmap of ``r~(s, d(s, s_0))`` on ``grid`` with the myopic agent's arrows.

    Parameters
    ----------
    grid : the geometry of ``mdp`` (``mdp.S == grid.S``, actions :data:`GRID_MOVES`).
    mdp : the grid world (its dynamics give the arrows).
    r_tilde : (T + 1, S), or (T, S) with ``r_tilde_T`` (S,): a time-state surrogate reward.
    gamma : the discount the surrogate was built for (shown in the title).
    policy : optional (T, S) policy drawn as a second set of arrows at ``t = d(s)`` (e.g.
        :func:`rt.tabular.surrogate.gamma_optimal_policy`).
    ax, title, colorbar, legend : figure options; ``annotate`` writes the value in each cell.
    hide : optional (T + 1, S) bool, entries not to colour (e.g. ``(t, s)`` never visited by
        the data a learned r~ was fitted on); shown grey (masked in the image).
    scale : ``"linear"`` (:func:`reward_norm`, used by every figure) or ``"symlog"``
        (:func:`symlog_reward_norm`); both diverging and centred at 0.  The figures no longer
        use symlog (unreadable over ten decades): they show bounded quantities on a linear
        scale and state the range of r~ in the title instead.

    Returns
    -------
    The Axes: ``ax.images[0]`` holds the (height, width) image, ``ax.collections`` the
    quivers (``gid`` ``"myopic"`` and ``"policy"``).
    """
    if mdp.S != grid.S or mdp.A != len(GRID_MOVES):
        raise ValueError(
            f"mdp has S = {mdp.S}, A = {mdp.A}; expected S = {grid.S} cells and "
            f"A = {len(GRID_MOVES)} grid moves"
        )
    r_full = full_reward(r_tilde, mdp.T, mdp.S, r_tilde_T)
    ax = _new_ax(ax)
    t = reaching_time(grid, mdp.T)
    img_vals = at_reaching_time(grid, r_full)
    image = np.ma.masked_array(grid.to_grid(img_vals))
    if hide is not None:
        h = np.asarray(hide, dtype=bool)
        if h.shape != r_full.shape:
            raise ValueError(f"hide has shape {h.shape}, expected (T + 1, S) = {r_full.shape}")
        image[grid.to_grid(h[t, np.arange(grid.S)])] = np.ma.masked
    shown = image.compressed() if image.count() else np.zeros(1)
    if scale == "linear":
        norm = reward_norm(shown)
    elif scale == "symlog":
        norm = symlog_reward_norm(shown)
    else:
        raise ValueError(f"scale = {scale!r}, expected 'linear' or 'symlog'")
    cmap = plt.get_cmap(REWARD_CMAP).with_extremes(bad="0.75")
    im = ax.imshow(image, origin="lower", cmap=cmap, norm=norm, interpolation="nearest")
    if annotate:
        xs, ys = grid.coords()
        for x, y, v in zip(xs, ys, img_vals, strict=True):
            ax.text(x, y - 0.3, f"{v:.2g}", ha="center", va="center", fontsize=6, color="0.15")
    handles = _mark_grid(ax, grid)
    xs, ys = grid.coords()
    live = ~grid.goal_mask
    U, V = grid_arrows(grid, myopic_actions(mdp, r_full, t))
    q = ax.quiver(xs[live], ys[live], U[live], V[live], angles="xy", scale_units="xy",
                  scale=1.5, pivot="middle", color="k", width=0.007,
                  headwidth=3.5, headlength=3.5, headaxislength=3.0)
    q.set_gid("myopic")
    handles.append(Line2D([], [], color="k", marker=r"$\rightarrow$", markersize=12,
                          linestyle="none", label=r"myopic (gradient of $\tilde r$)"))
    if policy is not None:
        pol = np.asarray(policy)
        if pol.shape != (mdp.T, mdp.S):
            raise ValueError(f"policy has shape {pol.shape}, expected (T, S) = {(mdp.T, mdp.S)}")
        a = pol[np.minimum(t, mdp.T - 1), np.arange(mdp.S)]
        Up, Vp = grid_arrows(grid, a)
        qp = ax.quiver(xs[live], ys[live], Up[live], Vp[live], angles="xy", scale_units="xy",
                       scale=2.6, pivot="middle", color="gold", width=0.005,
                       headwidth=3.5, headlength=3.5, headaxislength=3.0,
                       edgecolor="k", linewidth=0.4)
        qp.set_gid("policy")
        lbl = r"$\gamma$-optimal" if gamma is None else rf"$\gamma$-optimal ($\gamma$ = {gamma:g})"
        handles.append(Line2D([], [], color="gold", marker=r"$\rightarrow$", markersize=12,
                              linestyle="none", label=lbl))
    ax.set_xlim(-0.5, grid.width - 0.5)
    ax.set_ylim(-0.5, grid.height - 0.5)
    ax.set_xticks(range(grid.width))
    ax.set_yticks(range(grid.height))
    ax.set_xlabel("x (column)")
    ax.set_ylabel("y (row, 0 = bottom)")
    if title is None:
        title = r"$\tilde r(s, d(s, s_0))$" + ("" if gamma is None else rf", $\gamma$ = {gamma:g}")
    ax.set_title(title)
    if colorbar:
        cb = ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
        lo, hi = float(shown.min()), float(shown.max())
        cb.ax.set_ylim(lo, hi if hi > lo else lo + 1e-12)
        cb.set_label(r"surrogate reward $\tilde r$")
    if hide is not None and np.ma.count_masked(image):
        handles.append(Patch(facecolor="0.75", label="not visited (not learned)"))
    if legend:
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2,
                  fontsize=7, frameon=False)
    ax._rt_legend_handles = handles  # reused by plot_surrogate_panels for one shared legend
    return ax


def plot_surrogate_panels(
    grid: GridSpec,
    mdp: MDP,
    panels: Sequence[tuple[float, np.ndarray]],
    *,
    policies: Sequence[np.ndarray | None] | None = None,
    suptitle: str | None = None,
    titles: Sequence[str] | None = None,
    hide: Sequence[np.ndarray | None] | None = None,
    scale: str = "linear",
) -> Figure:
    """One :func:`plot_surrogate_heatmap` per ``(gamma, r_tilde (T + 1, S))`` side by side
    (the paper's three-panel puddle figure); ``policies``, ``titles`` and ``hide`` are per
    panel, ``scale`` as in :func:`plot_surrogate_heatmap`."""
    n = len(panels)
    if n == 0:
        raise ValueError("panels is empty, expected at least one (gamma, r_tilde)")
    fig, axes = plt.subplots(1, n, figsize=(4.4 * n, 4.6), layout="constrained", squeeze=False)
    handles: list = []
    for k, (g, r) in enumerate(panels):
        ax = plot_surrogate_heatmap(
            grid, mdp, r, gamma=g, ax=axes[0, k], legend=False,
            policy=None if policies is None else policies[k],
            title=None if titles is None else titles[k],
            hide=None if hide is None else hide[k], scale=scale,
        )
        if len(ax._rt_legend_handles) > len(handles):
            handles = ax._rt_legend_handles
    for h in handles:  # one legend entry for the per-panel gamma-optimal arrows
        if h.get_label().startswith(r"$\gamma$-optimal"):
            h.set_label(r"$\gamma$-optimal policy (panel's $\gamma$)")
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8,
               frameon=False)
    if suptitle:
        fig.suptitle(suptitle)
    return fig


# ----------------------------------------------------------------------------- vs gamma
def total_reward_curve(
    mdp: MDP,
    gammas: np.ndarray,
    *,
    breakpoints: np.ndarray | None = None,
    planner: Callable[[float], MDP] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``v_1^{pi_gamma}`` from ``mu`` on ``gammas`` merged with ``breakpoints`` (+- 1e-9).

    Parameters
    ----------
    mdp : the true MDP (its total reward is measured).
    gammas : (G,) discounts in [0, 1].
    breakpoints : exact breakpoints (e.g. ``critical_discount(mdp).breakpoints``).
    planner : ``gamma -> MDP`` with the reward the agent plans with (a surrogate r~ for
        "with tweaking"); default ``mdp`` itself.

    Returns
    -------
    (gammas (G',), totals (G',)), sorted, with the greedy tie rule of backward induction.
    """
    g = np.asarray(gammas, dtype=float).ravel()
    for x in g:
        check_gamma(x, "gammas[...]")
    if breakpoints is not None:
        b = np.asarray(breakpoints, dtype=float).ravel()
        g = np.concatenate([g, b, b - BREAKPOINT_EPS, b + BREAKPOINT_EPS])
    g = np.unique(np.clip(g, 0.0, 1.0))
    totals = np.empty(g.size)
    for k, x in enumerate(g):
        plan = mdp if planner is None else planner(float(x))
        totals[k] = policy_value(mdp, backward_induction(plan, float(x)).policy, 1.0)
    return g, totals


def plot_total_reward_vs_gamma(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    gamma_crit: float | None = None,
    v_star: float | None = None,
    ax: Axes | None = None,
    title: str | None = None,
) -> Axes:
    """Lines ``label -> (gammas, totals)`` of ``v_1^{pi_gamma}`` against gamma.

    ``gamma_crit`` is drawn as a dashed vertical line (``gid="gamma_crit"``) and ``v_star``
    (the optimal total) as a dotted horizontal one (``gid="v_star"``).
    """
    ax = _new_ax(ax, (6.0, 4.0))
    styles = ["-", "--", "-.", ":"]
    for k, (label, (g, v)) in enumerate(curves.items()):
        ax.plot(g, v, linestyle=styles[k % len(styles)], linewidth=2.0 - 0.3 * k, label=label)
    if v_star is not None:
        ax.axhline(v_star, color="0.4", linestyle=":", linewidth=1, gid="v_star",
                   label=rf"optimal total $v_1^*$ = {v_star:g}")
    if gamma_crit is not None:
        ax.axvline(gamma_crit, color="tab:red", linestyle="--", linewidth=1, gid="gamma_crit",
                   label=rf"$\gamma_{{crit}}$ = {gamma_crit:.4g}")
    ax.set_xlim(0, 1)
    ax.set_xlabel(r"discount $\gamma$ of the planning agent")
    ax.set_ylabel(r"total reward $v_1^{\pi_\gamma}$")
    ax.set_title(title or r"total reward of the $\gamma$-optimal policy")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return ax


# ----------------------------------------------------------------------------- chain
def plot_chain_surrogate(
    r_tilde: np.ndarray,
    *,
    r_tilde_T: np.ndarray | None = None,
    gamma: float | None = None,
    ax: Axes | None = None,
    title: str | None = None,
    colorbar: bool = True,
) -> Axes:
    """Image of a chain surrogate ``r~(s, t)``: x = state ``S_1..S_N``, y = time (0 at the
    bottom).  ``r_tilde``: (T + 1, S), or (T, S) with ``r_tilde_T``; diverging colours at 0."""
    r = np.asarray(r_tilde, dtype=float)
    if r.ndim != 2:
        raise ValueError(f"r_tilde has shape {r.shape}, expected (T + 1, S) or (T, S)")
    if r_tilde_T is not None:
        r = full_reward(r, r.shape[0], r.shape[1], r_tilde_T)
    ax = _new_ax(ax, (4.6, 4.2))
    im = ax.imshow(r, origin="lower", cmap=REWARD_CMAP, norm=reward_norm(r), aspect="auto",
                   interpolation="nearest")
    S = r.shape[1]
    step = max(1, S // 10)
    ax.set_xticks(range(0, S, step), [f"S{i + 1}" for i in range(0, S, step)])
    ax.set_xlabel("state")
    ax.set_ylabel("time t")
    ax.set_title(title or (r"chain $\tilde r(s, t)$"
                           + ("" if gamma is None else rf", $\gamma$ = {gamma:g}")))
    if colorbar:
        cb = ax.figure.colorbar(im, ax=ax)
        cb.ax.set_ylim(float(r.min()), float(r.max()) + 1e-12)
        cb.set_label(r"surrogate reward $\tilde r$")
    return ax


# ----------------------------------------------------------------------------- generic curves
def plot_curves(
    x: np.ndarray,
    curves: Mapping[str, np.ndarray],
    *,
    xlabel: str,
    ylabel: str,
    title: str,
    logx: bool = False,
    logy: bool = False,
    markers: Mapping[str, str] | None = None,
    vline: tuple[float, str] | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Several ``label -> y (len(x),)`` lines against ``x`` (margins, bounds, errors).

    ``markers`` maps a label to a marker drawn without a line (measured points); ``vline`` is
    ``(x, label)`` for a dashed vertical reference line (``gid="vline"``).
    """
    ax = _new_ax(ax, (6.0, 4.0))
    xv = np.asarray(x, dtype=float)
    for label, y in curves.items():
        y = np.asarray(y, dtype=float)
        if y.shape != xv.shape:
            raise ValueError(f"curve {label!r} has shape {y.shape}, expected {xv.shape} like x")
        mk = None if markers is None else markers.get(label)
        if mk:
            ax.plot(xv, y, marker=mk, linestyle="none", label=label)
        else:
            ax.plot(xv, y, label=label)
    if vline is not None:
        ax.axvline(vline[0], color="tab:red", linestyle="--", linewidth=1, gid="vline",
                   label=vline[1])
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return ax
