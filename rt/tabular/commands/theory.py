"""``rt tabular theory``: check the paper's Sec. 3 constructions and propositions on its examples.

Prints, and checks (exit status 1 if a check fails):

* Theorem 1 (kappa-PI, eq. (existance)) on the 4-state MDP and the puddle world: total reward
  of the plain gamma-optimal policy versus the surrogate's, and ``max |Q~_gamma - Q*_1|``;
* Theorem 2 (``r / gamma^t``): discounted r~-value of every gamma-optimal policy versus its
  total reward, and the size of ``max |r~|``;
* the gamma = 0 Proposition: max-margin LP on the three trajectories versus ``gamma^2``;
* the simulation-lemma Propositions: pinned counterexamples to the printed bound, and the
  corrected bound on random model errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rt.tabular import bounds, counterexample
from rt.tabular.mdp import MDP
from rt.tabular.solve import backward_induction, evaluate
from rt.tabular.surrogate import inverse_discount_reward, kappa_pi_surrogate
from rt.tabular.worlds import make_world


@dataclass(frozen=True)
class Config:
    gamma: tuple[float, ...] = field(
        default=(0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0), metadata={"help": "discounts to check"}
    )
    seed: int = field(default=0, metadata={"help": "seed of the random model errors"})
    n_perturbations: int = field(
        default=20, metadata={"help": "random model errors per discount for the bound check"}
    )
    eps_p: float = field(default=0.1, metadata={"help": "L1 model-error radius eps_P"})


class _Report:
    def __init__(self) -> None:
        self.failed: list[str] = []

    def check(self, ok: bool, what: str) -> str:
        if not ok:
            self.failed.append(what)
        return "ok" if ok else "FAIL"


def _theorem1(name: str, mdp: MDP, gammas: tuple[float, ...], rep: _Report) -> None:
    star = backward_induction(mdp, 1.0)
    v_star = float(mdp.mu @ star.V[0])
    state_form = bool(np.all(mdp.R == mdp.R[:, :, :1]))
    print(f"\n[Theorem 1] {name}: v*_1 = {v_star:.6g} "
          f"(state-only form {'available' if state_form else 'n/a: reward depends on a'})")
    print(f"  {'gamma':>6} {'v1(pi_gamma)':>13} {'v1 kappa-PI(s,a)':>17} {'max|Q~-Q*|':>11} "
          f"{'v1 kappa-PI(s)':>15} {'gap ratio':>10}  check")
    for g in gammas:
        plain = float(mdp.mu @ evaluate(mdp, backward_induction(mdp, g).policy)[0])
        sa = backward_induction(kappa_pi_surrogate(mdp, g, "state_action"), g)
        v_sa = float(mdp.mu @ evaluate(mdp, sa.policy)[0])
        err = float(np.abs(sa.Q - star.Q).max())
        ok = abs(v_sa - v_star) < 1e-9 and err < 1e-9
        v_s_txt, ratio_txt = "-", "-"
        if state_form:
            st = backward_induction(kappa_pi_surrogate(mdp, g, "state"), g)
            v_s = float(mdp.mu @ evaluate(mdp, st.policy)[0])
            gap_true = star.V[:-1, :, None] - star.Q
            gap_sur = st.V[:-1, :, None] - st.Q
            big = gap_true > 1e-6
            ratio = float((gap_sur[big] / gap_true[big]).mean()) if big.any() else float("nan")
            v_s_txt, ratio_txt = f"{v_s:.6g}", f"{ratio:.4g}"
            ok &= bool(np.allclose(gap_sur, g * gap_true, atol=1e-9))
            if g > 0:
                ok &= abs(v_s - v_star) < 1e-9
        verdict = rep.check(ok, f"Theorem 1 on {name} at gamma = {g}")
        print(f"  {g:>6.3g} {plain:>13.6g} {v_sa:>17.6g} {err:>11.2e} {v_s_txt:>15} "
              f"{ratio_txt:>10}  {verdict}")


def _theorem2(name: str, mdp: MDP, gammas: tuple[float, ...], rep: _Report) -> None:
    print(f"\n[Theorem 2] {name}: r~ = r / gamma^t; discounted r~-value of pi_gamma vs its total")
    print(f"  {'gamma':>6} {'v~_gamma(pi)':>13} {'v1(pi)':>10} {'max|r~|':>10}  check")
    for g in gammas:
        if g == 0:
            print(f"  {g:>6.3g}  (no such r~ at gamma = 0: ValueError, see the Proposition)")
            continue
        r, r_T = inverse_discount_reward(mdp, g)
        sur = mdp.with_reward(r, r_terminal=r_T, reward_kind="time_state_action")
        pi = backward_induction(sur, g).policy
        v_sur = float(mdp.mu @ evaluate(sur, pi, g)[0])
        v_tot = float(mdp.mu @ evaluate(mdp, pi)[0])
        v_star = float(mdp.mu @ backward_induction(mdp, 1.0).V[0])
        ok = abs(v_sur - v_tot) <= 1e-9 * max(1, abs(v_tot)) and abs(v_tot - v_star) < 1e-6
        size = max(np.abs(r).max(), np.abs(r_T).max())
        verdict = rep.check(ok, f"Theorem 2 on {name} at gamma = {g}")
        print(f"  {g:>6.3g} {v_sur:>13.6g} {v_tot:>10.6g} {size:>10.3g}  {verdict}")


def _proposition(gammas: tuple[float, ...], rep: _Report) -> None:
    print("\n[Proposition, gamma = 0] A->B->C (2), A->B->D (-1), A->E (1); max margin, |r~| <= 1")
    print(f"  {'gamma':>6} {'margin r~(s,t)':>15} {'gamma^2':>9} {'margin r~(s)':>13} "
          f"{'margin |u|<=1':>14} {'strict order':>13}  check")
    for g in gammas:
        m_t = counterexample.proposition_margin(g).margin
        m_s = counterexample.proposition_margin(g, reward="stationary").margin
        m_u = counterexample.proposition_margin(g, parametrization="u").margin
        feas = counterexample.strict_order_feasible(g)
        cf = counterexample.closed_form_margin(g)
        ok = (abs(m_t - cf) <= 1e-6 * max(cf, 1e-6) and abs(m_s - cf) <= 1e-6 * max(cf, 1e-6)
              and abs(m_u - counterexample.closed_form_margin(g, "u")) < 1e-9 and feas == (g > 0))
        verdict = rep.check(ok, f"Proposition at gamma = {g}")
        print(f"  {g:>6.3g} {m_t:>15.6g} {cf:>9.6g} {m_s:>13.6g} {m_u:>14.6g} "
              f"{'feasible' if feas else 'infeasible':>13}  {verdict}")


def _bounds(cfg: Config, rep: _Report) -> None:
    print("\n[Simulation lemma] pinned instance: S=2, T=1, both states -> state 0, "
          "R_T = (1, -1), P^ row = (0.95, 0.05)")
    P = np.array([[[1.0, 0.0]], [[1.0, 0.0]]])
    mdp = MDP.create(P, np.zeros((2, 1)), 1, np.array([1.0, 0.0]), r_terminal=np.array([1.0, -1]),
                     reward_kind="state_action")
    P_hat = np.array([[[0.95, 0.05]], [[0.95, 0.05]]])
    g, eps = 0.1, 0.1
    dev = bounds.value_deviation(mdp, P_hat, np.zeros((1, 2), dtype=np.int64), g).on_support
    print(f"  gamma = {g}, eps_P (L1) = {eps}: |v^ - v| = {dev:.4g}")
    for kind in ("max", "max_abs", "span"):
        R = bounds.reward_scale(mdp.R, mdp.R_T, kind)
        b = bounds.paper_simulation_bound(g, 1, R, eps)
        holds = dev <= b + 1e-15
        rep.check(holds == (kind == "span"), f"printed bound with R~max = {kind}")
        print(f"  printed bound, R~max = {kind:<7} ({R:+.3g}): {b:.4g}  "
              f"{'holds' if holds else 'VIOLATED'}")
    print(f"  corrected bound (span, L1): {bounds.simulation_bound(g, 1, 2.0, eps):.4g}")

    print(f"\n[Simulation lemma] puddle world, kappa-PI r~, {cfg.n_perturbations} random + "
          f"1 adversarial L1 errors of radius {cfg.eps_p} per gamma: worst |v^ - v| at t = 0")
    world = make_world("puddle")
    rng = np.random.default_rng(cfg.seed)
    print(f"  {'gamma':>6} {'worst |v^-v|':>13} {'corrected':>10} {'printed(span)':>14}  check")
    for g in cfg.gamma:
        sur = kappa_pi_surrogate(world, g)
        pi = backward_induction(sur, g).policy
        W = bounds.reward_scale(sur.R, sur.R_T, "span")
        worst = 0.0
        for k in range(cfg.n_perturbations + 1):
            mode = "adversarial" if k == cfg.n_perturbations else "random"
            d = bounds.simulation_check(sur, pi, g, cfg.eps_p, rng, mode=mode)
            worst = max(worst, d.on_support)
        corr = bounds.simulation_bound(g, world.T, W, cfg.eps_p)
        paper = bounds.paper_simulation_bound(g, world.T, W, cfg.eps_p)
        verdict = rep.check(worst <= corr * (1 + 1e-9) + 1e-12 and corr <= paper * (1 + 1e-12),
                            f"corrected simulation bound at gamma = {g}")
        print(f"  {g:>6.3g} {worst:>13.4g} {corr:>10.4g} {paper:>14.4g}  {verdict}")


def run(cfg: Config) -> int:
    """Print every check; return 0 if all pass, 1 otherwise."""
    if cfg.n_perturbations < 0:
        raise ValueError(f"n_perturbations = {cfg.n_perturbations}, expected an integer >= 0")
    rep = _Report()
    worlds = [("4-state MDP", make_world("four-state")), ("puddle world", make_world("puddle"))]
    for name, mdp in worlds:
        _theorem1(name, mdp, cfg.gamma, rep)
    for name, mdp in worlds:
        _theorem2(name, mdp, cfg.gamma, rep)
    _proposition(cfg.gamma, rep)
    _bounds(cfg, rep)
    print()
    if rep.failed:
        print(f"{len(rep.failed)} check(s) FAILED: " + "; ".join(rep.failed))
        return 1
    print("all checks passed")
    return 0
