"""The gamma = 0 Proposition (paper, Sec. 3.1, "Theorem 2 does not hold for gamma = 0"; appendix).

Three trajectories that all start in ``A``::

    tau_1 : A -> B -> C        total r(A) + 0 + 2
    tau_2 : A -> B -> D        total r(A) + 0 - 1
    tau_3 : A -> E             total r(A) + 1

with ``r(B) = 0, r(C) = 2, r(D) = -1, r(E) = 1`` (``r(A)`` is not given in the paper; it is the
same in every trajectory and cancels, we use 0), so ``tau_1 > tau_3 > tau_2``.

We solve the max-margin linear program over a surrogate reward::

    max_{r~, m}  m   s.t.  U(tau_i) - U(tau_j) >= m  for every ranked pair (total_i > total_j),
                           |r~| <= 1,
    U(tau) = sum_t gamma^t r~(s_t, t)          (time-dependent r~, shape (T + 1, S) = (3, 5))
    U(tau) = sum_t gamma^t r~(s_t)             (stationary r~, shape (S,) = (5,))

with cvxpy and HiGHS.  Closed forms (checked in ``tests/test_counterexample.py``), for
``gamma`` in [0, 1]:

* box on r~ (``parametrization="r"``): margin ``gamma^2`` -- ``gamma^d`` with ``d = 2`` the depth
  at which tau_1 and tau_2 split.  With the paper's own indexing in the proof, which drops
  ``A`` and starts the clock at ``B`` / ``E`` (``include_start=False``), ``d = 1``: margin
  ``gamma``.  Both are exactly 0 at gamma = 0, and a margin > 0 is then infeasible.
* the well-conditioned substitution ``u(s, t) = gamma^t r~(s, t)`` with a box ``|u| <= 1``
  (``parametrization="u"``): ``U(tau) = sum_t u(s_t, t)`` no longer depends on gamma, the
  margin is 1 for every gamma > 0 and 0 at gamma = 0, where ``u(s, t) = 0`` is forced for
  ``t >= 1``.  The reward is recovered as ``r~ = u / gamma^t``.
* each state of these trajectories is visited at one time only, so the stationary LP has
  the same margin as the time-dependent one.

An independent check, on purpose
--------------------------------
:func:`proposition_margin` is a second, deliberately separate implementation of a max-margin
LP: its own features (:func:`occupancy`), pairs (:func:`ranked_pairs`) and cvxpy model, sharing
no code with :mod:`rt.tabular.maxmargin` (the general solver used by Algorithm 1).  That
independence is what makes it the oracle for :func:`rt.tabular.maxmargin.max_margin` on these
three trajectories (``tests/test_maxmargin.py``); its names (:class:`PropositionMargin`,
:class:`PropositionLPFailure`) say which LP they belong to and do not shadow maxmargin's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from rt.tabular.highs import quiet_highs
from rt.tabular.lazy import lazy_import
from rt.tabular.mdp import check_gamma

cp = lazy_import("cvxpy")  # imported on first use (rt.tabular.lazy)

STATES: tuple[str, ...] = ("A", "B", "C", "D", "E")
#: r(s) for s in STATES; r(A) = 0 is our choice (it cancels).
PAPER_REWARD = np.array([0.0, 0.0, 2.0, -1.0, 1.0])
#: The three trajectories as state indices.
TRAJECTORIES: tuple[tuple[int, ...], ...] = ((0, 1, 2), (0, 1, 3), (0, 4))

Parametrization = Literal["r", "u"]
RewardForm = Literal["time", "stationary"]


class PropositionLPFailure(RuntimeError):
    """HiGHS returned a status other than the one the Proposition's LP must have."""


@dataclass(frozen=True)
class PropositionMargin:
    """Solution of :func:`proposition_margin`.

    Attributes
    ----------
    margin : the optimal margin ``m``.
    r_tilde : (T + 1, S) = (3, 5) time-dependent or (S,) = (5,) stationary surrogate reward
        (entries that no trajectory visits are whatever the solver returned inside the box; at
        gamma = 0 with ``parametrization="u"``, entries with t >= 1 are reported as 0).
    u : same shape, ``gamma^t r~`` (equal to ``r_tilde`` for the stationary form).
    utilities : (3,) discounted r~-utilities ``U(tau_i)``.
    gamma : the discount.
    status : the solver's status string.
    """

    margin: float
    r_tilde: np.ndarray
    u: np.ndarray
    utilities: np.ndarray
    gamma: float
    status: str


def _paths(include_start: bool) -> list[tuple[int, ...]]:
    return [p if include_start else p[1:] for p in TRAJECTORIES]


def total_rewards(r: np.ndarray = PAPER_REWARD, include_start: bool = True) -> np.ndarray:
    """(3,) total rewards ``sum_t r(s_t)`` of the three trajectories; ``r``: (S,)."""
    r = np.asarray(r, dtype=float)
    if r.shape != (len(STATES),):
        raise ValueError(f"r has shape {r.shape}, expected (S,) = ({len(STATES)},)")
    return np.array([r[list(p)].sum() for p in _paths(include_start)])


def ranked_pairs(totals: np.ndarray) -> np.ndarray:
    """(K, 2) index pairs ``(i, j)`` with ``totals[i] > totals[j]``."""
    totals = np.asarray(totals, dtype=float)
    i, j = np.nonzero(totals[:, None] > totals[None, :])
    return np.stack([i, j], axis=1)


def occupancy(include_start: bool = True) -> np.ndarray:
    """(3, T + 1, S) indicators ``1[s_t = s]`` of the trajectories (T + 1 = 3, S = 5)."""
    paths = _paths(include_start)
    phi = np.zeros((len(paths), 3, len(STATES)))
    for k, p in enumerate(paths):
        phi[k, np.arange(len(p)), list(p)] = 1.0
    return phi


def utilities(r_tilde: np.ndarray, gamma: float, include_start: bool = True) -> np.ndarray:
    """(3,) ``U(tau) = sum_t gamma^t r~(s_t, t)``; ``r_tilde``: (3, 5) or stationary (5,)."""
    g = check_gamma(gamma)
    r_tilde = np.asarray(r_tilde, dtype=float)
    if r_tilde.shape == (len(STATES),):
        r_tilde = np.broadcast_to(r_tilde, (3, len(STATES)))
    if r_tilde.shape != (3, len(STATES)):
        raise ValueError(f"r_tilde has shape {r_tilde.shape}, expected (3, 5) or (5,)")
    disc = g ** np.arange(3.0)  # 0^0 = 1
    return np.einsum("kts,t,ts->k", occupancy(include_start), disc, r_tilde)


def _lp_data(
    gamma: float,
    reward: RewardForm,
    parametrization: Parametrization,
    include_start: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``D`` (K, n): rows ``phi(tau_i) - phi(tau_j)`` of the ranked pairs, so that the margin
    constraints read ``D x >= m``; ``dead`` (n,) bool: entries forced to 0 (u at gamma = 0);
    ``disc`` (3,): ``gamma^t``."""
    g = check_gamma(gamma)
    if reward not in ("time", "stationary"):
        raise ValueError(f"reward = {reward!r}, expected 'time' or 'stationary'")
    if parametrization not in ("r", "u"):
        raise ValueError(f"parametrization = {parametrization!r}, expected 'r' or 'u'")
    if reward == "stationary" and parametrization == "u":
        raise ValueError(
            "parametrization = 'u' needs reward = 'time' (u = gamma^t r~ varies with t)"
        )
    disc = g ** np.arange(3.0)  # 0^0 = 1
    phi = occupancy(include_start)  # (3, 3, 5)
    if parametrization == "r":
        phi = phi * disc[None, :, None]
    if reward == "stationary":
        phi = phi.sum(axis=1)  # (3, 5)
    feats = phi.reshape(len(phi), -1)
    pairs = ranked_pairs(total_rewards(include_start=include_start))
    D = feats[pairs[:, 0]] - feats[pairs[:, 1]]
    if parametrization == "u":  # u = 0^t r~ = 0 for t >= 1 at gamma = 0
        dead = np.broadcast_to((disc == 0)[:, None], (3, len(STATES))).ravel()
    else:
        dead = np.zeros(feats.shape[1], dtype=bool)
    return D, dead, disc


def proposition_margin(
    gamma: float,
    *,
    reward: RewardForm = "time",
    parametrization: Parametrization = "r",
    bound: float = 1.0,
    include_start: bool = True,
) -> PropositionMargin:
    """Solve the Proposition's max-margin LP (module docstring) with HiGHS.

    An independent implementation (no code shared with :mod:`rt.tabular.maxmargin`, whose
    oracle it is on these three trajectories).

    Parameters
    ----------
    gamma : discount in [0, 1].
    reward : ``"time"`` for r~(s, t) (3, 5), ``"stationary"`` for r~(s) (5,).
    parametrization : ``"r"`` (box on r~) or ``"u"`` (box on u = gamma^t r~; time only).
    bound : the box ``|r~| <= bound`` (or ``|u| <= bound``).
    include_start : count ``A`` at t = 0 (the paper's objective); ``False`` uses the indexing
        of the appendix proof, which starts at ``B`` / ``E``.

    Raises
    ------
    PropositionLPFailure
        If HiGHS does not report ``optimal`` (the LP is always feasible and bounded).
    """
    if not (np.isfinite(bound) and bound > 0):
        raise ValueError(f"bound = {bound!r}, expected a finite number > 0")
    D, dead, disc = _lp_data(gamma, reward, parametrization, include_start)
    x = cp.Variable(D.shape[1], name="r_tilde" if parametrization == "r" else "u")
    m = cp.Variable(name="margin")
    cons = [D @ x >= m, x <= bound, x >= -bound]
    if dead.any():
        cons.append(x[np.flatnonzero(dead)] == 0)
    prob = cp.Problem(cp.Maximize(m), cons)
    quiet_highs()
    prob.solve(solver=cp.HIGHS)
    if prob.status != cp.OPTIMAL:
        raise PropositionLPFailure(
            f"HiGHS returned status {prob.status!r} for the max-margin LP at gamma = {gamma!r} "
            f"(reward={reward!r}, parametrization={parametrization!r}); expected 'optimal'"
        )
    val = np.asarray(x.value, dtype=float)
    g = float(gamma)
    if reward == "stationary":
        r_tilde = u = val
    elif parametrization == "r":
        r_tilde = val.reshape(3, len(STATES))
        u = r_tilde * disc[:, None]
    else:
        u = val.reshape(3, len(STATES))
        with np.errstate(divide="ignore", invalid="ignore"):
            r_tilde = np.where(disc[:, None] > 0, u / np.where(disc > 0, disc, 1.0)[:, None], 0.0)
    return PropositionMargin(
        margin=float(m.value) + 0.0,  # no -0.0
        r_tilde=r_tilde,
        u=u,
        utilities=utilities(r_tilde, g, include_start),
        gamma=g,
        status=prob.status,
    )


def strict_order_feasible(
    gamma: float,
    *,
    reward: RewardForm = "time",
    parametrization: Parametrization = "r",
    include_start: bool = True,
) -> bool:
    """Whether some r~ keeps the order with strict inequalities (LP feasibility).

    A strict order ``U(tau_i) > U(tau_j)`` is scale invariant, so it exists iff the LP
    ``U(tau_i) - U(tau_j) >= 1`` over an *unbounded* r~ is feasible; this avoids comparing a
    tiny margin with the solver's feasibility tolerance (about 1e-7).

    Returns ``False`` when HiGHS proves infeasibility (gamma = 0), ``True`` when it finds a point.

    Raises
    ------
    PropositionLPFailure
        For any other status.
    """
    D, dead, _ = _lp_data(gamma, reward, parametrization, include_start)
    x = cp.Variable(D.shape[1])
    cons = [D @ x >= 1]
    if dead.any():
        cons.append(x[np.flatnonzero(dead)] == 0)
    prob = cp.Problem(cp.Minimize(0), cons)
    quiet_highs()
    prob.solve(solver=cp.HIGHS)
    if prob.status == cp.OPTIMAL:
        return True
    if prob.status == cp.INFEASIBLE:
        return False
    raise PropositionLPFailure(
        f"HiGHS returned status {prob.status!r} for the strict-order feasibility LP at "
        f"gamma = {gamma!r}; expected 'optimal' or 'infeasible'"
    )


def closed_form_margin(
    gamma: float, parametrization: Parametrization = "r", include_start: bool = True
) -> float:
    """The optimal margin in closed form (module docstring), for gamma in [0, 1].

    ``"r"``: ``gamma^2`` (``gamma`` with ``include_start=False``); ``"u"``: 1 if gamma > 0 else 0.
    """
    g = check_gamma(gamma)
    if parametrization == "u":
        return 1.0 if g > 0 else 0.0
    if parametrization != "r":
        raise ValueError(f"parametrization = {parametrization!r}, expected 'r' or 'u'")
    return g**2 if include_start else g
