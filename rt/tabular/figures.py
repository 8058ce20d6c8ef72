"""Every tabular figure of the paper (Sec. 3 figure, Sec. 3.1-3.2, Sec. 5.1) as data and as
PNG, PDF or SVG (``rt tabular figures --format``).

The ``*_data`` / ``*_panels`` functions compute what the figures show (the notebooks in
``notebooks/`` call them and assert the numbers); :func:`write_figures` draws them with
:mod:`rt.tabular.plot` and writes one PNG per figure (``rt tabular figures --out DIR``).

Files written by :func:`write_figures` (see :data:`FIGURES`):

* ``puddle_kappa_pi_surrogate.png``: Theorem 1's state-only r~ at gamma = 1, 0.5 (< gamma_crit)
  and 0, at the minimal reaching time, with the myopic arrows (the paper's puddle figure).
* ``puddle_maxmargin_surrogate.png``: one offline max-margin LP in the theorem2
  parametrization (u = gamma^t r~, |u| <= 1, unvisited (t, s) fixed at u = -1) on
  trajectories of a uniform random policy; u is drawn (linear colours) and the range of
  r~ = u / gamma^t is given in the titles.
* ``puddle_tweak_surrogate.png``: the paper's puddle figure from learned rewards: top row
  Theorem 1's constructed r~ at gamma = 1, 0.5, 0; bottom row the **stationary** r~(s)
  learned by Algorithm 1 (:mod:`rt.tabular.tweak`, ``param="stationary"``, max-margin LP,
  no early stop) at the same gammas.
* ``puddle_total_reward_vs_gamma.png``: v_1^{pi_gamma} without tweaking (exact), with the
  Theorem 1 r~ (exact) and with Algorithm 1's stationary r~ (one seed per gamma),
  gamma_crit marked.
* ``four_state_total_reward_vs_gamma.png``: the Sec. 3 4-state MDP, gamma_crit = 1/3.
* ``chain_surrogate.png``: Theorem 1's r~(s, t) on the chain at gamma = 1, 0.5, 0, and the
  sparse alternative reward.
* ``chain_tradeoff.png``: the action gap a gamma-agent sees (sparse reward vs Theorem 1's r~)
  and the max-margin LP margin (box on r~) against gamma, with the horizon 1 / (1 - gamma).
* ``counterexample_margin.png``: the gamma = 0 Proposition's LP margin against gamma.
* ``simulation_bounds.png``: the simulation-lemma bounds against measured value errors.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from rt.tabular import plot
from rt.tabular.bounds import (
    paper_simulation_bound,
    reward_scale,
    simulation_bound,
    simulation_check,
)
from rt.tabular.counterexample import closed_form_margin, proposition_margin
from rt.tabular.critical import critical_discount
from rt.tabular.maxmargin import max_margin
from rt.tabular.mdp import MDP
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.surrogate import gamma_optimal_policy, kappa_pi_reward, kappa_pi_surrogate
from rt.tabular.trajectories import make_pairs, sample_trajectories
from rt.tabular.tweak import TweakConfig, reward_tweaking
from rt.tabular.worlds import get_world, make_world

#: File names written by :func:`write_figures`, in order.
FIGURES: tuple[str, ...] = (
    "puddle_kappa_pi_surrogate.png",
    "puddle_maxmargin_surrogate.png",
    "puddle_tweak_surrogate.png",
    "puddle_total_reward_vs_gamma.png",
    "four_state_total_reward_vs_gamma.png",
    "chain_surrogate.png",
    "chain_tradeoff.png",
    "counterexample_margin.png",
    "simulation_bounds.png",
)

#: The paper's three panels: gamma = 1, a gamma below gamma_crit ~ 0.71, gamma = 0.
KAPPA_GAMMAS: tuple[float, ...] = (1.0, 0.5, 0.0)
#: The offline-LP panels (theorem2 parametrization, needs gamma > 0): 1, 0.5 and 0.3.
LEARNED_GAMMAS: tuple[float, ...] = (1.0, 0.5, 0.3)
#: The learned stationary r~ panels: the paper's 1, 0.5 and 0 (where nothing can be learned).
STATIONARY_GAMMAS: tuple[float, ...] = (1.0, 0.5, 0.0)
#: Gammas of Algorithm 1's points on the total-reward curve.
CURVE_GAMMAS: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9)
#: The paper's alternative chain reward (Sec. 3, chain paragraph): 1 on reaching S_N, else 0
#: (``make_world("chain", **SPARSE_CHAIN)``); the chain's own reward is -1 per step.
SPARSE_CHAIN: dict[str, float] = {"step_reward": 0.0, "goal_reward": 1.0}
#: Algorithm 1 settings used by the figures: the stationary r~ (the paper's Remark), the
#: max-margin LP, the study's budget, no early stop at the known optimum.
TWEAK_CONFIG = TweakConfig(param="stationary", loss="lp", n_iterations=15,
                           trajectories_per_iteration=10, max_cuts=3, max_pairs=5000,
                           n_holdout=50, patience=5, seed=0)


@dataclass(frozen=True, eq=False)
class Panel:
    """One heatmap panel: ``r_full`` (T + 1, S), the gamma-optimal policy for it (T, S) or None
    (gamma = 0 with the state-only r~, where every action ties), and that policy's true total."""

    gamma: float
    r_full: np.ndarray
    policy: np.ndarray | None
    total: float
    note: str = ""
    hide: np.ndarray | None = None  # (T + 1, S) bool: entries not learned (never visited)


# ----------------------------------------------------------------------------- puddle world
def puddle_kappa_pi_panels(gammas: tuple[float, ...] = KAPPA_GAMMAS) -> list[Panel]:
    """Theorem 1's state-only r~ (T + 1, S) on the default puddle world for each gamma."""
    mdp = make_world("puddle")
    out = []
    for g in gammas:
        r, r_T = kappa_pi_reward(mdp, g, form="state")
        full = plot.full_reward(r, mdp.T, mdp.S, r_T)
        pol = gamma_optimal_policy(mdp, full, g) if g > 0 else None
        total = policy_value(mdp, pol, 1.0) if pol is not None else float("nan")
        out.append(Panel(g, full, pol, total, "" if g > 0 else "all actions tie at gamma = 0"))
    return out


def puddle_maxmargin_panels(
    gammas: tuple[float, ...] = LEARNED_GAMMAS,
    n_trajectories: int = 2000,
    max_pairs: int = 3000,
    seed: int = 0,
) -> list[Panel]:
    """One offline max-margin LP per gamma (u = gamma^t r~, |u| <= 1, HiGHS) on the same
    ``n_trajectories`` uniform-random-policy trajectories and ``max_pairs`` same-start pairs;
    unvisited (t, s) are fixed pessimistically at u = -1."""
    mdp = make_world("puddle")
    T, S, A = mdp.T, mdp.S, mdp.A
    rng = np.random.default_rng(seed)
    traj = sample_trajectories(mdp, np.full((T, S, A), 1.0 / A), n_trajectories, rng)
    pairs = make_pairs(traj, max_pairs=max_pairs, rng=rng)
    visited = np.zeros((T + 1, S), dtype=bool)
    visited[np.broadcast_to(np.arange(T + 1), traj.states.shape), traj.states] = True
    out = []
    for g in gammas:
        res = max_margin(traj, pairs, g, parametrization="u", fixed_mask=~visited,
                         fixed_values=np.full((T + 1, S), -1.0))
        full = res.r_tilde
        pol = gamma_optimal_policy(mdp, full, g)
        rng_r = np.abs(full[visited]).max()
        out.append(Panel(g, res.u, pol, policy_value(mdp, pol, 1.0),
                         f"LP margin {res.margin:.3g} in u; max|r~| = {rng_r:.2g}", ~visited))
    return out


def puddle_tweak_runs(gammas: tuple[float, ...], cfg: TweakConfig = TWEAK_CONFIG) -> dict:
    """``gamma -> TweakResult`` of Algorithm 1 on the default puddle world (no early stop)."""
    mdp = make_world("puddle")
    v_star = backward_induction(mdp, 1.0).value(mdp)
    return {g: reward_tweaking(mdp, g, cfg, optimal_total=v_star) for g in gammas}


def puddle_tweak_panels(runs: dict) -> list[Panel]:
    """Panels of Algorithm 1's r~ (T + 1, S) from :func:`puddle_tweak_runs`; entries never
    visited are hidden; when nothing was learned (every fit flagged) the panel is all hidden
    and says so."""
    mdp = make_world("puddle")
    out = []
    for g, res in runs.items():
        n = res.log[-1].n_trajectories if res.log else 0
        vis = res.visited if res.visited.ndim == 2 else np.broadcast_to(
            res.visited, (mdp.T + 1, mdp.S))
        if res.r_tilde is None:
            out.append(Panel(g, np.zeros((mdp.T + 1, mdp.S)), None, res.final_total,
                             "nothing learned ("
                             + ", ".join(sorted({r.fit_status for r in res.log})) + ")",
                             np.ones((mdp.T + 1, mdp.S), bool)))
            continue
        ok = "optimal" if res.reached_optimum else "NOT optimal"
        out.append(Panel(g, res.r_tilde, res.policy, res.final_total,
                         f"{ok}, {n} episodes; last fit: {res.log[-1].fit_status}", ~vis))
    return out


def puddle_learned_vs_constructed_figure(kappa: list[Panel], learned: list[Panel]) -> plt.Figure:
    """2 x n heatmaps: Theorem 1's constructed r~ (top) and Algorithm 1's learned stationary
    r~ (bottom) at the same gammas (the paper's puddle figure, from learned rewards)."""
    mdp, grid = get_world("puddle").build()
    n = len(kappa)
    fig, axes = plt.subplots(2, n, figsize=(4.4 * n, 9.0), layout="constrained", squeeze=False)
    for row, (panels, what) in enumerate(((kappa, r"Theorem 1 $\tilde r$ (constructed)"),
                                          (learned, r"learned stationary $\tilde r(s)$"))):
        for k, (p, title) in enumerate(zip(panels, _panel_titles(panels, what), strict=True)):
            plot.plot_surrogate_heatmap(grid, mdp, p.r_full, gamma=p.gamma, ax=axes[row, k],
                                        policy=p.policy, title=title, hide=p.hide,
                                        legend=(row == 1 and k == 0))
    fig.suptitle(r"Puddle world: constructed (top) and learned (bottom) $\tilde r$; arrows: "
                 r"myopic agent and $\gamma$-optimal policy for $\tilde r$")
    return fig


def puddle_total_reward_data(
    n_grid: int = 101, tweak_runs: dict | None = None
) -> tuple[dict, float, float]:
    """Curves ``label -> (gammas, totals)`` of v_1^{pi_gamma} on the puddle world, gamma_crit
    and v_1^*.  Without tweaking and with Theorem 1's state-only r~ (exact); with Algorithm 1
    at the gammas of ``tweak_runs`` (if given)."""
    mdp = make_world("puddle")
    crit = critical_discount(mdp)
    # 1e-3: below ~1e-5 backward induction sees spurious ties (every action ties at 0)
    grid = np.unique(np.r_[np.linspace(0.0, 1.0, n_grid), 1e-3])
    curves = {
        "without tweaking (true r)": plot.total_reward_curve(mdp, grid,
                                                             breakpoints=crit.breakpoints),
        r"Theorem 1 $\tilde r$ (state-only)": plot.total_reward_curve(
            mdp, grid[grid > 0], planner=lambda g: kappa_pi_surrogate(mdp, g, form="state")),
    }
    if tweak_runs:
        gs = np.array(sorted(tweak_runs))
        curves[r"Algorithm 1, learned stationary $\tilde r(s)$"] = (
            gs, np.array([policy_value(mdp, tweak_runs[g].policy, 1.0) for g in gs]))
    return curves, crit.gamma_crit, crit.v_star


# ----------------------------------------------------------------------------- 4-state MDP
def four_state_data(n_grid: int = 201) -> tuple[dict, float, float]:
    """(curves, gamma_crit, v_1^*) of the Sec. 3 4-state MDP, with and without Theorem 1."""
    mdp = make_world("four-state")
    crit = critical_discount(mdp)
    grid = np.linspace(0.0, 1.0, n_grid)
    curves = {
        "without tweaking (true r)": plot.total_reward_curve(mdp, grid,
                                                             breakpoints=crit.breakpoints),
        "Theorem 1 r~ (state-action)": plot.total_reward_curve(
            mdp, grid, planner=lambda g: kappa_pi_surrogate(mdp, g, form="state_action")),
    }
    return curves, crit.gamma_crit, crit.v_star


# ----------------------------------------------------------------------------- chain
def chain_surrogate_forward(mdp: MDP, gamma: float) -> np.ndarray:
    """(T + 1, S) Theorem 1's state-action r~ of the *forward* action (row T: r~_T)."""
    r, r_T = kappa_pi_reward(mdp, gamma, form="state_action")
    return np.vstack([r[:, :, 0], r_T[None]])


def chain_tradeoff_data(
    gammas: np.ndarray, *, N: int = 6, T: int = 8, n_trajectories: int = 300,
    max_pairs: int = 3000, seed: int = 0,
) -> dict[str, np.ndarray]:
    """The gamma trade-off on the chain (paper, Sec. 3, the chain paragraph), per gamma:

    * ``gap_sparse``: the action gap ``Q_gamma(0, S_1, forward) - Q_gamma(0, S_1, back)`` the
      gamma-agent sees with the sparse reward (1 on reaching S_N): a solution for every
      gamma > 0, but the signal fades like ``gamma^(N-2)`` (the policy is hard to learn);
    * ``gap_kappa``: the same gap with Theorem 1's state-action r~ (``Q~ = Q*``, 2 for every
      gamma): easy for the policy, but r~ has to be built at every (t, s);
    * ``margin_r``: the max-margin LP margin with the box ``|r~| <= 1`` from
      ``n_trajectories`` uniform-random trajectories of the -1-per-step chain (r~ is harder to
      learn as gamma falls: the margin shrinks with gamma);
    * ``horizon``: the effective planning horizon ``1 / (1 - gamma)`` (inf at 1).
    """
    sparse = make_world("chain", N=N, T=T, **SPARSE_CHAIN)
    dense = make_world("chain", N=N, T=T)
    rng = np.random.default_rng(seed)
    traj = sample_trajectories(dense, np.full((T, dense.S, dense.A), 0.5), n_trajectories, rng)
    pairs = make_pairs(traj, max_pairs=max_pairs, rng=rng)
    keys = ("gap_sparse", "gap_kappa", "margin_r", "horizon")
    out = {k: np.empty(len(gammas)) for k in keys}
    for k, g in enumerate(np.asarray(gammas, dtype=float)):
        Q = backward_induction(sparse, g).Q[0, 0]
        out["gap_sparse"][k] = Q[0] - Q[1]
        Qk = backward_induction(kappa_pi_surrogate(dense, g), g).Q[0, 0]
        out["gap_kappa"][k] = Qk[0] - Qk[1]
        out["margin_r"][k] = max_margin(traj, pairs, g, parametrization="r").margin
        out["horizon"][k] = np.inf if g == 1 else 1.0 / (1.0 - g)
    return out


# ----------------------------------------------------------------------------- theory
def counterexample_data(gammas: np.ndarray) -> dict[str, np.ndarray]:
    """The Proposition's LP margin (box on r~, the paper's objective) and its closed form."""
    g = np.asarray(gammas, dtype=float)
    return {
        "LP margin (HiGHS)": np.array([proposition_margin(x).margin for x in g]),
        "closed form gamma^2": np.array([closed_form_margin(x) for x in g]),
    }


def simulation_data(
    eps: np.ndarray, *, gamma: float = 0.9, N: int = 8, T: int = 10, n_draws: int = 20,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Value error of pi* evaluated with Theorem 1's r~ on perturbed kernels, per ``eps``:

    ``measured_random`` (max over ``n_draws`` random kernels at L1 radius eps) and
    ``measured_adversarial`` (mass moved to the worst next state), against the corrected
    bound :func:`~rt.tabular.bounds.simulation_bound` and the paper's formula with R~max =
    span.  World: the -1-per-step chain with slip 0.2 (so every row has two next states).
    """
    mdp = make_world("chain", N=N, T=T, slip=0.2)
    sur = kappa_pi_surrogate(mdp, gamma, form="state_action")
    pi = backward_induction(sur, gamma).policy
    span = reward_scale(sur.R, sur.R_T, "span")
    rng = np.random.default_rng(seed)
    out = {k: np.empty(len(eps)) for k in
           ("measured_random", "measured_adversarial", "bound", "paper_bound")}
    for k, e in enumerate(np.asarray(eps, dtype=float)):
        out["measured_random"][k] = max(
            simulation_check(sur, pi, gamma, e, rng).at_start for _ in range(n_draws))
        out["measured_adversarial"][k] = simulation_check(sur, pi, gamma, e, rng,
                                                          mode="adversarial").at_start
        out["bound"][k] = simulation_bound(gamma, T, span, e)
        out["paper_bound"][k] = paper_simulation_bound(gamma, T, span, e)
    return out


# ----------------------------------------------------------------------------- drawing
def _panel_titles(panels: list[Panel], what: str) -> list[str]:
    titles = []
    for p in panels:
        tot = "" if np.isnan(p.total) else r"$v_1^{\pi_\gamma}$" + f" = {p.total:g}"
        # one line each (a long note on the total's line would be cut off), none empty
        lines = [f"{what}, " + r"$\gamma$" + f" = {p.gamma:g}", tot, p.note]
        titles.append("\n".join(line for line in lines if line))
    return titles


def puddle_heatmap_figure(panels: list[Panel], what: str, suptitle: str,
                          scale: str = "linear") -> plt.Figure:
    """Three-panel heatmap figure of :class:`Panel` s on the default puddle world."""
    mdp, grid = get_world("puddle").build()
    return plot.plot_surrogate_panels(
        grid, mdp, [(p.gamma, p.r_full) for p in panels],
        policies=[p.policy for p in panels], titles=_panel_titles(panels, what),
        suptitle=suptitle, hide=[p.hide for p in panels], scale=scale,
    )


def write_figures(out: str | Path, *, fmt: str = "png", verbose: bool = True) -> list[Path]:
    """Write every figure of :data:`FIGURES` under ``out`` (created) as ``fmt`` (``"png"``,
    ``"pdf"`` or ``"svg"``; the names of :data:`FIGURES` with that suffix); returns the
    paths."""
    if fmt not in ("png", "pdf", "svg"):
        raise ValueError(f"fmt = {fmt!r}, expected 'png', 'pdf' or 'svg'")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def save(fig: plt.Figure, name: str) -> None:
        path = out / Path(name).with_suffix("." + fmt).name
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
        if verbose:
            print(f"  wrote {path}  ({time.perf_counter() - t0:.1f} s)", flush=True)

    t0 = time.perf_counter()
    kappa = puddle_kappa_pi_panels()
    save(puddle_heatmap_figure(kappa, r"$\kappa$-PI $\tilde r$",
                               r"Puddle world: Theorem 1 surrogate $\tilde r(s, d(s, s_0))$ "
                               r"($\gamma_{crit}$ ~ 0.711; arrows: myopic agent = gradient of "
                               r"$\tilde r$)"),
         FIGURES[0])
    save(puddle_heatmap_figure(puddle_maxmargin_panels(), r"LP $u = \gamma^t \tilde r$",
                               r"Puddle world: one offline max-margin LP, theorem2 "
                               r"parametrization; colours show $u = \gamma^t \tilde r$ "
                               r"($|u| \leq 1$), titles the range of $\tilde r$"),
         FIGURES[1])
    runs = puddle_tweak_runs(tuple(sorted({*STATIONARY_GAMMAS, *CURVE_GAMMAS})))
    learned = puddle_tweak_panels({g: runs[g] for g in STATIONARY_GAMMAS})
    save(puddle_learned_vs_constructed_figure(kappa, learned), FIGURES[2])
    curves, gc, v_star = puddle_total_reward_data(
        tweak_runs={g: runs[g] for g in CURVE_GAMMAS})
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    plot.plot_total_reward_vs_gamma(curves, gamma_crit=gc, v_star=v_star, ax=ax,
                                    title="Puddle world: total reward of the gamma-optimal "
                                          "policy")
    ax.lines[2].set_marker("o")
    ax.lines[2].set_linestyle("none")
    save(fig, FIGURES[3])
    curves, gc, v_star = four_state_data()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    plot.plot_total_reward_vs_gamma(curves, gamma_crit=gc, v_star=v_star, ax=ax,
                                    title="4-state MDP ({})".format(", ".join(
                                        f"{k} = {v:g}"
                                        for k, v in get_world("four-state").defaults.items())))
    save(fig, FIGURES[4])

    chain = make_world("chain")
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2), layout="constrained")
    for ax, g in zip(axes[:3], KAPPA_GAMMAS, strict=True):
        plot.plot_chain_surrogate(chain_surrogate_forward(chain, g), gamma=g, ax=ax,
                                  title=r"Theorem 1 $\tilde r(s, t, fwd)$, $\gamma$" + f" = {g:g}")
    sparse = make_world("chain", **SPARSE_CHAIN)
    plot.plot_chain_surrogate(chain_surrogate_forward(sparse, 1.0), ax=axes[3],
                              title="sparse r: 1 on reaching S_N\n"
                                    r"(a solution for $\gamma \in (0, 1)$)")
    fig.suptitle(f"Chain (N = {chain.S}, T = {chain.T}, -1 per step until S_N): Theorem 1 "
                 r"$\tilde r$ turns into a gradient toward S_N as $\gamma$ falls")
    save(fig, FIGURES[5])

    gs = np.linspace(0.05, 1.0, 20)
    d = chain_tradeoff_data(gs)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.2), layout="constrained")
    plot.plot_curves(gs, {"sparse r (1 on reaching S_N)": d["gap_sparse"],
                          r"Theorem 1 $\tilde r$ ($\tilde Q = Q^*$)": d["gap_kappa"]},
                     xlabel=r"$\gamma$", ylabel="Q(S_1, forward) - Q(S_1, back) at t = 0",
                     logy=True, ax=a1, title="Learning the policy: action gap (N = 6, T = 8)")
    plot.plot_curves(gs, {r"max-margin LP margin, $|\tilde r| \leq 1$": d["margin_r"]},
                     xlabel=r"$\gamma$", ylabel="margin", ax=a2,
                     title=r"Learning $\tilde r$: LP margin from 300 random trajectories")
    tw = a2.twinx()
    tw.plot(gs[gs < 1], d["horizon"][gs < 1], color="tab:gray", linestyle="--")
    tw.set_ylabel("effective horizon 1 / (1 - gamma) (dashed)")
    tw.set_yscale("log")
    fig.suptitle("The gamma trade-off on the chain")
    save(fig, FIGURES[6])

    gs = np.linspace(0.0, 1.0, 21)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    plot.plot_curves(gs, counterexample_data(gs), xlabel=r"$\gamma$",
                     ylabel=r"largest margin with $|\tilde r| \leq 1$", ax=ax,
                     markers={"LP margin (HiGHS)": "o"},
                     title=r"$\gamma = 0$ Proposition: no $\tilde r$ ranks the 3 trajectories "
                           r"at $\gamma = 0$")
    save(fig, FIGURES[7])

    eps = np.logspace(-3, 0, 10)
    d = simulation_data(eps)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    plot.plot_curves(eps, {"corrected bound (L1, span)": d["bound"],
                           "paper's bound (R~max = span)": d["paper_bound"],
                           "measured, adversarial P^": d["measured_adversarial"],
                           "measured, random P^ (max of 20)": d["measured_random"]},
                     xlabel="eps_P = max ||P^(s,a) - P(s,a)||_1",
                     ylabel="max_s |v^pi_P^ - v^pi_P| at t = 0", logx=True, logy=True, ax=ax,
                     markers={"measured, adversarial P^": "s",
                              "measured, random P^ (max of 20)": "o"},
                     title=r"Simulation lemma, chain N = 8, T = 10, $\gamma$ = 0.9, "
                           r"Theorem 1 $\tilde r$")
    save(fig, FIGURES[8])
    return paths


# ----------------------------------------------------------------------------- Algorithm 1 study
def study_figure(summary: dict, worlds, gammas, params, losses) -> plt.Figure:
    """Heatmaps (one per world) of the fraction of seeds whose gamma-agent with the learned
    r~ earns ``v_1^*``: rows ``param / loss``, columns gamma (linear 0..1 colour scale;
    hatched grey = undefined, theorem2 at gamma = 0).  ``summary`` from
    :func:`rt.tabular.tweak_study.summarize`."""
    rows = [(p, lo) for p in params for lo in losses]
    fig, axes = plt.subplots(1, len(worlds), figsize=(5.2 * len(worlds), 0.42 * len(rows) + 1.8),
                             layout="constrained", squeeze=False)
    im = None
    for ax, w in zip(axes[0], worlds, strict=True):
        M = np.full((len(rows), len(gammas)), np.nan)
        for i, (p, lo) in enumerate(rows):
            for j, g in enumerate(gammas):
                s = summary.get((w, p, lo, float(g)))
                if s is not None and not s["undefined"]:
                    M[i, j] = s["frac_reached"]
        cmap = plt.get_cmap("viridis").with_extremes(bad="0.8")
        im = ax.imshow(np.ma.masked_invalid(M), cmap=cmap, vmin=0.0, vmax=1.0, aspect="auto",
                       interpolation="nearest")
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                txt = "n/a" if np.isnan(M[i, j]) else f"{M[i, j]:.1f}"
                ax.text(j, i, txt, ha="center", va="center", fontsize=7,
                        color="k" if np.isnan(M[i, j]) or M[i, j] > 0.5 else "w")
        ax.set_xticks(range(len(gammas)), [f"{g:g}" for g in gammas])
        ax.set_yticks(range(len(rows)), [f"{p} / {lo}" for p, lo in rows])
        ax.set_xlabel(r"discount $\gamma$ of the planning agent")
        ax.set_title(f"{w}: fraction of seeds with " + r"$v_1^{\pi_\gamma} = v_1^*$" + "\n"
                     r"($\pi_\gamma$ plans with the learned $\tilde r$)")
    cb = fig.colorbar(im, ax=axes[0].tolist(), shrink=0.9)
    cb.set_label("fraction of seeds")
    return fig
