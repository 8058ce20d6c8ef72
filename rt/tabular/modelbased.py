"""Model-based max-gap surrogate reward: an LP over the policy-evaluation equations.

Not in the paper (nor in its references): when the MDP is known, look for the bounded r~ that
makes the total-reward optimal policy ``pi*`` gamma-optimal with the **largest action gap**.
For ``pi*`` from ``backward_induction(mdp, 1)`` (smallest-index tie rule) and its optimal action
sets ``O(t, s)``, with ``V~`` the gamma-discounted r~-value of ``pi*``::

    V~[T] = r~_T,     V~[t] = r~[t, ., pi*] + gamma P^{pi*}_t V~[t + 1]        (linear in r~)
    Q~[t, s, a] = r~[t, s, a] + gamma P(s, a) V~[t + 1]
    V~[t, s] - Q~[t, s, a] >= margin   for a not in O(t, s)      (strict gap, every (t, s))
    V~[t, s] - Q~[t, s, a] >= 0        for a in O(t, s), a != pi*(t, s)   (tied optimal actions)
    max margin   s.t.   |r~| <= B.

By induction from ``T`` down, ``V~`` is then the gamma-optimal r~-value, and every gamma-optimal
action is total-optimal (tied optimal actions are allowed, never required, to tie under r~).

Reward forms: ``"time_state"`` r~ (T + 1, S) (row T terminal, the plotting form),
``"state"`` r~ (S,) stationary (counted at t = 0..T), ``"time_state_action"`` r~ (T, S, A) plus
a terminal (S,).  Parametrization as in :mod:`rt.tabular.maxmargin`: for time-dependent forms
and gamma > 0 the default substitutes ``u = gamma^t r~``, ``W = gamma^t V~`` (``W[t] = u[t] +
P W[t + 1]``, gamma-free, and the gap constraints are multiplied by ``gamma^t``), so
``margin`` is measured in u; :func:`achieved_gap` measures the gap of the recovered r~ itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rt.tabular.highs import quiet_highs
from rt.tabular.lazy import lazy_import
from rt.tabular.maxmargin import (
    MaxMarginError,
    r_to_u,
    resolve_parametrization,
    u_to_r,
)
from rt.tabular.mdp import MDP, check_gamma
from rt.tabular.solve import backward_induction, optimal_action_mask

cp = lazy_import("cvxpy")  # imported on first use (rt.tabular.lazy)

RewardForm = Literal["time_state", "state", "time_state_action"]


@dataclass(frozen=True, eq=False)
class ModelBasedResult:
    """Result of :func:`max_gap_reward`.

    Attributes
    ----------
    w : the solution in the solved parametrization: (T + 1, S), (S,) or (T, S, A).
    w_terminal : (S,) terminal part for ``"time_state_action"`` (else None).
    margin : the optimal LP margin (in the solved parametrization).
    policy : (T, S) the total-optimal policy ``pi*`` made gamma-optimal.
    optimal : (T, S, A) bool, the total-optimal action sets ``O(t, s)``.
    form, parametrization, gamma, bound, status, solver, solve_time : as solved.
    """

    w: np.ndarray
    w_terminal: np.ndarray | None
    margin: float
    policy: np.ndarray
    optimal: np.ndarray
    form: str
    parametrization: str
    gamma: float
    bound: float
    status: str
    solver: str
    solve_time: float

    @property
    def r_tilde(self) -> np.ndarray:
        """r~ in its form's shape (``u / gamma^t`` recovered for ``"u"``)."""
        if self.parametrization == "r":
            return self.w.copy()
        if self.form == "time_state":
            return u_to_r(self.w, self.gamma)
        T = self.w.shape[0]
        scale = u_to_r(np.ones((T, 1)), self.gamma)  # gamma^-t, t < T
        return self.w * scale[:, :, None]

    @property
    def r_terminal(self) -> np.ndarray | None:
        """Terminal r~ (S,) of ``"time_state_action"`` (None for the other forms)."""
        if self.w_terminal is None:
            return None
        if self.parametrization == "r":
            return self.w_terminal.copy()
        T = self.w.shape[0]
        return u_to_r(
            np.concatenate([np.zeros((T, len(self.w_terminal))), self.w_terminal[None]]), self.gamma
        )[T]

    def surrogate(self, mdp: MDP) -> MDP:
        """``mdp`` with r~ as its reward (to plan with discount ``gamma``)."""
        if self.form == "time_state":
            return mdp.with_reward(self.r_tilde, reward_kind="time_state")
        if self.form == "state":
            return mdp.with_reward(self.r_tilde, reward_kind="state")
        return mdp.with_reward(
            self.r_tilde, r_terminal=self.r_terminal, reward_kind="time_state_action"
        )


def max_gap_reward(
    mdp: MDP,
    gamma: float,
    *,
    form: RewardForm = "time_state",
    parametrization: Literal["auto", "r", "u"] = "auto",
    bound: float = 1.0,
    solver: str = "HIGHS",
) -> ModelBasedResult:
    """The LP of the module docstring: the bounded r~ with the largest action gap for ``pi*``.

    Parameters
    ----------
    mdp : the MDP (dense or sparse P; densified, so keep it small).
    gamma : planner's discount in [0, 1].
    form : ``"time_state"`` (T + 1, S), ``"state"`` (S,) or ``"time_state_action"``.
    parametrization : ``"auto"`` (u for time-dependent forms with gamma > 0), ``"r"``, ``"u"``.
    bound : the box ``|w| <= B`` in the solved parametrization.
    solver : cvxpy LP solver (default HiGHS).

    Returns
    -------
    ModelBasedResult.  A margin of 0 means no r~ of this form gives a positive gap (e.g. a
    state-only r~ at gamma = 0).  Raises :class:`~rt.tabular.maxmargin.MaxMarginError` on a
    non-optimal solver status.
    """
    g = check_gamma(gamma)
    if form not in ("time_state", "state", "time_state_action"):
        raise ValueError(f"form = {form!r}, expected 'time_state', 'state' or 'time_state_action'")
    if not (bound > 0 and np.isfinite(bound)):
        raise ValueError(f"bound = {bound!r}, expected a finite number > 0")
    param = resolve_parametrization(parametrization, g, form != "state")
    T, S, A = mdp.T, mdp.S, mdp.A
    P = mdp.dense_P()
    star = backward_induction(mdp, 1.0)
    pi = star.policy
    opt = optimal_action_mask(star.Q)
    # In "u": W = gamma^t V~, W[t] = u[t] + P W[t+1], gaps scaled by gamma^t (discount 1 below).
    # In "r": discount gamma, gaps unscaled.  A stationary r~ enters every step unscaled.
    disc = 1.0 if param == "u" else g
    m = cp.Variable(name="margin")
    V = cp.Variable((T + 1, S), name="V")
    if form == "time_state":
        x = cp.Variable((T + 1, S), name="r")
        r_t = [x[t] for t in range(T + 1)]
        term = x[T]
    elif form == "state":
        x = cp.Variable(S, name="r")
        r_t = [x] * (T + 1)
        term = x
    else:
        x = cp.Variable((T, S * A), name="r")
        x_T = cp.Variable(S, name="r_T")
        term = x_T
    cons = [V[T] == term, x <= bound, x >= -bound]
    if form == "time_state_action":
        cons += [x_T <= bound, x_T >= -bound]
    s_idx = np.arange(S)
    for t in range(T):
        Ppi = P[s_idx, pi[t]]  # (S, S)
        G = (Ppi[:, None, :] - P).reshape(S * A, S)  # rows (s, a): P(s, pi*) - P(s, a)
        strict = ~opt[t].ravel()
        tied = opt[t].ravel() & (np.arange(A)[None, :] != pi[t][:, None]).ravel()
        if form == "time_state_action":
            sel_pi = np.zeros((S, S * A))
            sel_pi[s_idx, s_idx * A + pi[t]] = 1.0
            r_pi = sel_pi @ x[t]
            cons.append(V[t] == r_pi + disc * Ppi @ V[t + 1])
            rep = np.repeat(np.eye(S), A, axis=0)  # (S*A, S): row (s, a) picks s
            gap = rep @ r_pi - x[t] + disc * (G @ V[t + 1])
        else:
            cons.append(V[t] == r_t[t] + disc * Ppi @ V[t + 1])
            gap = disc * (G @ V[t + 1])
        if strict.any():
            cons.append(gap[np.flatnonzero(strict)] >= m)
        if tied.any():
            cons.append(gap[np.flatnonzero(tied)] >= 0)
    if opt.all():  # every action is total-optimal everywhere: no gap to maximize
        cons.append(m == 0)
    prob = cp.Problem(cp.Maximize(m), cons)
    if str(solver).upper() == "HIGHS":
        quiet_highs()
    t0 = time.perf_counter()
    try:
        prob.solve(solver=solver)
    except cp.error.SolverError as exc:
        raise MaxMarginError(f"solver {solver} failed on the model-based LP: {exc}") from exc
    wall = time.perf_counter() - t0
    if prob.status != cp.OPTIMAL:
        raise MaxMarginError(
            f"solver {solver} returned status {prob.status!r} for the model-based LP"
        )
    w = np.asarray(x.value, dtype=float)
    w_T = None
    if form == "time_state_action":
        w = w.reshape(T, S, A)
        w_T = np.asarray(x_T.value, dtype=float)
    margin = float(m.value)
    return ModelBasedResult(
        w=w,
        w_terminal=w_T,
        margin=max(margin, 0.0),
        policy=pi,
        optimal=opt,
        form=form,
        parametrization=param,
        gamma=g,
        bound=float(bound),
        status=str(prob.status),
        solver=solver,
        solve_time=wall,
    )


def achieved_gap(
    mdp: MDP, surrogate: MDP, gamma: float, *, scale: Literal["r", "u"] = "r"
) -> float:
    """Smallest action gap of the gamma-agent on ``surrogate`` against the total-optimal sets.

    ``min_{t, s, a not total-optimal} (V~[t, s] - Q~[t, s, a])`` from
    ``backward_induction(surrogate, gamma)`` (r~-space), or multiplied by ``gamma^t``
    (``scale="u"``).  Positive iff every gamma-optimal action of the surrogate is
    total-optimal, at every (t, s).  ``inf`` if every action is total-optimal everywhere.
    """
    g = check_gamma(gamma)
    opt = optimal_action_mask(backward_induction(mdp, 1.0).Q)
    sol = backward_induction(surrogate, g)
    gap = sol.V[:-1, :, None] - sol.Q  # (T, S, A)
    if scale == "u":
        gap = gap * (g ** np.arange(mdp.T, dtype=float))[:, None, None]
    elif scale != "r":
        raise ValueError(f"scale = {scale!r}, expected 'r' or 'u'")
    vals = gap[~opt]
    return float(vals.min()) if vals.size else float("inf")


def kappa_pi_comparison(mdp: MDP, gamma: float, *, bound: float = 1.0) -> dict:
    """Margins of the model-based LP and of the kappa-PI construction (Theorem 1), comparable.

    For an action-independent reward the kappa-PI state-only r~ (T + 1, S)
    (``rt.tabular.surrogate.kappa_pi_reward(form="state")``) is compared with the LP of form
    ``"time_state"``; otherwise the state-action kappa-PI r~ (T, S, A) with the LP of form
    ``"time_state_action"``.  The kappa-PI r~ is rescaled so that ``max |u| = bound``
    (``u = gamma^t r~``, terminal included); its u-space gap is then a feasible value of the
    LP's objective, so ``lp_margin >= kappa_margin`` must hold.

    Returns
    -------
    dict with ``form``, ``lp_margin``, ``kappa_margin`` (both in u), ``lp_gap_r`` and
    ``kappa_gap_r`` (achieved gaps of the unscaled r~ themselves), ``r_lp`` and ``r_kappa``.
    """
    from rt.tabular.surrogate import kappa_pi_reward

    g = check_gamma(gamma)
    if g == 0:
        raise ValueError("gamma = 0: use max_gap_reward(form='time_state_action') directly")
    state_only = bool(np.all(mdp.R == mdp.R[:, :, :1]))
    form = "time_state" if state_only else "time_state_action"
    lp = max_gap_reward(mdp, g, form=form, parametrization="u", bound=bound)
    scale_t = g ** np.arange(mdp.T + 1, dtype=float)
    if state_only:
        r_k, r_kT = kappa_pi_reward(mdp, g, form="state")
        r_kappa = np.concatenate([r_k, r_kT[None]], axis=0)  # (T + 1, S)
        umax = np.abs(r_to_u(r_kappa, g)).max()
        sur_k = mdp.with_reward(r_kappa, reward_kind="time_state")
    else:
        r_kappa, r_kT = kappa_pi_reward(mdp, g, form="state_action")  # (T, S, A), (S,)
        umax = max(
            np.abs(r_kappa * scale_t[:-1, None, None]).max(), np.abs(r_kT * scale_t[-1]).max()
        )
        sur_k = mdp.with_reward(r_kappa, r_terminal=r_kT, reward_kind="time_state_action")
    c = bound / umax if umax > 0 else 0.0
    kappa_gap_u = achieved_gap(mdp, sur_k, g, scale="u")
    return dict(
        form=form,
        lp_margin=lp.margin,
        kappa_margin=0.0 if not np.isfinite(kappa_gap_u) else c * kappa_gap_u,
        lp_gap_r=achieved_gap(mdp, lp.surrogate(mdp), g),
        kappa_gap_r=achieved_gap(mdp, sur_k, g),
        r_lp=lp.r_tilde,
        r_kappa=r_kappa,
    )
