"""A fit that asks only what planning needs: make the best trajectory in the data
gamma-optimal, with the largest margin, under the planner's model ``P`` (issue 30).

The paper's losses (Sec. 4, eq. (loss) and its max-margin variants in
:mod:`rt.tabular.maxmargin`) rank *every* sampled pair of sub-trajectories.  That is more than
the gamma-agent needs: ranking pairs that split ``d`` steps in asks for utility differences of
order ``gamma^d``, and pairs off the optimal path may not be rankable by any stationary r~ at
all, although a stationary r~ making ``pi*`` gamma-optimal exists (:mod:`rt.tabular.existence`).
This module fits r~ to the weaker, sufficient condition: the best trajectory ``tau`` in the
data (per start state) is followed by the gamma-planner.

The data plan
-------------
:func:`data_plan`: ``tau`` = the trajectory with the largest true return (the learner observes
its rewards) among those from each start state; ``plan[t, s_t] = a_t`` along it, and
``where[t, s_t] = True``.  With deterministic dynamics the set is closed under the plan (the
action at ``(t, s_t)`` leads to ``(t + 1, s_{t+1})``), which is what makes the margin below the
gamma-optimality margin of ``tau``.  Stochastic ``P`` is refused (``ValueError``): the
successors off ``tau`` would only be bounded from above.

``loss="plan-margin"``, the LP (:func:`fit_plan_margin`)
---------------------------------------------------------
The existence LP of :mod:`rt.tabular.existence` with the margin rows at the ``(t, s)`` of
``tau`` only, against every one-step deviation ``a != a_t`` whose row ``P[s, a]`` differs from
``P[s, a_t]`` (the learner does not know ``R`` for untried actions; a state or time r~ cannot
tell apart actions with the same ``P`` row anyway)::

    max m  s.t.  W_T = r~_T;   W_t(s) >= r~_t(s) + gamma P[s, a] W_{t+1}   for all t, s, a
                 W_t(s_t)  = r~_t(s_t) + gamma P[s_t, a_t] W_{t+1}          on tau
                 W_t(s_t) >= r~_t(s_t) + gamma P[s_t, a] W_{t+1} + m        on tau, a deviating
                 |r~|_inf <= 1

(``r~_t(s) = r~(s)`` for ``form="state"``, ``r~(t, s)`` for ``form="time"``).  By the argument
of :mod:`rt.tabular.existence`, ``W = V~*`` on ``tau`` and ``m`` is the smallest action gap
``Q~*(t, s_t, a_t) - Q~*(t, s_t, a)`` there: with ``m > 0`` the gamma-agent follows ``tau``
and earns its return.  HiGHS solves it in units of the box (``|r~| <= 1``, the answer at box
``B`` is ``B`` times it), so its absolute tolerances never meet the bound.

``loss="plan-logistic"``, the soft version (:func:`fit_plan_logistic`)
-----------------------------------------------------------------------
The same condition through the paper's logistic family: each margin row is a ranked pair of
sub-trajectories from ``(t, s_t)``, ``tau``'s suffix against the deviation ``a`` followed by
the gamma-planner's own continuation under the current r~.  Its feature difference ``D_p``
(features of :mod:`rt.tabular.tweak`: discounted occupancy, stationary or per time) gives
``D_p r~ >= Q~*(t, s_t, a_t) - Q~*(t, s_t, a)`` with equality when the continuation is the
planner's.  We minimize the negative log of eq. (loss), ``mean_p log(1 + exp(-D_p r~ / tau_T))``
(temperature :data:`PLAN_TEMPERATURE`) within ``|r~| <= 1`` by L-BFGS-B, re-plan the
continuations under the new r~, add the pairs not yet there, and repeat (at most ``rounds``
times): the pairs grow like cutting planes until the planner's continuations are among them.

Every fit reports the *exact* margin, recomputed without the solver by backward induction of
the surrogate MDP (:func:`rt.tabular.existence.exact_margin`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rt.tabular.existence import _separate_mask, exact_margin, solve_margin_lp
from rt.tabular.maxmargin import MaxMarginError, solve_logistic
from rt.tabular.mdp import MDP
from rt.tabular.surrogate import gamma_optimal_policy
from rt.tabular.trajectories import Trajectories

#: The r~ forms of a plan fit, by the name of :mod:`rt.tabular.tweak`'s parametrization.
PLAN_FORMS = {"stationary": "state", "time": "time"}
#: Temperature of the soft fit: the pair's logistic is ``sigmoid(D_p r~ / PLAN_TEMPERATURE)``
#: (in units of the box; utility gaps of order gamma^d need a sharp logistic).
PLAN_TEMPERATURE = 1e-2
#: A margin at or below this (units of the box) counts as "not separable".
PLAN_MARGIN_TOL = 1e-9


def check_deterministic(mdp: MDP, what: str) -> np.ndarray:
    """(S, A) next states of a deterministic ``mdp``; ``ValueError`` naming ``mdp.P`` and
    ``what`` otherwise."""
    P = mdp.dense_P()
    nxt = P.argmax(axis=2)
    if not np.all(np.take_along_axis(P, nxt[..., None], axis=2)[..., 0] == 1.0):
        s, a = (int(i) for i in np.argwhere(P.max(axis=2) < 1.0)[0])
        raise ValueError(
            f"mdp.P[s={s}, a={a}] is not one-hot: {what} needs deterministic transitions (a "
            "trajectory is then closed under its own actions)"
        )
    return nxt


@dataclass(frozen=True, eq=False)
class DataPlan:
    """The best trajectories of the data as a partial plan.

    Attributes
    ----------
    policy : (T, S) int, ``a_t`` at ``(t, s_t)`` of the chosen trajectories (0 elsewhere).
    where : (T, S) bool, the ``(t, s)`` they occupy (closed under ``policy``).
    chosen : indices into the buffer of the chosen trajectories.
    best_return : (n_starts,) their true returns.
    """

    policy: np.ndarray
    where: np.ndarray
    chosen: tuple[int, ...]
    best_return: np.ndarray

    def key(self) -> bytes:
        """Identifies the fit's input: the same key, the same LP."""
        return self.policy[self.where].tobytes() + np.flatnonzero(self.where).tobytes()


def data_plan(buffer: Trajectories, T: int, S: int, rank: int = 0) -> DataPlan | None:
    """:class:`DataPlan` of ``buffer``: per start state, its ``rank``-th best distinct
    trajectory (0: largest true return; equal state-action paths count once, ties by first
    index), taken in decreasing return, and a later one stops where it meets an already
    planned ``(t, s)`` (from there, deterministic dynamics follow the earlier plan).  None
    when no start state has that many distinct trajectories."""
    G = buffer.returns()[:, 0]
    order = np.lexsort((np.arange(buffer.K), -G))  # by return, then first index
    paths = np.hstack([buffer.states, buffer.actions])
    ranked: dict[int, list[int]] = {}
    seen_paths: dict[int, set[bytes]] = {}
    for k in order:
        s0 = int(buffer.states[k, 0])
        key = paths[k].tobytes()
        if key in seen_paths.setdefault(s0, set()):
            continue
        seen_paths[s0].add(key)
        ranked.setdefault(s0, []).append(int(k))
    chosen = [ks[rank] for ks in ranked.values() if len(ks) > rank]
    if not chosen:
        return None
    chosen.sort(key=lambda k: (-G[k], k))
    policy = np.zeros((T, S), dtype=np.int64)
    where = np.zeros((T, S), dtype=bool)
    for k in chosen:
        for t in range(T):
            s = int(buffer.states[k, t])
            if where[t, s]:
                break
            where[t, s] = True
            policy[t, s] = int(buffer.actions[k, t])
    return DataPlan(policy, where, tuple(chosen), G[chosen])


@dataclass(frozen=True, eq=False)
class PlanFit:
    """One plan fit in units of the box.

    Attributes
    ----------
    r : the fitted r~ with ``|r~|_inf <= 1``: (S,) for ``form="state"``, (T + 1, S) for
        ``"time"``.
    margin : the exact smallest action gap ``Q~*(t, s_t, a_t) - Q~*(t, s_t, a)`` on the plan
        (backward induction; ``inf`` when nothing is to be separated).
    solver_margin : the LP's ``m*`` (NaN for the soft fit).
    status : ``"optimal"`` (margin > 0) or ``"not_separable"``.
    n_rows : margin rows (LP) or ranked pairs (soft fit).
    """

    r: np.ndarray
    margin: float
    solver_margin: float
    status: str
    n_rows: int


def _check_form(param: str) -> str:
    if param not in PLAN_FORMS:
        raise ValueError(f"param = {param!r}: the plan losses take one of {tuple(PLAN_FORMS)}")
    return PLAN_FORMS[param]


def _status(margin: float) -> str:
    return "optimal" if margin > PLAN_MARGIN_TOL else "not_separable"


def fit_plan_margin(mdp: MDP, gamma: float, plan: DataPlan, param: str,
                    solver_options: dict | None = None) -> PlanFit:
    """The plan-margin LP of the module docstring (HiGHS), in units of the box.

    Raises :class:`~rt.tabular.maxmargin.MaxMarginError` naming the solver and the status for
    every outcome but ``optimal`` (:func:`rt.tabular.existence.solve_margin_lp`).
    """
    form = _check_form(param)
    sep = _separate_mask(mdp, plan.policy, plan.where, use_reward=False)
    if not sep.any():
        r = np.zeros((mdp.S,) if form == "state" else (mdp.T + 1, mdp.S))
        return PlanFit(r, float("inf"), float("inf"), "optimal", 0)
    r, m_star, _ = solve_margin_lp(mdp, gamma, plan.policy, plan.where, sep, form,
                                   solver_options=solver_options, what="plan-margin LP",
                                   error=MaxMarginError)
    r = np.clip(r, -1.0, 1.0)
    margin = exact_margin(mdp, r, gamma, plan.policy, sep, form)[0]
    return PlanFit(r, margin, m_star, _status(margin), int(sep.sum()))


def _path_features(nxt: np.ndarray, policy: np.ndarray, t: int, s: int, a: int, gamma: float,
                   form: str, S: int) -> np.ndarray:
    """Features of the path from ``(t, s)``: action ``a``, then ``policy``, to ``T``:
    ``sum_{k>=t} gamma^(k-t) e_{s_k}`` ((S,) for ``"state"``, ((T + 1) S,) for ``"time"``)."""
    T = policy.shape[0]
    phi = np.zeros(S if form == "state" else (T + 1) * S)
    w = 1.0
    for k in range(t, T + 1):
        phi[s if form == "state" else k * S + s] += w
        if k == T:
            break
        s = int(nxt[s, a if k == t else policy[k, s]])
        w *= gamma
    return phi


def plan_pairs(mdp: MDP, gamma: float, plan: DataPlan, continuation: np.ndarray, param: str,
               sep: np.ndarray | None = None) -> np.ndarray:
    """(P, d) rows ``phi(tau from (t, s_t)) - phi(a, then continuation)``, one per margin row
    ``(t, s_t, a)`` of the plan (``sep``, default the plan-margin LP's rows)."""
    form = _check_form(param)
    nxt = check_deterministic(mdp, "a plan loss")
    if sep is None:
        sep = _separate_mask(mdp, plan.policy, plan.where, use_reward=False)
    rows = []
    for t, s, a in np.argwhere(sep):
        good = _path_features(nxt, plan.policy, int(t), int(s), int(plan.policy[t, s]), gamma,
                              form, mdp.S)
        dev = _path_features(nxt, continuation, int(t), int(s), int(a), gamma, form, mdp.S)
        rows.append(good - dev)
    d = mdp.S if form == "state" else (mdp.T + 1) * mdp.S
    return np.array(rows).reshape(-1, d)


def fit_plan_logistic(mdp: MDP, gamma: float, plan: DataPlan, param: str, *,
                      w0: np.ndarray | None = None, maxiter: int = 200,
                      rounds: int = 10) -> PlanFit:
    """The soft plan fit of the module docstring: the logistic loss (eq. (loss)) on the pairs
    (``tau``'s suffix, a one-step deviation and the planner's continuation), in the box
    ``|r~| <= 1``, the pairs re-planned and grown for at most ``rounds`` rounds.

    ``w0`` (shaped like r~, units of the box): the start of L-BFGS-B (warm start across the
    iterations of Algorithm 1).
    """
    form = _check_form(param)
    shape = (mdp.S,) if form == "state" else (mdp.T + 1, mdp.S)
    sep = _separate_mask(mdp, plan.policy, plan.where, use_reward=False)
    if not sep.any():
        return PlanFit(np.zeros(shape), float("inf"), float("nan"), "optimal", 0)
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 1:
        raise ValueError(f"rounds = {rounds!r}, expected an integer >= 1")
    x = np.zeros(int(np.prod(shape))) if w0 is None else np.clip(
        np.nan_to_num(np.asarray(w0, float).ravel()), -1.0, 1.0)
    D = np.zeros((0, x.size))
    for _ in range(rounds):
        cont = gamma_optimal_policy(mdp, _planner(x.reshape(shape), mdp.T), gamma)
        new = plan_pairs(mdp, gamma, plan, cont, param, sep)
        D_all = np.unique(np.vstack([D, new]), axis=0)
        if D_all.shape[0] == D.shape[0]:
            break  # the planner's continuations are all among the pairs
        D = D_all
        x, _ = solve_logistic(D / PLAN_TEMPERATURE, w0=x, maxiter=maxiter, bound=1.0)
    r = x.reshape(shape)
    margin = exact_margin(mdp, r, gamma, plan.policy, sep, form)[0]
    return PlanFit(r, margin, float("nan"), _status(margin), int(D.shape[0]))


def _planner(r: np.ndarray, T: int) -> np.ndarray:
    """(T + 1, S) the planner's reward for r~ (S,) or (T + 1, S)."""
    return np.broadcast_to(r, (T + 1, r.shape[-1])).copy() if r.ndim == 1 else r
