"""Does a *stationary* surrogate reward r~ exist?  An exact LP over the model.

The Remark on the tabular case (paper, Sec. 4) and Algorithm 1 learn a **stationary** state
reward ``r~(s)``: a trajectory's utility is ``sum_{t=0}^{T} gamma^t r~(s_t)`` (features
``phi(tau) = sum_t gamma^t e_{s_t}``, terminal state included).  Theorems 1 and 2 only show
that a *time-dependent* ``r~(s, t)`` exists (Remark "non-stationary").  For a known model this
module decides exactly whether a stationary one exists for a given ``gamma`` and a given
total-reward-optimal policy ``pi*``, and the smallest box ``|r~|_inf <= B`` that allows it
(a result the paper does not have).

Conditions (all linear in r~)
-----------------------------
With the conventions of :mod:`rt.tabular.mdp`, the surrogate MDP has ``R[t, s, a] = r~(s)``
and ``R_T = r~`` (``form="state"``, the paper's Remark), or ``R[t, s, a] = r~(s, a)`` and
``R_T = 0`` (``form="state_action"``, a variant), or a time-dependent ``R[t, s, a] = r~(t, s)``
and ``R_T = r~(T, .)`` (``form="time"``, the ``time`` parametrization of
:mod:`rt.tabular.tweak`; Theorems 1-2 say one exists at every gamma in (0, 1), this LP gives its
largest margin in the box).  ``pi*`` is gamma-optimal under r~ *with
margin m* at ``(t, s)`` when ``Q~*[t, s, pi*(t, s)] - Q~*[t, s, a] >= m`` for every action
``a != pi*(t, s)``, where ``Q~*`` is the optimal gamma-discounted action value of the
surrogate.  Actions *identical* to ``pi*(t, s)`` (same row ``P[s, a]`` and same true reward
``R[t, s, a]``) are exempt: picking one changes nothing.

``states="all"``: the condition at every ``(t, s)``; then ``V~* = V~^{pi*}``, which is linear in
r~ (``V_T = r~``, ``V_t = r~ + gamma P_{pi*_t} V_{t+1}``), and the conditions read
``gamma (P[s, pi*] - P[s, a]) V_{t+1} >= m`` (state form: the ``r~(s)`` terms cancel).

``states="reachable"`` (the default): the condition only at the ``(t, s)`` that ``pi*``
reaches from ``mu`` with positive probability.  This is what the gamma-agent's *total reward*
needs: with margin m > 0 it follows ``pi*`` on every reachable ``(t, s)`` and earns ``v_1^*``.
``Q~*`` off the path is no longer ``Q~^{pi*}``; the LP uses value variables ``W`` (T + 1, S)::

    W_T = r~_T;   W_t(s) >= r~(s, a) + gamma P[s, a] W_{t+1}           for all t, s, a
    W_t(s)  = r~(s, pi*) + gamma P[s, pi*] W_{t+1}                     at reachable (t, s)
    W_t(s) >= r~(s, a) + gamma P[s, a] W_{t+1} + m     for a != pi*, at reachable (t, s)

The first rows make ``W >= V~*`` everywhere; with the second, ``W = V~^{pi*} = V~*`` on the
reachable set (by induction from ``t = T``), so the third is exactly the margin condition on
``Q~*``; conversely ``W = V~*`` satisfies all rows.  For ``states="all"`` the same program
with the equality rows at every ``(t, s)`` is the linear condition above.

``separate="suboptimal"`` (with ``states="all"`` only) drops the margin rows of actions that
are themselves total-reward optimal at ``(t, s)`` (ties of ``pi*``): ``pi*`` must still be
gamma-optimal, but may tie with them; every gamma-optimal action is then total-optimal at
every ``(t, s)``, so every gamma-optimal policy earns ``v_1^*``.  (On the reachable set alone
this would not suffice: a tied action leads off the constrained path.)

Existence and the smallest box
------------------------------
The program is homogeneous in (r~, W, m), so we solve ``max m  s.t.  |r~|_inf <= 1`` (an LP,
HiGHS through cvxpy).  A stationary r~ exists iff ``m* > margin_tol``; the smallest box for
margin 1 is ``B_min = 1 / m*`` and ``r~ / m*`` attains it (``inf`` and None when none exists).
At ``gamma = 0`` the state form is infeasible (``Q~[t, s, a] = r~(s)`` for every ``a``; the
paper's gamma = 0 Proposition), whenever some non-identical action must be separated.

Exact check
-----------
Every positive answer is re-checked without the LP: backward induction of the surrogate MDP
with reward ``r~`` at ``gamma`` (:func:`~rt.tabular.solve.backward_induction`) gives the
achieved margin, which must reproduce ``m*`` (else :class:`ExistenceCheckError`), and the
gamma-agent's total reward (:func:`~rt.tabular.solve.total_reward_of_gamma_optimal`) must be
``v_1^*`` whenever the margin exceeds backward induction's tie tolerance.

Statuses and errors
-------------------
Bad input raises ``ValueError`` naming the field (``gamma`` outside [0, 1), ``policy`` of a
wrong shape or not total-reward optimal, ``states``, ``form``, ``bound``, ``margin_tol``).
The LP is always feasible (``r~ = 0, W = 0, m = 0``) and bounded when it has margin rows, so
every other outcome (infeasible or unbounded status, a solver failure, a status cvxpy cannot
unpack such as HiGHS's ``UNKNOWN``, ``user_limit``, an inaccurate solution) raises
:class:`ExistenceError` naming the solver and the status (:func:`solve_margin_lp`).  A box
``bound`` too small is a result flag (:attr:`ExistenceResult.within_bound`), as is non-existence
(``exists = False``).  Without any margin row (one action, or only identical ones) every r~
works: ``status = "trivial"``, ``margin = inf``, ``B_min = 0``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp

from rt.tabular.highs import quiet_highs
from rt.tabular.lazy import lazy_import
from rt.tabular.maxmargin import _check_status, _solve
from rt.tabular.mdp import MDP, check_gamma
from rt.tabular.solve import (
    TIE_RTOL,
    as_stochastic,
    backward_induction,
    check_memory,
    policy_value,
    tie_tolerance,
    total_reward_of_gamma_optimal,
)

cp = lazy_import("cvxpy")  # imported on first use (rt.tabular.lazy)

States = Literal["reachable", "all"]
Form = Literal["state", "state_action", "time"]
Separate = Literal["all", "suboptimal"]

#: Default threshold: a margin ``m* <= MARGIN_TOL`` (with ``|r~|_inf <= 1``) means "none".
MARGIN_TOL = 1e-9
#: HiGHS options: tighter than the defaults (1e-7), margins of order 1e-6 matter here.
HIGHS_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
#: Allowed gap between the LP's ``m*`` and the margin recomputed by backward induction.
CHECK_ATOL = 1e-7
CHECK_RTOL = 1e-6


class ExistenceError(RuntimeError):
    """The LP solver did not return an optimal solution (solver and status in the message)."""


class ExistenceCheckError(RuntimeError):
    """The LP's answer is not reproduced by the exact backward-induction check."""


@dataclass(frozen=True, eq=False)
class ExistenceResult:
    """Result of :func:`stationary_reward_exists`.

    Attributes
    ----------
    exists : whether a stationary r~ makes ``policy`` gamma-optimal with a positive margin.
    margin : ``m*``, the largest margin with ``|r~|_inf <= 1`` (``inf`` when trivial, 0 when
        none).
    B_min : the smallest ``B`` such that some r~ with ``|r~|_inf <= B`` has margin 1,
        ``1 / m*`` (``inf`` when none exists, 0 when trivial).
    r_tilde : that r~ (margin 1, ``|r~|_inf = B_min``): (S,) for ``form="state"``, (S, A) for
        ``form="state_action"``; None when none exists.
    status : cvxpy's status (``"optimal"``), or ``"trivial"`` (no margin row).
    gamma : the discount.
    n_constraints : number of margin rows (``(t, s, a)`` with ``a`` to be separated).
    states, form : as asked.
    achieved_margin : margin of ``r_tilde`` recomputed by backward induction (about 1; NaN
        when none exists).
    total_reward : ``v_1`` of the gamma-agent planning with ``r_tilde`` (greedy tie rule),
        NaN when none exists.
    v_star : the optimal total reward ``v_1^*`` from ``mu``.
    verified : the exact check confirmed the margin *and* ``total_reward == v_star`` (False
        only if the margin is below backward induction's tie tolerance, or none exists).
    bound : the box asked about, or None.
    within_bound : ``B_min <= bound`` (None when no bound was given).
    """

    exists: bool
    margin: float
    B_min: float
    r_tilde: np.ndarray | None
    status: str
    gamma: float
    n_constraints: int
    states: str
    form: str
    achieved_margin: float
    total_reward: float
    v_star: float
    verified: bool
    bound: float | None = None
    within_bound: bool | None = None


def _check_policy(mdp: MDP, policy: np.ndarray | None, states: str) -> np.ndarray:
    """(T, S) int: ``policy`` validated as deterministic and total-reward optimal."""
    opt = backward_induction(mdp, 1.0)
    if policy is None:
        return opt.policy
    pi = np.asarray(policy)
    if pi.shape not in ((mdp.S,), (mdp.T, mdp.S)):
        raise ValueError(
            f"policy has shape {pi.shape}, expected deterministic actions (T, S) = "
            f"{(mdp.T, mdp.S)} or (S,) = {(mdp.S,)}"
        )
    probs = as_stochastic(mdp, pi, kind="actions")  # validates dtype and range
    pi = np.argmax(probs, axis=2)
    v = policy_value(mdp, pi, 1.0)
    v_star = opt.value()
    tol = TIE_RTOL * max(1.0, abs(v_star))
    if v < v_star - tol:
        raise ValueError(
            f"policy has total reward {v:.12g} from mu, expected the optimal v_1^* = "
            f"{v_star:.12g}: policy is not total-reward optimal"
        )
    if states == "all":
        q = np.take_along_axis(opt.Q, pi[:, :, None], axis=2)[:, :, 0]
        bad = q < opt.V[:-1] - tie_tolerance(opt.Q)[:, :, 0]
        if bad.any():
            t, s = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"policy[t={t}, s={s}] = {pi[t, s]} is not total-reward optimal there "
                f"(Q = {q[t, s]:.12g} < V = {opt.V[t, s]:.12g}); states='all' needs a policy "
                "optimal at every (t, s)"
            )
    return pi


def reachable_mask(mdp: MDP, policy: np.ndarray) -> np.ndarray:
    """(T, S) bool: ``(t, s)`` reached by the deterministic ``policy`` (T, S) from ``mu``.

    Exact (on the support of ``P``, no rounding): ``s`` with ``mu(s) > 0`` at ``t = 0``, then
    every ``s'`` with ``P[s, policy[t, s], s'] > 0`` from a reached ``s``.
    """
    P = mdp.dense_P()
    out = np.zeros((mdp.T, mdp.S), dtype=bool)
    cur = mdp.mu > 0
    for t in range(mdp.T):
        out[t] = cur
        nxt = P[np.flatnonzero(cur), policy[t, cur], :] > 0
        cur = nxt.any(axis=0)
    return out


def _separate_mask(mdp: MDP, policy: np.ndarray, where: np.ndarray,
                   use_reward: bool = True) -> np.ndarray:
    """(T, S, A) bool: the actions to separate from ``policy`` at the ``where`` (t, s).

    Every ``a != policy[t, s]`` except those identical to it (same ``P[s, a]`` and, with
    ``use_reward``, same true ``R[t, s, a]``; a learner that does not know ``R`` passes
    False: with a state or time r~ two actions with the same ``P[s, a]`` always tie).
    """
    P = mdp.dense_P()
    T, S, A = mdp.T, mdp.S, mdp.A
    same_P = np.all(P[:, :, None, :] == P[:, None, :, :], axis=3)  # (S, A, A)
    sep = np.zeros((T, S, A), dtype=bool)
    s_idx = np.arange(S)
    for t in range(T):
        pi = policy[t]
        identical = same_P[s_idx, pi, :]
        if use_reward:
            identical = identical & (mdp.R[t] == mdp.R[t, s_idx, pi][:, None])
        sep[t] = ~identical & where[t][:, None]
    return sep


def _build_lp(
    mdp: MDP, gamma: float, policy: np.ndarray, equal_at: np.ndarray, sep: np.ndarray, form: str
) -> tuple[sp.csr_array, sp.csr_array, int]:
    """Sparse rows ``A_ub x <= 0`` and ``A_eq x = 0`` over ``x = [r~, W (T + 1, S), m]``.

    ``r~`` is (S,) for ``form="state"``, (S, A) for ``"state_action"`` and (T + 1, S) for
    ``"time"`` (row T terminal), flattened row-major.  ``equal_at`` (T, S): the ``(t, s)``
    whose value row holds with equality for ``policy``; ``sep`` (T, S, A): the margin rows.
    """
    T, S, A = mdp.T, mdp.S, mdp.A
    n_r = {"state": S, "state_action": S * A, "time": (T + 1) * S}[form]
    n = n_r + (T + 1) * S + 1
    m_col = n - 1
    P2 = sp.csr_array(mdp.dense_P().reshape(S * A, S))
    s_of = np.repeat(np.arange(S), A)  # row k = s * A + a
    a_of = np.tile(np.arange(A), S)
    ub_blocks, eq_blocks = [], []
    for t in range(T):
        # row (s, a): r~(s[, a] | [t, s]) + gamma P[s, a] W_{t+1} - W_t(s)
        r_col = {"state": s_of, "state_action": s_of * A + a_of, "time": t * S + s_of}[form]
        rows = np.arange(S * A)
        block = sp.csr_array(
            (np.ones(S * A), (rows, r_col)), shape=(S * A, n)
        ) - sp.csr_array((np.ones(S * A), (rows, n_r + t * S + s_of)), shape=(S * A, n))
        Pw = sp.coo_array(P2)
        block = block + sp.csr_array(
            (gamma * Pw.data, (Pw.row, n_r + (t + 1) * S + Pw.col)), shape=(S * A, n)
        )
        block = sp.csr_array(block)
        is_pi = a_of == policy[t, s_of]
        eq_rows = np.flatnonzero(is_pi & equal_at[t, s_of])
        sep_rows = np.flatnonzero(sep[t].ravel())
        ub_blocks.append(block)  # W >= V~* everywhere
        eq_blocks.append(block[eq_rows])
        if sep_rows.size:
            mcol = sp.csr_array(
                (np.ones(sep_rows.size), (np.arange(sep_rows.size), np.full(sep_rows.size, m_col))),
                shape=(sep_rows.size, n),
            )
            ub_blocks.append(block[sep_rows] + mcol)
    # terminal: W_T = r~ (state form), r~(T, .) (time form) or 0 (state-action form)
    cols_W = n_r + T * S + np.arange(S)
    term = sp.csr_array((np.ones(S), (np.arange(S), cols_W)), shape=(S, n))
    if form in ("state", "time"):
        cols_r = np.arange(S) if form == "state" else T * S + np.arange(S)
        term = term - sp.csr_array((np.ones(S), (np.arange(S), cols_r)), shape=(S, n))
    eq_blocks.append(sp.csr_array(term))
    return sp.csr_array(sp.vstack(ub_blocks)), sp.csr_array(sp.vstack(eq_blocks)), n_r


def _surrogate(mdp: MDP, r: np.ndarray, form: str) -> MDP:
    kind = {"state": "state", "state_action": "state_action", "time": "time_state"}[form]
    return mdp.with_reward(r, reward_kind=kind)


def exact_margin(
    mdp: MDP, r_tilde: np.ndarray, gamma: float, policy: np.ndarray, sep: np.ndarray,
    form: str = "state",
) -> tuple[float, MDP]:
    """``min Q~*[t, s, pi*] - Q~*[t, s, a]`` over the ``sep`` (T, S, A) rows, by backward
    induction of the surrogate MDP with reward ``r_tilde`` at ``gamma`` (no LP); ``inf`` if
    ``sep`` is empty.  Returns ``(margin, surrogate MDP)``."""
    sur = _surrogate(mdp, r_tilde, form)
    Q = backward_induction(sur, gamma).Q
    q_pi = np.take_along_axis(Q, policy[:, :, None], axis=2)
    gaps = np.where(sep, q_pi - Q, np.inf)
    return float(gaps.min()) if sep.any() else float("inf"), sur


def solve_margin_lp(
    mdp: MDP,
    gamma: float,
    policy: np.ndarray,
    equal_at: np.ndarray,
    sep: np.ndarray,
    form: str,
    *,
    solver_options: dict | None = None,
    what: str = "existence LP",
    error: type[Exception] = ExistenceError,
) -> tuple[np.ndarray, float, str]:
    """``max m`` over the rows of the module docstring with ``|r~|_inf <= 1`` (HiGHS).

    Parameters
    ----------
    mdp, gamma : the model ``P`` the planner uses and its discount (the true reward enters
        only through ``sep``'s exemption of identical actions).
    policy : (T, S) actions; read only where ``equal_at`` or ``sep`` holds.
    equal_at : (T, S) bool, the ``(t, s)`` whose value ``W_t(s)`` is that of ``policy``.
    sep : (T, S, A) bool, the margin rows ``W_t(s) >= Q_W(t, s, a) + m``.  For the margin to
        be the gamma-optimality margin of ``policy``, ``equal_at`` must be closed under
        ``policy``'s transitions (the reachable set of a policy, or a trajectory of a
        deterministic MDP).
    form : ``"state"`` (S,), ``"state_action"`` (S, A) or ``"time"`` (T + 1, S).
    solver_options : HiGHS options (default :data:`HIGHS_OPTIONS`, tight absolute
        tolerances; the LP is in units of the box, so they do not depend on any bound).
    what, error : the problem's name and the exception class for a failure.

    Returns
    -------
    ``(r~ shaped by form, m*, status)``; ``m*`` is the margin at ``|r~|_inf <= 1``.

    Raises
    ------
    error
        For every solver outcome but ``optimal``: cvxpy's ``SolverError``, a status cvxpy cannot
        unpack (HiGHS's ``UNKNOWN``: a plain ``ValueError`` "Cannot unpack invalid solution"),
        ``infeasible`` / ``unbounded`` (impossible for a correct model: ``r~ = 0`` is
        feasible, the box bounds ``m``), ``user_limit``, ``optimal_inaccurate``, ...
    """
    T, S, A = mdp.T, mdp.S, mdp.A
    r_shape = {"state": (S,), "state_action": (S, A), "time": (T + 1, S)}[form]
    A_ub, A_eq, n_r = _build_lp(mdp, gamma, policy, equal_at, sep, form)
    x = cp.Variable(A_ub.shape[1])
    cons = [A_ub @ x <= 0, A_eq @ x == 0, x[:n_r] <= 1, x[:n_r] >= -1]
    prob = cp.Problem(cp.Maximize(x[-1]), cons)
    quiet_highs()
    opts = HIGHS_OPTIONS if solver_options is None else solver_options
    what = f"{what} at gamma = {gamma!r}"
    _solve(prob, "HIGHS", what, opts, error=error)
    status = _check_status(prob, "HIGHS", False, what, error=error)
    r = np.asarray(x.value[:n_r], dtype=float).reshape(r_shape)
    return r, float(x.value[-1]), status


def stationary_reward_exists(
    mdp: MDP,
    gamma: float,
    policy: np.ndarray | None = None,
    *,
    states: States = "reachable",
    form: Form = "state",
    separate: Separate = "all",
    margin_tol: float = MARGIN_TOL,
    bound: float | None = None,
    solver_options: dict | None = None,
) -> ExistenceResult:
    """Decide exactly whether a stationary r~ makes ``policy`` gamma-optimal with a margin.

    The Remark on the tabular case / Algorithm 1 (paper, Sec. 4) learn a stationary ``r~(s)``;
    this solves the LP of the module docstring, ``max m  s.t.  |r~|_inf <= 1``, and checks a
    positive answer by exact backward induction.

    Parameters
    ----------
    mdp : the MDP (true reward ``R`` (T, S, A), ``R_T`` (S,), dynamics ``P`` (S, A, S)).
    gamma : the agent's discount, in [0, 1).
    policy : (T, S) (or stationary (S,)) deterministic total-reward-optimal actions ``pi*``;
        default :func:`~rt.tabular.solve.backward_induction`'s greedy policy at gamma = 1.
    states : ``"reachable"`` (margin at the ``(t, s)`` that ``pi*`` reaches from ``mu``; what
        the gamma-agent's total reward needs) or ``"all"`` (at every ``(t, s)``, stronger).
    form : ``"state"`` (``r~(s)`` (S,), terminal ``r~(s_T)`` included: the paper's Remark) or
        ``"state_action"`` (``r~(s, a)`` (S, A), no terminal reward; a variant).
    separate : ``"all"`` (margin against every non-identical action) or ``"suboptimal"``
        (only against total-suboptimal ones; needs ``states="all"``; module docstring).
    margin_tol : ``m* <= margin_tol`` (with ``|r~|_inf <= 1``) counts as "no r~ exists".
    bound : optional box ``B``; :attr:`ExistenceResult.within_bound` says if ``B >= B_min``.
    solver_options : HiGHS options (default :data:`HIGHS_OPTIONS`).

    Returns
    -------
    ExistenceResult

    Raises
    ------
    ValueError
        For a bad ``gamma``, ``policy``, ``states``, ``form``, ``separate``, ``margin_tol`` or
        ``bound``.
    ExistenceError
        When HiGHS fails or returns a status other than optimal.
    ExistenceCheckError
        When backward induction on the returned r~ does not reproduce the LP's margin, or the
        gamma-agent on it does not earn ``v_1^*`` although the margin is above the ties.
    """
    g = check_gamma(gamma)
    if g >= 1.0:
        raise ValueError(f"gamma = {gamma!r}, expected a value in [0, 1) (gamma = 1 needs no r~)")
    if states not in ("reachable", "all"):
        raise ValueError(f"states = {states!r}, expected 'reachable' or 'all'")
    if form not in ("state", "state_action", "time"):
        raise ValueError(f"form = {form!r}, expected 'state', 'state_action' or 'time'")
    if separate not in ("all", "suboptimal"):
        raise ValueError(f"separate = {separate!r}, expected 'all' or 'suboptimal'")
    if separate == "suboptimal" and states != "all":
        raise ValueError(
            "separate = 'suboptimal' needs states = 'all' (off the path of pi* a tied action "
            "leads to states without constraints)"
        )
    if isinstance(margin_tol, bool) or not (
        isinstance(margin_tol, (int, float, np.floating)) and 0 <= margin_tol < 1
    ):
        raise ValueError(f"margin_tol = {margin_tol!r}, expected a number in [0, 1)")
    if bound is not None and (
        isinstance(bound, bool) or not isinstance(bound, (int, float, np.number))
        or not (np.isfinite(bound) and bound > 0)
    ):
        raise ValueError(f"bound = {bound!r}, expected a finite number > 0 (or None)")
    T, S, A = mdp.T, mdp.S, mdp.A
    check_memory("the existence LP", mdp, 8.0 * (S * A * S + 6 * T * S * A * (S + 3)))
    pi = _check_policy(mdp, policy, states)
    v_star = float(mdp.mu @ backward_induction(mdp, 1.0).V[0])
    where = reachable_mask(mdp, pi) if states == "reachable" else np.ones((T, S), dtype=bool)
    sep = _separate_mask(mdp, pi, where)
    if separate == "suboptimal":
        sep &= ~backward_induction(mdp, 1.0).optimal_actions()
    n_cons = int(sep.sum())
    r_shape = {"state": (S,), "state_action": (S, A), "time": (T + 1, S)}[form]

    def result(**kw) -> ExistenceResult:
        B_min = kw["B_min"]
        within = None if bound is None else bool(B_min <= float(bound))
        return ExistenceResult(gamma=g, n_constraints=n_cons, states=states, form=form,
                               v_star=v_star, bound=None if bound is None else float(bound),
                               within_bound=within, **kw)

    if n_cons == 0:
        r0 = np.zeros(r_shape)
        total = total_reward_of_gamma_optimal(mdp, g, surrogate=_surrogate(mdp, r0, form))
        return result(exists=True, margin=float("inf"), B_min=0.0, r_tilde=r0, status="trivial",
                      achieved_margin=float("inf"), total_reward=total,
                      verified=bool(abs(total - v_star) <= TIE_RTOL * max(1.0, abs(v_star))))

    r_lp, m_star, status = solve_margin_lp(mdp, g, pi, where, sep, form,
                                           solver_options=solver_options)
    if not m_star > margin_tol:
        return result(exists=False, margin=m_star if m_star > 0 else 0.0, B_min=float("inf"),
                      r_tilde=None, status=status, achieved_margin=float("nan"),
                      total_reward=float("nan"), verified=False)
    scale = float(np.abs(r_lp).max())
    r_unit = r_lp / scale  # |r~|_inf = 1 exactly (scale ~ 1 at the optimum)
    # the exact check, independent of the LP
    achieved, _ = exact_margin(mdp, r_unit, g, pi, sep, form)
    if abs(achieved - m_star) > CHECK_ATOL + CHECK_RTOL * m_star:
        raise ExistenceCheckError(
            f"the existence LP at gamma = {g!r} reports margin m* = {m_star:.6g}, but backward "
            f"induction on its r~ gives {achieved:.6g} (|r~|_inf = 1): the LP's answer is "
            "inconsistent (numerical limits of the solver?)"
        )
    B_min = 1.0 / m_star
    r_tilde = r_unit * B_min
    margin1, sur = exact_margin(mdp, r_tilde, g, pi, sep, form)
    total = total_reward_of_gamma_optimal(mdp, g, surrogate=sur)
    ok = abs(total - v_star) <= TIE_RTOL * max(1.0, abs(v_star)) * (T + 1)
    above_ties = margin1 > 2 * TIE_RTOL * max(1.0, (T + 1) * B_min)
    if above_ties and not ok:
        raise ExistenceCheckError(
            f"at gamma = {g!r} the gamma-agent on the LP's r~ (margin {margin1:.6g}) earns "
            f"total reward {total:.12g}, expected v_1^* = {v_star:.12g}"
        )
    return result(exists=True, margin=m_star, B_min=B_min, r_tilde=r_tilde, status=status,
                  achieved_margin=margin1, total_reward=total, verified=bool(ok))


def existence_set(
    mdp: MDP, gammas: Iterable[float], policy: np.ndarray | None = None, **kwargs
) -> list[ExistenceResult]:
    """:func:`stationary_reward_exists` at each gamma of ``gammas`` (same ``policy`` and
    keyword options); the set of gammas with ``exists`` is where a stationary r~ exists."""
    gs = list(gammas)
    if not gs:
        raise ValueError("gammas is empty, expected at least one discount in [0, 1)")
    return [stationary_reward_exists(mdp, g, policy, **kwargs) for g in gs]
