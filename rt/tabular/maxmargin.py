"""Learning r~ from ranked sub-trajectories: the max-margin separator (cvxpy) and the paper's
logistic ranking loss (paper, Sec. 4: eq. (loss), Remark "tabular", eq. (diff objective)).

Given ranked pairs ``R(tau_i^n) > R(tau_j^m)`` (:func:`rt.tabular.trajectories.make_pairs`),
each pair is a row ``D_p = phi(tau_i^n) - phi(tau_j^m)`` of feature differences
(:func:`rt.tabular.trajectories.pair_differences`); r~ ranks the pair when ``D_p w > 0``.

Problems solved (:func:`max_margin`)
------------------------------------
* ``norm="linf"`` (an LP, solved by HiGHS): ``max t  s.t.  D w >= t,  |w|_inf <= B``.
* ``norm="l2"`` (an SOCP, Clarabel): ``max t  s.t.  D w >= t,  ||w||_2 <= B``.
* ``norm="l2_qp"`` (the hard-margin SVM, a QP, Clarabel): ``min ||w||^2  s.t.  D w >= 1``;
  the solution is rescaled to ``||w||_2 = B``, its margin is ``B / ||w_qp||``.  The same
  direction as ``"l2"`` (when separable), infeasible when the pairs are not separable.

Parametrization of a time-dependent r~ (T + 1, S): ``"u"`` (the default for gamma > 0)
substitutes ``u(s, t) = gamma^t r~(s, t)`` (see :func:`~rt.tabular.trajectories.pair_differences`):
the box ``|u| <= B`` and the same-start constraints do not depend on gamma, so the LP is well
conditioned even at gamma = 0.1, where the box ``|r~| <= 1`` gives margins of order
``gamma^T``; ``r~ = u / gamma^t`` is recovered by :attr:`MarginResult.r_tilde`.  At gamma = 0,
``u`` carries no information past ``t = 0`` and the direct ``"r"`` parametrization is used
(features ``phi(tau^n) = e_(n, s_n)``).  A stationary r~ (S,) always uses ``"r"``.
:attr:`MarginResult.margin` is measured in the parametrization solved.

Ties ``R_i = R_j`` (pairs flagged ``tie``): skipped by default (``ties="skip"``), or
constrained to equal utility ``D_p w = 0`` (``ties="equal"``; ``r~ = 0`` stays feasible).

The bound ``B`` is a scale, not a tolerance: every problem is solved in units of ``B``
(``w = B x`` with ``|x| <= 1``, the fixed entries divided by ``B``), so the solver sees the same
problem at every ``B`` and the result at ``B`` is ``B`` times the result at 1 (the solvers'
tolerances are absolute: HiGHS's 1e-7 used to swallow the margins of a box of 1e-6, and a box
of 1e15 came back 'unbounded').  ``margin_tol`` is in units of ``B`` too.

Statuses
--------
``optimal`` -> a result.  A margin ``<= margin_tol * B`` (the pairs are not strictly separable,
e.g. the gamma = 0 Proposition) is a **result flag**: ``separable = False``, with the pairs in
the support of the LP dual in ``conflicting_pairs`` (a certificate: a convex combination of
their rows is ~0).  The hard-margin QP being infeasible is the same flag.  Every other status
(infeasible or unbounded LP/SOCP, which cannot happen for a correct model, ``user_limit``,
``solver_error``, a status cvxpy cannot unpack such as HiGHS's ``UNKNOWN``, and
``optimal_inaccurate`` unless ``allow_inaccurate=True``) raises :class:`MaxMarginError`
naming the solver and the status.

The logistic ranking loss (:func:`fit_logistic`)
------------------------------------------------
Eq. (loss) is the probability that r~ orders the pair correctly; we minimize its negative
log, the logistic (softplus) loss ``mean_p log(1 + exp(-D_p w))``, over a linear r~ with
scipy's L-BFGS and the analytic gradient ``-D^T sigmoid(-D w) / P``.  On separable pairs the
loss has no minimizer; the direction ``w / ||w||`` tends to the L2 max-margin direction
(Soudry et al., 2018), which :mod:`tests.test_maxmargin` checks.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.optimize
import scipy.sparse as sp
from scipy.special import expit

from rt.tabular.highs import quiet_highs
from rt.tabular.lazy import lazy_import
from rt.tabular.mdp import _finite_or_raise, check_finite, check_gamma, real_array
from rt.tabular.trajectories import Pairs, Trajectories, discounted_utility, pair_differences

cp = lazy_import("cvxpy")  # imported on first use (rt.tabular.lazy)

Norm = Literal["linf", "l2", "l2_qp"]
Parametrization = Literal["auto", "r", "u"]

#: Default cvxpy solver per problem form.
DEFAULT_SOLVER: dict[str, str] = {"linf": "HIGHS", "l2": "CLARABEL", "l2_qp": "CLARABEL"}

#: A margin at or below this (in units of the bound) counts as "not strictly separable".
MARGIN_TOL = 1e-9


class MaxMarginError(RuntimeError):
    """The solver did not return an optimal solution (status and solver in the message)."""


def resolve_parametrization(param: Parametrization, gamma: float, time_dependent: bool) -> str:
    """``"auto"`` -> ``"u"`` for a time-dependent r~ with gamma > 0, else ``"r"``."""
    if param not in ("auto", "r", "u"):
        raise ValueError(f"parametrization = {param!r}, expected 'auto', 'r' or 'u'")
    if param == "auto":
        return "u" if time_dependent and gamma > 0 else "r"
    if param == "u" and not time_dependent:
        raise ValueError("parametrization = 'u' needs time_dependent = True")
    if param == "u" and gamma == 0:
        raise ValueError("parametrization = 'u' needs gamma > 0 (r~ = u / gamma^t)")
    return param


def u_to_r(u: np.ndarray, gamma: float) -> np.ndarray:
    """``r~(s, t) = u(s, t) / gamma^t`` for u (T + 1, S); raises if it overflows."""
    g = check_gamma(gamma)
    if g == 0:
        raise ValueError("gamma = 0: r~ = u / gamma^t is undefined, use the 'r' parametrization")
    scale = g ** -np.arange(u.shape[0], dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        r = u * scale[:, None]
    if not np.all(np.isfinite(r)):
        t = int(np.argwhere(~np.isfinite(r))[0][0])
        raise ValueError(
            f"r~ = u / gamma^t overflows at t={t} (gamma={g}, gamma^t={g**t:.3g}); use u instead"
        )
    return r


def r_to_u(r: np.ndarray, gamma: float) -> np.ndarray:
    """``u(s, t) = gamma^t r~(s, t)`` for r~ (T + 1, S)."""
    g = check_gamma(gamma)
    return r * (g ** np.arange(r.shape[0], dtype=float))[:, None]


def _real_sparse(name: str, x: sp.csr_array | np.ndarray) -> sp.csr_array:
    """``x`` as a float CSR array with finite entries (``ValueError`` naming ``name``)."""
    if sp.issparse(x):
        if np.issubdtype(x.dtype, np.complexfloating):
            raise ValueError(f"{name} has complex dtype {x.dtype}, expected real numbers")
        out = sp.csr_array(x, dtype=float)
    else:
        arr = real_array(name, x)
        if arr.ndim != 2:
            raise ValueError(f"{name} has shape {arr.shape}, expected a 2-d (P, d) matrix")
        out = sp.csr_array(arr)
    out.sum_duplicates()
    bad = ~np.isfinite(out.data)
    if bad.any():
        k = int(np.argmax(bad))
        row = int(np.searchsorted(out.indptr, k, side="right") - 1)
        raise ValueError(
            f"{name}[{row}, {int(out.indices[k])}] is {float(out.data[k])!r}, "
            "expected a finite number"
        )
    return out


# ---------------------------------------------------------------------------------- design
@dataclass(frozen=True, eq=False)
class Design:
    """The ranking problem as matrices.

    Attributes
    ----------
    D : csr (P, d), rows of the strictly ranked pairs.
    E : csr (Q, d), rows of the tied pairs (constrained to 0 when ``ties="equal"``).
    strict_index : (P,) indices into the original :class:`Pairs` of the rows of ``D``.
    shape : shape of r~, (S,) or (T + 1, S); ``d = prod(shape)``.
    gamma, parametrization, time_dependent : how the rows were built.
    """

    D: sp.csr_array
    E: sp.csr_array
    strict_index: np.ndarray
    shape: tuple[int, ...]
    gamma: float
    parametrization: str
    time_dependent: bool


def build_design(
    traj: Trajectories,
    pairs: Pairs,
    gamma: float,
    *,
    time_dependent: bool = True,
    parametrization: Parametrization = "auto",
) -> Design:
    """Feature-difference matrices of ``pairs`` in the chosen parametrization."""
    g = check_gamma(gamma)
    param = resolve_parametrization(parametrization, g, time_dependent)
    D_all = pair_differences(traj, pairs, g, time_dependent=time_dependent, parametrization=param)
    strict = np.flatnonzero(~pairs.tie)
    ties = np.flatnonzero(pairs.tie)
    shape = (traj.T + 1, traj.S) if time_dependent else (traj.S,)
    return Design(
        D=D_all[strict],
        E=D_all[ties],
        strict_index=strict,
        shape=shape,
        gamma=g,
        parametrization=param,
        time_dependent=time_dependent,
    )


# ---------------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class MarginResult:
    """Result of :func:`max_margin` / :func:`solve_max_margin`.

    Attributes
    ----------
    w : the solution in the solved parametrization, shaped like r~ ((S,) or (T + 1, S));
        ``u = gamma^t r~`` when ``parametrization == "u"``.
    margin : the optimal margin in that parametrization (``max t``; for ``l2_qp``
        ``B / ||w_qp||``); 0 when not separable.
    min_gap : ``min_p D_p w`` recomputed from the returned ``w`` (the achieved margin).
    separable : ``min_gap > margin_tol * bound``.
    conflicting_pairs : when not separable, the pair indices (into the ``Pairs`` given) in the
        support of the dual: a certificate that they cannot all be ranked; else empty.
    status, solver, norm : cvxpy's status string, the solver used, the norm.
    solve_time : wall seconds of ``problem.solve`` (cvxpy compilation included).
    solver_time : the solver's own time (``solver_stats.solve_time``), NaN if not reported.
    n_pairs, n_ties : strict pairs constrained; tied pairs constrained to equality.
    gamma, parametrization : as solved.
    """

    w: np.ndarray
    margin: float
    min_gap: float
    separable: bool
    conflicting_pairs: np.ndarray
    status: str
    solver: str
    norm: str
    solve_time: float
    solver_time: float
    n_pairs: int
    n_ties: int
    gamma: float
    parametrization: str
    bound: float = 1.0
    extra: dict = field(default_factory=dict)

    @property
    def r_tilde(self) -> np.ndarray:
        """r~ (S,) or (T + 1, S): ``w`` itself, or ``u / gamma^t`` (raises on overflow)."""
        return u_to_r(self.w, self.gamma) if self.parametrization == "u" else self.w.copy()

    @property
    def u(self) -> np.ndarray:
        """``u = gamma^t r~`` (T + 1, S) for a time-dependent r~ (``w`` in the 'u' case)."""
        if self.parametrization == "u":
            return self.w.copy()
        if self.w.ndim != 2:
            raise ValueError("u is defined for a time-dependent r~ (T + 1, S) only")
        return r_to_u(self.w, self.gamma)


def _check_status(prob: cp.Problem, solver: str, allow_inaccurate: bool,
                  what: str = "max-margin problem",
                  error: type[Exception] = MaxMarginError) -> str:
    """cvxpy's status of a solved ``prob``; every status but ``optimal`` (and, when allowed,
    ``optimal_inaccurate``) raises ``error`` naming ``solver`` and the status."""
    status = str(prob.status)
    if status == cp.OPTIMAL or (allow_inaccurate and status == cp.OPTIMAL_INACCURATE):
        return status
    raise error(
        f"solver {solver} returned status {status!r} for the {what} "
        + ("(pass allow_inaccurate=True to accept it)" if status == cp.OPTIMAL_INACCURATE
           else "(no optimal solution)")
    )


def _solve(prob: cp.Problem, solver: str, what: str, options: dict | None = None,
           error: type[Exception] = MaxMarginError) -> None:
    """``prob.solve(solver=solver, **options)`` with the solver's failures as
    :class:`MaxMarginError` naming ``solver`` and the status.

    cvxpy raises ``SolverError`` for its ``solver_error`` status, and a plain ``ValueError``
    ("Cannot unpack invalid solution: Solution(status=UNKNOWN, ...)") for a status it has no
    mapping for, such as HiGHS's ``kUnknown``; both become ``error`` (``MaxMarginError``).
    The statuses cvxpy does return are checked by the caller (:func:`_check_status`).
    """
    try:
        prob.solve(solver=solver, **(options or {}))
    except cp.error.SolverError as exc:
        raise error(
            f"solver {solver} returned status {cp.SOLVER_ERROR!r} for the {what}: "
            f"{' '.join(str(exc).split())}"
        ) from exc
    except ValueError as exc:
        text = str(exc)
        if "Cannot unpack invalid solution" not in text:
            raise
        found = re.search(r"status=([\w-]+)", text)
        status = found.group(1) if found else "unknown"
        raise error(
            f"solver {solver} returned status {status!r} for the {what} (no solution to "
            "unpack)"
        ) from exc


def solve_max_margin(
    D: sp.csr_array | np.ndarray,
    *,
    E: sp.csr_array | np.ndarray | None = None,
    norm: Norm = "linf",
    bound: float = 1.0,
    fixed_mask: np.ndarray | None = None,
    fixed_values: np.ndarray | None = None,
    solver: str | None = None,
    margin_tol: float = MARGIN_TOL,
    allow_inaccurate: bool = False,
    solver_options: dict | None = None,
) -> tuple[np.ndarray, dict]:
    """Solve the max-margin problem on raw rows ``D`` (P, d) (and equality rows ``E``).

    ``fixed_mask`` (d,) bool and ``fixed_values`` (d,): entries of ``w`` held at given values
    (not counted in the norm); only the free entries are variables.  Returns ``(w (d,), info)``
    where ``info`` has the keys of :class:`MarginResult` except ``w``, ``gamma`` and
    ``parametrization``.  See the module docstring for statuses.
    """
    D = _real_sparse("D", D)
    P, d = D.shape
    if P == 0:
        raise ValueError("D has 0 rows, expected at least one strictly ranked pair")
    if norm not in DEFAULT_SOLVER:
        raise ValueError(f"norm = {norm!r}, expected one of {list(DEFAULT_SOLVER)}")
    if not (bound > 0 and np.isfinite(bound)):
        raise ValueError(f"bound = {bound!r}, expected a finite number > 0")
    solver = DEFAULT_SOLVER[norm] if solver is None else str(solver).upper()
    if solver not in cp.installed_solvers():
        raise ValueError(
            f"solver = {solver!r} is not installed; installed: {cp.installed_solvers()}"
        )
    E = sp.csr_array((0, d)) if E is None else _real_sparse("E", E)
    if E.shape[1] != d:
        raise ValueError(f"E has {E.shape[1]} columns, expected d = {d}")
    mask = np.zeros(d, dtype=bool) if fixed_mask is None else np.asarray(fixed_mask, bool).ravel()
    if mask.shape != (d,):
        raise ValueError(f"fixed_mask has {mask.size} entries, expected d = {d}")
    vals = np.zeros(d) if fixed_values is None else real_array("fixed_values", fixed_values).ravel()
    if vals.shape != (d,):
        raise ValueError(f"fixed_values has {vals.size} entries, expected d = {d}")
    _finite_or_raise("fixed_values", vals)
    if norm == "l2_qp" and mask.any():
        raise ValueError("norm = 'l2_qp' does not support fixed entries (use 'l2')")
    free = np.flatnonzero(~mask)
    unit = vals / bound  # w / B, the fixed entries now, the free ones after the solve
    c_D = D[:, np.flatnonzero(mask)] @ unit[mask] if mask.any() else np.zeros(P)
    c_E = E[:, np.flatnonzero(mask)] @ unit[mask] if mask.any() else np.zeros(E.shape[0])
    Df, Ef = D[:, free], E[:, free]
    # In units of the bound: x = w[free] / B with |x| <= 1, margin t / B, c = D_fixed w / B.
    # The solvers' tolerances are absolute (HiGHS: 1e-7), so a box of 1e-6 drowned the margin
    # in them and one of 1e15 came back 'unbounded'; this way they see the same problem at
    # every B.
    x = cp.Variable(len(free))
    cons = []
    if norm == "l2_qp":  # homogeneous: the normalization D x >= 1 sets the scale, not B
        rank = Df @ x >= 1.0
        cons = [rank]
        if Ef.shape[0]:
            cons.append(Ef @ x == 0)
        prob = cp.Problem(cp.Minimize(cp.sum_squares(x)), cons)
    else:
        t = cp.Variable()
        rank = Df @ x + c_D >= t
        if norm == "linf":
            cons = [rank, x <= 1.0, x >= -1.0]
        else:
            cons = [rank, cp.norm(x, 2) <= 1.0]
        if Ef.shape[0]:
            cons.append(Ef @ x + c_E == 0)
        prob = cp.Problem(cp.Maximize(t), cons)
    if solver == "HIGHS":
        quiet_highs()
    t0 = time.perf_counter()
    _solve(prob, solver, "max-margin problem", solver_options)
    wall = time.perf_counter() - t0
    stats = prob.solver_stats
    solver_time = (
        float(stats.solve_time) if stats is not None and stats.solve_time else float("nan")
    )
    conflicting = np.empty(0, dtype=np.int64)
    if norm == "l2_qp" and str(prob.status) in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        status = str(prob.status)
        unit[free] = 0.0
        margin = 0.0
    else:
        status = _check_status(prob, solver, allow_inaccurate)
        xv = np.asarray(x.value, dtype=float)
        if norm == "l2_qp":
            nrm = float(np.linalg.norm(xv))
            unit[free] = xv * (1.0 / nrm)
            margin = bound / nrm
        else:
            unit[free] = xv
            margin = bound * float(t.value)
    w = bound * unit
    w[mask] = vals[mask]  # exactly as given
    unit_gap = float((D @ unit).min())
    min_gap = bound * unit_gap
    separable = unit_gap > margin_tol  # margin_tol is in units of the bound
    if not separable:
        margin = max(margin, 0.0) if norm != "l2_qp" else 0.0
        dual = rank.dual_value
        if dual is not None:
            dual = np.abs(np.asarray(dual, dtype=float).ravel())
            if dual.size == P and dual.max() > 0:
                conflicting = np.flatnonzero(dual > 1e-6 * dual.max())
    info = dict(
        margin=float(margin),
        min_gap=min_gap,
        separable=bool(separable),
        conflicting_pairs=conflicting,
        status=status,
        solver=solver,
        norm=norm,
        solve_time=wall,
        solver_time=solver_time,
        n_pairs=int(P),
        n_ties=int(E.shape[0]),
        bound=float(bound),
    )
    return w, info


def max_margin(
    traj: Trajectories,
    pairs: Pairs,
    gamma: float,
    *,
    time_dependent: bool = True,
    norm: Norm = "linf",
    parametrization: Parametrization = "auto",
    ties: Literal["skip", "equal"] = "skip",
    bound: float = 1.0,
    fixed_mask: np.ndarray | None = None,
    fixed_values: np.ndarray | None = None,
    solver: str | None = None,
    margin_tol: float = MARGIN_TOL,
    allow_inaccurate: bool = False,
    solver_options: dict | None = None,
) -> MarginResult:
    """The max-margin r~ that ranks ``pairs`` (Remark "tabular", eq. (diff objective)).

    Parameters
    ----------
    traj, pairs : trajectories and ranked pairs (:func:`~rt.tabular.trajectories.make_pairs`).
    gamma : the agent's discount in [0, 1].
    time_dependent : r~ (T + 1, S) (absolute time) if True, stationary r~ (S,) if False.
    norm : ``"linf"`` (LP), ``"l2"`` (SOCP) or ``"l2_qp"`` (hard-margin SVM).
    parametrization : ``"auto"``, ``"r"`` or ``"u"`` (see the module docstring).
    ties : ``"skip"`` ignores tied pairs; ``"equal"`` constrains them to equal utility.
    bound : the norm bound ``B`` on ``w`` (in the solved parametrization).
    fixed_mask, fixed_values : shaped like r~: entries of ``w`` held fixed (e.g. unvisited
        ``(t, s)`` set pessimistically to ``-bound``), in the solved parametrization.
    solver : cvxpy solver name; default HiGHS for ``linf``, Clarabel for ``l2`` / ``l2_qp``.
    margin_tol : margins at or below ``margin_tol * bound`` count as not separable.
    allow_inaccurate : accept ``optimal_inaccurate`` (e.g. SCS) instead of raising.
    solver_options : passed to ``problem.solve``.

    Returns
    -------
    MarginResult; raises :class:`MaxMarginError` on a non-optimal solver status.
    """
    if ties not in ("skip", "equal"):
        raise ValueError(f"ties = {ties!r}, expected 'skip' or 'equal'")
    des = build_design(
        traj, pairs, gamma, time_dependent=time_dependent, parametrization=parametrization
    )
    E = des.E if ties == "equal" else None
    for name, arr in (("fixed_mask", fixed_mask), ("fixed_values", fixed_values)):
        if arr is not None and np.shape(arr) != des.shape:
            raise ValueError(f"{name} has shape {np.shape(arr)}, expected r~'s shape {des.shape}")
    w, info = solve_max_margin(
        des.D,
        E=E,
        norm=norm,
        bound=bound,
        fixed_mask=fixed_mask,
        fixed_values=fixed_values,
        solver=solver,
        margin_tol=margin_tol,
        allow_inaccurate=allow_inaccurate,
        solver_options=solver_options,
    )
    info["conflicting_pairs"] = des.strict_index[info["conflicting_pairs"]]
    return MarginResult(
        w=w.reshape(des.shape), gamma=des.gamma, parametrization=des.parametrization, **info
    )


# ---------------------------------------------------------------------------------- logistic
def logistic_loss(
    w: np.ndarray, D: sp.csr_array, c: np.ndarray | float = 0.0
) -> tuple[float, np.ndarray]:
    """Negative log of eq. (loss), averaged: ``mean_p softplus(-(D_p w + c_p))`` and its gradient.

    Parameters
    ----------
    w : (d,) linear r~ (in the parametrization of ``D``).
    D : (P, d) feature differences of the ranked pairs.
    c : (P,) constant offsets (contributions of fixed entries), default 0.

    Returns
    -------
    (loss, grad (d,)); ``grad = -D^T sigmoid(-(D w + c)) / P``.
    """
    z = D @ w + c
    P = D.shape[0]
    loss = float(np.logaddexp(0.0, -z).sum() / P)
    grad = -(D.T @ expit(-z)) / P
    return loss, np.asarray(grad, dtype=float)


@dataclass(frozen=True, eq=False)
class LogisticResult:
    """Result of :func:`fit_logistic`.

    Attributes
    ----------
    w : the minimizer in the solved parametrization, shaped like r~.
    loss : final mean logistic loss.
    n_iter : L-BFGS iterations; ``converged`` and ``message`` from scipy.
    accuracy : fraction of the strict pairs ranked correctly (``D w > 0``).
    solve_time : wall seconds; n_pairs : strict pairs used; gamma, parametrization.
    direction_margin : ``min_p D_p w / ||w||_2``, the L2 margin of the normalized direction.
    """

    w: np.ndarray
    loss: float
    n_iter: int
    converged: bool
    message: str
    accuracy: float
    solve_time: float
    n_pairs: int
    gamma: float
    parametrization: str
    direction_margin: float = float("nan")

    @property
    def r_tilde(self) -> np.ndarray:
        """r~ (S,) or (T + 1, S), as :attr:`MarginResult.r_tilde`."""
        return u_to_r(self.w, self.gamma) if self.parametrization == "u" else self.w.copy()

    @property
    def direction(self) -> np.ndarray:
        """``w / ||w||_2`` (zeros if w = 0)."""
        nrm = np.linalg.norm(self.w)
        return self.w / nrm if nrm > 0 else np.zeros_like(self.w)


def solve_logistic(
    D: sp.csr_array | np.ndarray,
    *,
    w0: np.ndarray | None = None,
    maxiter: int = 1000,
    gtol: float = 1e-10,
    l2: float = 0.0,
    c: np.ndarray | float = 0.0,
    bound: float | None = None,
) -> tuple[np.ndarray, dict]:
    """Minimize ``mean softplus(-(D w + c)) + l2/2 ||w||^2`` by L-BFGS(-B) from ``w0`` (default 0).

    ``bound``: optional box ``|w_i| <= bound`` on every entry (L-BFGS-B's bounds; the paper's
    future work on reward clipping).  Without it, on separable rows ``||w||`` grows without
    limit and only the direction ``w / ||w||`` converges (Soudry et al., 2018).

    Returns ``(w (d,), info)`` with the keys of :class:`LogisticResult` except ``w``, ``gamma``
    and ``parametrization``, plus ``direction_margin = min_p D_p w / ||w||_2`` (the L2 margin
    of the normalized direction; NaN when ``w = 0``).
    """
    if bound is not None and (
        isinstance(bound, bool) or not (np.isfinite(float(bound)) and float(bound) > 0)
    ):
        raise ValueError(f"bound = {bound!r}, expected a finite number > 0 (or None)")
    D = _real_sparse("D", D)
    P, d = D.shape
    if P == 0:
        raise ValueError("D has 0 rows, expected at least one strictly ranked pair")
    if isinstance(maxiter, bool) or not isinstance(maxiter, (int, np.integer)) or maxiter < 1:
        raise ValueError(f"maxiter = {maxiter!r}, expected an integer >= 1")
    if not (check_finite("l2", l2) >= 0):
        raise ValueError(f"l2 = {l2!r}, expected a finite number >= 0")
    if not (check_finite("gtol", gtol) >= 0):
        raise ValueError(f"gtol = {gtol!r}, expected a finite number >= 0")
    x0 = np.zeros(d) if w0 is None else real_array("w0", w0).ravel()
    if x0.shape != (d,):
        raise ValueError(f"w0 has {x0.size} entries, expected d = {d}")
    _finite_or_raise("w0", x0)
    c_arr = real_array("c", c)
    if c_arr.shape not in ((), (P,)):
        raise ValueError(f"c has shape {c_arr.shape}, expected a scalar or (P,) = {(P,)}")
    _finite_or_raise("c", np.atleast_1d(c_arr))

    def fun(w: np.ndarray) -> tuple[float, np.ndarray]:
        f, g = logistic_loss(w, D, c)
        return f + 0.5 * l2 * float(w @ w), g + l2 * w

    t0 = time.perf_counter()
    res = scipy.optimize.minimize(
        fun,
        x0,
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": int(maxiter), "gtol": gtol, "ftol": 0.0, "maxfun": 20 * int(maxiter)},
        bounds=None if bound is None else [(-float(bound), float(bound))] * d,
    )
    wall = time.perf_counter() - t0
    w = np.asarray(res.x, dtype=float)
    z = D @ w + c
    nrm = float(np.linalg.norm(w))
    info = dict(
        loss=float(logistic_loss(w, D, c)[0]),
        n_iter=int(res.nit),
        converged=bool(res.success),
        message=str(res.message),
        accuracy=float(np.mean(z > 0)),
        solve_time=wall,
        n_pairs=int(P),
        direction_margin=float(np.min(z) / nrm) if nrm > 0 else float("nan"),
    )
    return w, info


def solve_box_qp(
    D: sp.csr_array | np.ndarray,
    *,
    bound: float | None = None,
    soft: float | None = None,
    solver: str = "CLARABEL",
    allow_inaccurate: bool = False,
) -> tuple[np.ndarray | None, dict]:
    """The hard-margin ranking QP (an SVM without bias) with an optional box on every entry.

    ``min ||w||_2^2  s.t.  D w >= 1  [and |w_i| <= bound]``, solved by Clarabel through cvxpy.
    Its solution, rescaled, is the L2 max-margin direction (when no box binds), the direction
    that the logistic loss tends to (Soudry et al., 2018).

    Returns ``(w (d,) or None, info)``; ``info["status"]`` is

    * ``"optimal"``: ``w`` ranks every row with gap >= 1; ``info["margin"] = 1 / ||w||_2``;
    * ``"not_separable"`` (a flag): ``D w >= 1`` is infeasible even without a box;
    * ``"box_too_small"`` (a flag): feasible without the box but not within ``|w| <= bound``;
    * ``"inaccurate"`` (a flag, only with ``soft``): the hard QP came back
      ``optimal_inaccurate`` or the solver failed on it (typically nearly infeasible); the
      soft QP is returned.

    ``w`` is None for both flags, unless ``soft = C > 0`` is given: then, for a flag, the
    soft-margin QP ``min ||w||^2 + C mean_p max(0, 1 - D_p w)`` (within the box) is solved
    instead and returned, with the flag kept in ``info["status"]`` (an r~ that does *not*
    rank every pair).  Any other solver status (or a solver failure) raises
    :class:`MaxMarginError` naming the solver and the status.

    The box reaches the solver only where it can bind: the QP is solved without it first and
    again within it when ``max |w| > bound``, and the soft QP (whose optimum has
    ``||w||^2 <= C``) gets it only when ``bound < sqrt(C)``.  A box far above the solution
    changes nothing, but Clarabel failed on it (``bound = 1e12`` against ``|w| ~ 300``).
    """
    D = _real_sparse("D", D)
    P, d = D.shape
    if P == 0:
        raise ValueError("D has 0 rows, expected at least one strictly ranked pair")
    if bound is not None and (
        isinstance(bound, bool) or not (np.isfinite(float(bound)) and float(bound) > 0)
    ):
        raise ValueError(f"bound = {bound!r}, expected a finite number > 0 (or None)")
    solver = str(solver).upper()
    if solver not in cp.installed_solvers():
        raise ValueError(
            f"solver = {solver!r} is not installed; installed: {cp.installed_solvers()}"
        )

    def attempt(box: float | None, hinge: float | None = None) -> tuple[str, np.ndarray | None]:
        x = cp.Variable(d)
        cons = [] if hinge else [D @ x >= 1.0]
        if box is not None:
            cons += [x <= box, x >= -box]
        obj = cp.sum_squares(x)
        if hinge:
            obj = obj + hinge * cp.sum(cp.pos(1.0 - D @ x)) / P
        prob = cp.Problem(cp.Minimize(obj), cons)
        what = "soft-margin ranking QP" if hinge else "ranking QP"
        try:
            _solve(prob, solver, what)
        except MaxMarginError:
            if soft and not hinge:
                return "inaccurate", None  # the hard QP failed: flag, soft fallback below
            raise
        status = str(prob.status)
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE) and not hinge:
            return "infeasible", None  # the soft QP is always feasible: an error below
        if status == cp.OPTIMAL_INACCURATE and not allow_inaccurate and soft and not hinge:
            return "inaccurate", None  # near-infeasible hard QP: flag, soft fallback below
        _check_status(prob, solver, allow_inaccurate, what)
        xv = np.asarray(x.value, dtype=float)
        # interior-point solutions sit within ~1e-6 of the box: project so |w| <= box exactly
        return status, xv if box is None else np.clip(xv, -box, box)

    box = None if bound is None else float(bound)
    t0 = time.perf_counter()
    # The box goes to the solver only where it binds: one far above the solution (1e12
    # against |w| ~ 300) made Clarabel fail, though it changes nothing.
    status, w = attempt(None)
    if status == "infeasible":
        status = "not_separable"
    elif w is not None and box is not None and np.abs(w).max() > box:
        status, w = attempt(box)
        if status == "infeasible":
            status = "box_too_small"
    if w is None and soft is not None and soft > 0:
        # the soft QP's optimum has ||w||^2 <= C (w = 0 costs C): a box >= sqrt(C) cannot bind
        w = attempt(box if box is not None and box < np.sqrt(soft) else None, float(soft))[1]
    info = dict(status=status, solver=solver, solve_time=time.perf_counter() - t0,
                n_pairs=int(P), bound=None if bound is None else float(bound))
    if w is not None and status == "optimal":
        gaps = D @ w
        info.update(margin=1.0 / float(np.linalg.norm(w)), min_gap=float(gaps.min()))
    elif w is not None:
        info.update(margin=0.0, min_gap=float((D @ w).min()))
    else:
        info.update(margin=0.0, min_gap=float("nan"))
    return w, info


def fit_logistic(
    traj: Trajectories,
    pairs: Pairs,
    gamma: float,
    *,
    time_dependent: bool = True,
    parametrization: Parametrization = "auto",
    w0: np.ndarray | None = None,
    maxiter: int = 1000,
    gtol: float = 1e-10,
    l2: float = 0.0,
) -> LogisticResult:
    """Minimize the paper's logistic ranking loss (negative log of eq. (loss)) over a linear r~.

    Tied pairs are ignored (the loss has no term for them).  ``w0`` is shaped like r~, in the
    solved parametrization.  Other parameters as in :func:`max_margin`.
    """
    des = build_design(
        traj, pairs, gamma, time_dependent=time_dependent, parametrization=parametrization
    )
    w, info = solve_logistic(
        des.D, w0=None if w0 is None else np.asarray(w0).ravel(), maxiter=maxiter, gtol=gtol, l2=l2
    )
    return LogisticResult(
        w=w.reshape(des.shape), gamma=des.gamma, parametrization=des.parametrization, **info
    )


def ranking_accuracy(traj: Trajectories, pairs: Pairs, r_tilde: np.ndarray, gamma: float) -> float:
    """Fraction of the strictly ranked ``pairs`` that r~ (S,) or (T + 1, S) orders correctly.

    Utilities are computed directly along the trajectories (no parametrization); a pair counts
    as correct when ``phi(tau_i^n)^T r~ > phi(tau_j^m)^T r~`` with a relative tolerance 1e-12.
    """
    strict = ~pairs.tie
    if not strict.any():
        raise ValueError("pairs has no strictly ranked pair")
    p = pairs.subset(np.flatnonzero(strict))
    Ui = discounted_utility(traj.subset(p.i), r_tilde, gamma, p.n)
    Uj = discounted_utility(traj.subset(p.j), r_tilde, gamma, p.m)
    tol = 1e-12 * np.maximum(1.0, np.maximum(np.abs(Ui), np.abs(Uj)))
    return float(np.mean(Ui - Uj > tol))
