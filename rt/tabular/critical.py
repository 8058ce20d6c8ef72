"""The critical discount ``gamma_crit`` and the set of good discounts (paper, Sec. 3).

The paper defines ``gamma_crit`` as "the minimal gamma in [0, 1] such that
``||v^{pi*} - v^{pi_gamma}||_inf = 0``": below it the gamma-optimal policy ``pi_gamma`` loses
total reward.  Blackwell optimality (Sec. 2) is the different statement "every gamma above
some threshold is good".  The set of good gammas need not be an interval, so this module
computes the whole set exactly and reports both numbers.

Exactness
---------
For a fixed deterministic policy ``pi`` the values are polynomials in gamma of degree <= T::

    Q^pi[t, s, a](gamma) = sum_k  C[t, s, a, k] gamma^k,   C: (T, S, A, T + 1)

(:func:`value_polynomials`; ``C[..., k]`` is the expected reward earned ``k`` steps later).
If ``pi`` is gamma-optimal at ``gamma = m`` it stays optimal, with the same set of optimal
actions, until one of the differences ``D[t, s, a] = Q^pi[t, s, pi(t, s)] - Q^pi[t, s, a]``
has a root.  :func:`critical_discount` therefore partitions [0, 1] recursively: solve at the
midpoint ``m`` of an open segment, take the nearest roots ``L < m < U`` of all the
difference polynomials (companion-matrix eigenvalues, polished by Newton's method), record
the open piece ``(L, U)`` and the breakpoints ``L`` and ``U``, and recurse on the rest.
Adjacent pieces with the same optimal-action sets are merged.

Conventions
-----------
* **Gamma-optimal policies** are the policies that pick, at every ``(t, s)``, an action of
  ``argmax_a Q*_gamma[t, s, a]`` (the backward-induction policies, as in
  :meth:`rt.tabular.solve.Solution.optimal_actions`); they are optimal from every state.
* **Good gamma**: *every* gamma-optimal policy (every choice among tied actions) attains the
  optimal total reward ``v_1^*``: from the initial distribution (``over="mu"``, the default,
  ``mu^T v_1^pi = mu^T v_1^*``) or from every state at ``t = 0`` (``over="all"``, the paper's
  sup-norm).  A tie that lets a suboptimal policy in makes gamma bad: in the paper's 4-state
  MDP both actions tie at ``gamma = 1/3``, so the good set is ``(1/3, 1]`` and ``gamma_crit
  = 1/3`` is not attained.
* ``gamma_crit = inf(good)`` (:attr:`CriticalDiscount.gamma_crit_attained` says whether it
  belongs to ``good``); ``blackwell = inf {b : [b, 1] subset of good}``
  (:attr:`CriticalDiscount.blackwell_attained`).  ``gamma = 1`` is always good.
* **Ties** inside a piece are exact: ``D`` identically zero (all coefficients below
  ``COEF_RTOL`` times the scale of ``Q``).  At a breakpoint ``x`` the action ``a`` ties iff
  ``D[t, s, a]`` has a root within ``ROOT_CLUSTER`` of ``x`` *and*
  ``|D[t, s, a](x)| <= TIE_RTOL * max(1, max_a |Q(x)|)`` (the root itself, not a gamma grid).

Numerical limits
----------------
* Breakpoints closer than ``ROOT_SNAP`` (1e-12) are merged; roots of different polynomials
  within ``ROOT_CLUSTER`` (1e-7) of each other with near-equal values count as one tie.
  Hence a breakpoint in ``(0, 1e-7)`` cannot be told apart from 0 (a :class:`RuntimeWarning`
  is issued).  Backward induction on a gamma grid is worse there: its tie tolerance makes
  differences like ``c gamma^k`` look like ties below gamma ~ 1e-5 (or higher for large k),
  and at ``gamma = 0`` exactly every action with the same immediate reward ties.
* **Certified pieces.**  The policy of each open piece is certified optimal at a test point
  ``m``: every non-tied action's difference ``D(m)`` must exceed a rounding-error bound
  (:meth:`_Differences.error_at`: coefficient errors from the same recursion on ``|R|``
  plus Horner's), after policy improvement on the polynomial values (backward induction's
  greedy policy is only optimal up to ``TIE_RTOL``).  When float64 cannot tell, the value
  polynomials are recomputed exactly (every float is a dyadic rational, so the recursion
  runs on Python integers, :func:`_exact_difference_coefficients`) and ``D(m)`` is
  evaluated exactly at the rational ``m``.  Breakpoints can accumulate geometrically (e.g.
  at ``sqrt(2) - 1``, ``docs/theory.md``); if no point of a segment can be certified, or a
  piece disagrees with backward induction, :class:`CriticalPrecisionError` (a
  ``RuntimeError``) is raised with what to do (a smaller ``T``), never a wrong result.
  Claims are certified for ``gamma`` at least ``ROOT_SNAP`` from a breakpoint; at a
  breakpoint an action gap that is certainly non-zero (beyond its error bound and a root
  error of ``ROOT_ACCURACY``) is never counted as a tie.
* Roots of high-degree polynomials are ill-conditioned: a root of multiplicity ``m`` moves by
  about ``eps^(1/m)``.  Multiple roots are re-located as simple roots of ``p^(m-1)``
  (multiplicity read off the derivatives, :data:`MULT_RTOL`), which makes double and triple
  roots exact to ~1e-15 in the tests; two distinct roots closer than about 1e-7 count as
  one.  ``T`` is limited to ``max_T`` (default :data:`MAX_T` = 64) and
  every piece is verified against :func:`~rt.tabular.solve.backward_induction` at interior
  points and breakpoints (``verify=True``), raising :class:`CriticalPrecisionError` on a
  mismatch.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property
from typing import Literal

import numpy as np

from rt.tabular.mdp import MDP
from rt.tabular.solve import (
    TIE_RTOL,
    as_stochastic,
    backward_induction,
    tie_tolerance,
    total_reward_range,
)

Over = Literal["mu", "all"]

#: Polynomial coefficients below ``COEF_RTOL * max(1, max |C[t, s]|)`` are set to zero.
COEF_RTOL = 1e-12
#: Roots closer than this to a segment end (or to each other in a segment) are merged with it.
ROOT_SNAP = 1e-12
#: Roots of different polynomials this close (with near-zero values) are the same tie.
ROOT_CLUSTER = 1e-7
#: Eigenvalues with ``|imag| <= IMAG_TOL * max(1, |z|)`` are root candidates (then polished).
IMAG_TOL = 1e-2
#: A derivative below this fraction of its evaluation scale vanishes (multiple-root test).
MULT_RTOL = 1e-7
#: Default largest horizon accepted by :func:`critical_discount`.
MAX_T = 64
#: Relative accuracy assumed for a located root when deciding that an action gap is
#: certainly non-zero at a breakpoint.
ROOT_ACCURACY = 1e-14
EPS = float(np.finfo(float).eps)


class CriticalPrecisionError(RuntimeError):
    """:func:`critical_discount` cannot certify the result in float64 (message: what to do).

    Raised when the action gaps at a test point are below their rounding-error bounds, i.e.
    breakpoints lie closer together than float64 separates, or when a piece disagrees with
    backward induction.  A ``RuntimeError``, so ``except RuntimeError`` keeps working.
    """


# ---------------------------------------------------------------------------- value objects
@dataclass(frozen=True)
class Interval:
    """A sub-interval of [0, 1] with open or closed ends (``lo == hi`` is a single point)."""

    lo: float
    hi: float
    lo_closed: bool
    hi_closed: bool

    def __contains__(self, gamma: float) -> bool:
        g = float(gamma)
        above = g >= self.lo if self.lo_closed else g > self.lo
        below = g <= self.hi if self.hi_closed else g < self.hi
        return above and below

    def __str__(self) -> str:
        if self.lo == self.hi:
            return f"{{{self.lo:.12g}}}"
        left = "[" if self.lo_closed else "("
        right = "]" if self.hi_closed else ")"
        return f"{left}{self.lo:.12g}, {self.hi:.12g}{right}"


@dataclass(frozen=True, eq=False)
class Piece:
    """A maximal set of gammas with the same gamma-optimal actions.

    Attributes
    ----------
    interval : where these actions are the gamma-optimal ones.
    optimal_actions : (T, S, A) bool, the gamma-optimal actions at every (t, s).
    policy : (T, S) int, the smallest-index gamma-optimal policy (the greedy tie rule).
    total_range : (min, max) of ``mu^T v_1^pi`` over the gamma-optimal policies.
    good : whether every gamma-optimal policy is total-optimal (in the ``over`` sense).
    """

    interval: Interval
    optimal_actions: np.ndarray
    policy: np.ndarray
    total_range: tuple[float, float]
    good: bool


@dataclass(frozen=True, eq=False)
class CriticalDiscount:
    """Result of :func:`critical_discount`.

    Attributes
    ----------
    gamma_crit : ``inf`` of the good set.
    gamma_crit_attained : whether ``gamma_crit`` itself is good.
    good : disjoint good intervals in increasing order (their union is the good set).
    pieces : partition of [0, 1] into :class:`Piece` s, in increasing order.
    blackwell : ``inf {b : every gamma in [b, 1] is good}``.
    blackwell_attained : whether ``blackwell`` itself is good.
    v_star : optimal total reward ``mu^T v_1^*``.
    over : ``"mu"`` or ``"all"``, the sense of "total-optimal".
    """

    gamma_crit: float
    gamma_crit_attained: bool
    good: tuple[Interval, ...]
    pieces: tuple[Piece, ...]
    blackwell: float
    blackwell_attained: bool
    v_star: float
    over: str

    def is_good(self, gamma: float) -> bool:
        """Whether ``gamma`` lies in the good set."""
        return any(gamma in iv for iv in self.good)

    def piece_at(self, gamma: float) -> Piece:
        """The :class:`Piece` containing ``gamma`` (in [0, 1])."""
        for p in self.pieces:
            if gamma in p.interval:
                return p
        raise ValueError(f"gamma = {gamma!r}, expected a value in [0, 1]")

    @property
    def breakpoints(self) -> np.ndarray:
        """Interior ends of the pieces, increasing."""
        ends = [p.interval.hi for p in self.pieces[:-1]]
        return np.unique(np.array(ends, dtype=float))


# ---------------------------------------------------------------------------- polynomials
def value_polynomials(mdp: MDP, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients in gamma of ``V^pi`` and ``Q^pi`` for a deterministic policy.

    ``Q^pi[t](gamma) = R[t] + gamma P V^pi[t + 1](gamma)``, so ``C_Q[t, ..., 0] = R[t]`` and
    ``C_Q[t, ..., k + 1] = (P C_V[t + 1])[..., k]``.

    Parameters
    ----------
    mdp : the MDP.
    policy : (T, S) or (S,) integer actions.

    Returns
    -------
    C_V : (T + 1, S, T + 1), ``V^pi[t, s](gamma) = sum_k C_V[t, s, k] gamma^k``.
    C_Q : (T, S, A, T + 1), likewise for ``Q^pi``; increasing powers (numpy.polynomial order).
    """
    pi = np.asarray(policy)
    if not np.issubdtype(pi.dtype, np.integer):
        raise ValueError(f"policy has dtype {pi.dtype}, expected integer actions (T, S) or (S,)")
    as_stochastic(mdp, pi)  # validates shape and range
    return _value_polynomials(mdp, np.broadcast_to(pi, (mdp.T, mdp.S)), mdp.R, mdp.R_T)


def _value_polynomials(
    mdp: MDP, pi: np.ndarray, R: np.ndarray, R_T: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`value_polynomials` for the (T, S) policy ``pi`` and rewards ``R``, ``R_T``."""
    T, S, A = mdp.T, mdp.S, mdp.A
    K = T + 1
    C_V = np.zeros((T + 1, S, K))
    C_Q = np.zeros((T, S, A, K))
    C_V[T, :, 0] = R_T
    for t in range(T - 1, -1, -1):
        C_Q[t, :, :, 0] = R[t]
        C_Q[t, :, :, 1:] = mdp.expect(C_V[t + 1][:, :-1])  # degree of V[t+1] is T - t - 1
        C_V[t] = np.take_along_axis(C_Q[t], pi[t][:, None, None], axis=1)[:, 0]
    return C_V, C_Q


def _polyval(C: np.ndarray, x: float | np.ndarray) -> np.ndarray:
    """Horner evaluation of coefficient rows ``C`` (..., K) at ``x`` (scalar or (...))."""
    out = np.zeros(C.shape[:-1])
    for k in range(C.shape[-1] - 1, -1, -1):
        out = out * x + C[..., k]
    return out


def _real_roots(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real roots in about [0, 1] of the non-zero polynomials ``C`` (n, K).

    Returns ``(owner, root)``: flat arrays, ``root[j]`` is a root of row ``owner[j]``.  Exact
    zero roots come from vanishing low-order coefficients; the others from batched companion
    eigenvalues (grouped by degree), polished by Newton's method and kept where the
    polynomial is below ``TIE_RTOL`` times its scale.
    """
    n, K = C.shape
    nz = C != 0
    low = np.argmax(nz, axis=1)
    high = K - 1 - np.argmax(nz[:, ::-1], axis=1)
    owners = [np.flatnonzero(low > 0)]
    roots = [np.zeros(owners[0].size)]
    deg = high - low
    for d in np.unique(deg[deg > 0]):
        rows = np.flatnonzero(deg == d)
        idx = low[rows, None] + np.arange(d + 1)
        c = np.take_along_axis(C[rows], idx, axis=1)  # (m, d + 1), c[:, d] != 0
        comp = np.zeros((rows.size, d, d))
        comp[:, np.arange(1, d), np.arange(d - 1)] = 1.0
        comp[:, :, -1] = -c[:, :d] / c[:, d:]
        z = np.linalg.eigvals(comp)  # (m, d)
        keep = (np.abs(z.imag) <= IMAG_TOL * np.maximum(1.0, np.abs(z))) & (
            z.real > -0.05) & (z.real < 1.05)
        r_idx, _ = np.nonzero(keep)
        owners.append(rows[r_idx])
        roots.append(z.real[keep])
    owner = np.concatenate(owners)
    x = _polish(C[owner], np.concatenate(roots))
    Co = C[owner]
    scale = np.maximum(1.0, np.abs(Co).max(axis=1)) if owner.size else np.zeros(0)
    ok = (np.abs(_polyval(Co, x)) <= TIE_RTOL * scale) & (x >= -ROOT_SNAP) & (x <= 1 + ROOT_SNAP)
    return owner[ok], np.clip(x[ok], 0.0, 1.0)


def _newton(C: np.ndarray, dC: np.ndarray, x: np.ndarray, steps: int = 60) -> np.ndarray:
    for _ in range(steps):
        p, dp = _polyval(C, x), _polyval(dC, x)
        step = np.divide(p, dp, out=np.zeros_like(p), where=dp != 0)
        x = x - step
        if not np.any(np.abs(step) > 1e-17):
            break
    return x


def _polish(C: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Refine approximate roots ``x`` (n,) of the rows of ``C`` (n, K), multiple roots included.

    Newton's method on ``p`` first.  A root of multiplicity ``m`` is only located to about
    ``eps^(1/m)`` that way, so the multiplicity is estimated (the leading derivatives below
    ``MULT_RTOL`` of their evaluation scale) and ``x`` is refined as a *simple* root of
    ``p^(m-1)``, repeating while the estimate grows; a refinement is kept only if ``x`` stays
    a root of ``p``.
    """
    n, K = C.shape
    if n == 0:
        return x
    ders = np.zeros((K + 1, n, K))
    ders[0] = C
    for j in range(1, K):
        ders[j, :, :-1] = ders[j - 1, :, 1:] * np.arange(1, K)
    absd = np.abs(ders)
    rows = np.arange(n)
    x = _newton(C, ders[1], x)
    tol0 = TIE_RTOL * np.maximum(1.0, np.abs(C).max(axis=1))
    j = np.zeros(n, dtype=np.int64)  # refine as a root of p^(j)
    for _ in range(K - 1):
        vals = np.abs(_polyval(np.moveaxis(ders[1:K], 0, 1), x[:, None]))  # (n, K - 1)
        scales = _polyval(np.moveaxis(absd[1:K], 0, 1), np.abs(x)[:, None])
        small = vals <= MULT_RTOL * np.maximum(scales, 1e-300)
        mult = 1 + np.argmin(np.concatenate([small, np.zeros((n, 1), bool)], axis=1), axis=1)
        new_j = np.maximum(j, mult - 1)
        grow = new_j > j
        if not grow.any():
            break
        y = _newton(ders[new_j, rows], ders[new_j + 1, rows], x)
        keep = grow & (np.abs(_polyval(C, y)) <= tol0) & (np.abs(y - x) <= 1e-3)
        x = np.where(keep, y, x)
        j = np.where(keep, new_j, np.where(grow, K, j))  # K: stop refining this one
        j = np.minimum(j, K - 1)
    return x


@dataclass(frozen=True, eq=False)
class _Differences:
    """Action-value differences of one policy, deduplicated."""

    policy: np.ndarray  # (T, S)
    C_Q: np.ndarray  # (T, S, A, K)
    rows: np.ndarray  # (n, K) unique non-zero difference polynomials
    inverse: np.ndarray  # (T, S, A) -> row index, -1 where D is identically zero
    err: np.ndarray  # (n, K) bounds on the coefficient errors of rows (rounding, COEF_RTOL)
    exact: np.ndarray | None = None  # (n, K) ints: the exact rows times 2^sigma, if computed
    sigma: int = 0

    @cached_property
    def _root_data(self) -> tuple[np.ndarray, np.ndarray]:
        """``(owner, roots)`` of :func:`_real_roots` (computed on first use)."""
        if not self.rows.size:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        return _real_roots(self.rows)

    @property
    def owner(self) -> np.ndarray:
        """Roots: the row each belongs to."""
        return self._root_data[0]

    @property
    def roots(self) -> np.ndarray:
        """Roots in [0, 1] of the rows."""
        return self._root_data[1]

    def exact_at(self, x: float) -> np.ndarray:
        """(T, S, A) ``D(x)`` evaluated exactly at the rational ``x`` (needs ``exact``), as
        correctly rounded floats that keep the sign (an exact non-zero never rounds to 0)."""
        assert self.exact is not None
        X = Fraction(float(x))
        p, q = X.numerator, X.denominator.bit_length() - 1  # x = p / 2^q
        K = self.exact.shape[1]
        w = np.array([p**k << (q * (K - 1 - k)) for k in range(K)], dtype=object)
        ints = self.exact.dot(w) if self.exact.size else np.zeros(0, dtype=object)
        shift = self.sigma + q * (K - 1)
        row_vals = np.array([_int_to_float(int(c), shift) for c in ints], dtype=float)
        out = np.zeros(self.inverse.shape)
        has = self.inverse >= 0
        out[has] = row_vals[self.inverse[has]]
        return out

    def error_at(self, x: float) -> np.ndarray:
        """(T, S, A) bound on ``|D(x) - D_float(x)|``: coefficient errors plus Horner's.

        ``D(x)`` has a certain sign where ``|D_float(x)|`` exceeds it (0 where D == 0).
        """
        K = self.rows.shape[-1]
        ax = abs(float(x))
        row_err = _polyval(self.err, ax) + 2 * (K + 1) * EPS * _polyval(np.abs(self.rows), ax)
        out = np.zeros(self.inverse.shape)
        has = self.inverse >= 0
        out[has] = row_err[self.inverse[has]]
        return out

    def at(self, x: float) -> np.ndarray:
        """(T, S, A) values of ``D`` at ``x``."""
        vals = np.zeros(self.inverse.shape)
        has = self.inverse >= 0
        vals[has] = _polyval(self.rows, x)[self.inverse[has]]
        return vals

    def tied_at(self, x: float) -> np.ndarray:
        """(T, S, A) bool: optimal actions at the breakpoint ``x`` (see module docstring)."""
        tol = tie_tolerance(_polyval(self.C_Q, x))
        near_root = np.zeros(self.rows.shape[0], dtype=bool)
        near_root[self.owner[np.abs(self.roots - x) <= ROOT_CLUSTER]] = True
        has = self.inverse >= 0
        rooted = np.zeros(self.inverse.shape, dtype=bool)
        rooted[has] = near_root[self.inverse[has]]
        vals = np.abs(self.at(x))
        # Certainly non-zero at x, even allowing x an error of ROOT_ACCURACY: not a tie.
        slope = np.abs(self.slope_at(x))
        nonzero = vals > 2 * self.error_at(x) + slope * ROOT_ACCURACY * max(1.0, abs(x))
        return ~has | (rooted & (vals <= tol) & ~nonzero)

    def slope_at(self, x: float) -> np.ndarray:
        """(T, S, A) derivative ``D'(x)``."""
        K = self.rows.shape[-1]
        d_rows = self.rows[:, 1:] * np.arange(1, K)
        vals = np.zeros(self.inverse.shape)
        has = self.inverse >= 0
        vals[has] = _polyval(d_rows, x)[self.inverse[has]]
        return vals


def _dyadic_exponent(x: np.ndarray) -> int:
    """Smallest ``e >= 0`` with ``x * 2^e`` integral for every (finite float) entry of ``x``."""
    e = 0
    for v in np.unique(np.asarray(x, dtype=float)):
        e = max(e, Fraction(float(v)).denominator.bit_length() - 1)
    return e


def _exact_difference_coefficients(mdp: MDP, policy: np.ndarray) -> tuple[np.ndarray, int]:
    """``D[t, s, a, k]`` of :func:`_differences` in exact arithmetic: ``(D_int, sigma)``.

    Every float is a dyadic rational, so with ``P = P_int / 2^eP`` and ``R = R_int / 2^eR``
    the recursion of :func:`value_polynomials` runs on Python integers: step ``t`` carries
    the scale ``2^(eR + eP (T - t))``, raised to the common ``2^sigma``, ``sigma = eR + eP T``.
    ``D = D_int / 2^sigma`` exactly (object array (T, S, A, K) of ints): identically-zero
    differences are exactly zero and the float rounding of each coefficient is its only
    error.  Cost ``O(T^2 S^2 A)`` big-integer operations: used only as a fallback.
    """
    T, S, A = mdp.T, mdp.S, mdp.A
    K = T + 1
    Pd = mdp.dense_P()
    eP, eR = _dyadic_exponent(Pd), _dyadic_exponent(np.concatenate([mdp.R[0].ravel(),
                                                                    mdp.R_T.ravel()]))
    if mdp.R.strides[0] != 0:
        eR = max(eR, _dyadic_exponent(mdp.R))

    def to_int(x: np.ndarray, e: int) -> np.ndarray:
        out = np.empty(x.shape, dtype=object)
        out.ravel()[:] = [int(Fraction(float(v)) * (1 << e)) for v in x.ravel()]
        return out

    P_int = to_int(Pd.reshape(S * A, S), eP)
    V = np.zeros((S, K), dtype=object)
    V[:, 0] = to_int(mdp.R_T, eR)
    D = np.empty((T, S, A, K), dtype=object)
    for t in range(T - 1, -1, -1):
        Q = np.zeros((S, A, K), dtype=object)
        Q[:, :, 0] = to_int(mdp.R[t], eR) * (1 << (eP * (T - t)))
        Q[:, :, 1:] = np.dot(P_int, V[:, :-1]).reshape(S, A, K - 1)
        best = Q[np.arange(S), policy[t]]  # (S, K)
        D[t] = (best[:, None, :] - Q) * (1 << (eP * t))  # to the common scale 2^sigma
        V = best
    return D, eR + eP * T


def _differences(mdp: MDP, policy: np.ndarray, exact: bool = False) -> _Differences:
    """The difference polynomials of ``policy`` (float recursion, or exact with ``exact``)."""
    if exact:
        return _exact_differences(mdp, policy)
    _, C_Q = value_polynomials(mdp, policy)
    # The same recursion on |R| bounds the magnitudes summed into each coefficient, hence
    # (standard summation bounds, rows of P summing to 1) its rounding error.
    _, C_abs = _value_polynomials(mdp, np.broadcast_to(policy, (mdp.T, mdp.S)),
                                  np.abs(mdp.R), np.abs(mdp.R_T))
    best = np.take_along_axis(C_Q, policy[:, :, None, None], axis=2)  # (T, S, 1, K)
    best_abs = np.take_along_axis(C_abs, policy[:, :, None, None], axis=2)
    D = best - C_Q
    K = D.shape[-1]
    err = 4 * (K + 2) * EPS * (best_abs + C_abs)
    scale = np.maximum(1.0, np.abs(C_Q).max(axis=(2, 3), keepdims=True))
    dropped = np.abs(D) <= COEF_RTOL * scale
    err = err + np.where(dropped, np.abs(D), 0.0)
    D = np.where(dropped, 0.0, D)
    return _make_differences(policy, C_Q, D, err)


def _make_differences(
    policy: np.ndarray, C_Q: np.ndarray, D: np.ndarray, err: np.ndarray
) -> _Differences:
    """Deduplicate the (T, S, A, K) differences ``D`` (zero rows: ties) and find their roots."""
    K = D.shape[-1]
    flat = D.reshape(-1, K)
    nonzero = np.any(flat != 0, axis=1)
    inverse = np.full(flat.shape[0], -1, dtype=np.int64)
    rows, inv = np.unique(flat[nonzero], axis=0, return_inverse=True)
    inv = inv.ravel()
    inverse[nonzero] = inv
    row_err = np.zeros(rows.shape)
    np.maximum.at(row_err, inv, err.reshape(-1, K)[nonzero])
    return _Differences(policy=policy, C_Q=C_Q, rows=rows, inverse=inverse.reshape(D.shape[:3]),
                        err=row_err)


def _exact_differences(mdp: MDP, policy: np.ndarray) -> _Differences:
    """:func:`_differences` from exact coefficients (kept in ``exact``, deduplicated exactly);
    the float rows' only error is the rounding of each coefficient."""
    _, C_Q = value_polynomials(mdp, policy)
    D, sigma = _exact_difference_coefficients(mdp, policy)
    T, S, A, K = D.shape
    index: dict[tuple, int] = {}
    inverse = np.full(T * S * A, -1, dtype=np.int64)
    for j, row in enumerate(D.reshape(-1, K)):
        key = tuple(row)
        if any(key):
            inverse[j] = index.setdefault(key, len(index))
    ex = np.zeros((len(index), K), dtype=object)
    for i, key in enumerate(index):
        ex[i] = key
    rows = np.array([_int_to_float(c, sigma) for c in ex.ravel()]).reshape(ex.shape)
    return _Differences(policy=policy, C_Q=C_Q, rows=rows, inverse=inverse.reshape(T, S, A),
                        err=EPS * np.abs(rows), exact=ex,
                        sigma=sigma)


def _int_to_float(c: int, shift: int) -> float:
    """``c / 2^shift`` correctly rounded; an exact non-zero never rounds to 0 (sign kept)."""
    x = c / (1 << shift)
    return x if x != 0 or c == 0 else (5e-324 if c > 0 else -5e-324)


# ---------------------------------------------------------------------------- main entry
def critical_discount(
    mdp: MDP, over: Over = "mu", *, max_T: int = MAX_T, verify: bool = True
) -> CriticalDiscount:
    """The exact set of good discounts, ``gamma_crit`` and the Blackwell threshold (Sec. 3).

    Parameters
    ----------
    mdp : the MDP (dense or sparse ``P``); values are polynomials of degree <= ``mdp.T``.
    over : ``"mu"`` (total-optimal from the initial distribution) or ``"all"`` (from every
        state at ``t = 0``, the paper's ``||v^{pi*} - v^{pi_gamma}||_inf = 0``).
    max_T : largest horizon accepted (root finding of degree-T polynomials is
        ill-conditioned for large T).
    verify : check every piece against backward induction (raises
        :class:`CriticalPrecisionError`).

    Returns
    -------
    CriticalDiscount
        See the module docstring for the conventions on ties.

    Raises
    ------
    ValueError
        For a bad ``over``, ``T > max_T``, or rewards whose values overflow float64.
    CriticalPrecisionError
        When the pieces cannot be certified in float64 even with exact coefficients (see
        "Numerical limits"; use a smaller ``T``).
    """
    if over not in ("mu", "all"):
        raise ValueError(f"over = {over!r}, expected 'mu' or 'all'")
    if mdp.T > max_T:
        raise ValueError(
            f"T = {mdp.T} exceeds max_T = {max_T}: roots of degree-T value polynomials are "
            "ill-conditioned; pass a larger max_T to try anyway"
        )
    v1 = backward_induction(mdp, 1.0).V[0]
    v_star = float(mdp.mu @ v1)
    tol = TIE_RTOL * max(1.0, float(np.abs(v1).max()))

    raw: list[tuple[Interval, np.ndarray, _Differences]] = []
    stack = [(0.0, 1.0)]
    while stack:
        a, b = stack.pop()
        diff, m = _segment_policy(mdp, a, b)
        r = diff.roots[(diff.roots > a + ROOT_SNAP) & (diff.roots < b - ROOT_SNAP)]
        L = float(r[r < m].max()) if np.any(r < m) else a
        U = float(r[r > m].min()) if np.any(r > m) else b
        raw.append((Interval(L, U, False, False), diff.inverse < 0, diff))
        for x, is_new, rest in ((L, L > a or a == 0.0, (a, L)), (U, U < b or b == 1.0, (U, b))):
            if is_new:
                raw.append((Interval(x, x, True, True), diff.tied_at(x), diff))
            if rest[1] > rest[0]:
                stack.append(rest)
    raw.sort(key=lambda p: (p[0].lo, p[0].hi))

    if verify:
        for iv, _, diff in raw:
            fr = np.array([0.0]) if iv.lo == iv.hi else np.array([0.25, 0.5, 0.75])
            for g in iv.lo + (iv.hi - iv.lo) * fr:
                _verify(mdp, diff, float(g))
    small = [iv.lo for iv, _, _ in raw if 0.0 < iv.lo < ROOT_CLUSTER]
    if small:
        warnings.warn(
            f"breakpoint at gamma = {small[0]:.3g} < {ROOT_CLUSTER:g}: ties there are not "
            "resolved reliably", RuntimeWarning, stacklevel=2)

    pieces = _merge_pieces(mdp, raw, v1, tol, over)
    good = _merge_intervals([p.interval for p in pieces if p.good])
    if not good or good[-1].hi != 1.0 or not good[-1].hi_closed:
        raise CriticalPrecisionError(
            "gamma = 1 is not good: numerical failure in critical_discount; use a smaller T"
        )
    return CriticalDiscount(
        gamma_crit=good[0].lo,
        gamma_crit_attained=good[0].lo_closed,
        good=tuple(good),
        pieces=tuple(pieces),
        blackwell=good[-1].lo,
        blackwell_attained=good[-1].lo_closed,
        v_star=v_star,
        over=over,
    )


def _improved(
    mdp: MDP, policy: np.ndarray, m: float, exact: bool
) -> tuple[_Differences, np.ndarray, np.ndarray]:
    """Policy improvement at ``m`` on the polynomial values: ``(diff, D(m), bound)``.

    An action replaces the policy's where its value is *certainly* larger (``D(m)`` below
    minus its error bound); finite horizon, so this stops after at most ``T + 1`` rounds.
    """
    for _ in range(mdp.T + 1):
        diff = _differences(mdp, policy, exact)
        if exact:  # exact signs at the rational m
            vals, bound = diff.exact_at(m), np.zeros(diff.inverse.shape)
        else:
            vals, bound = diff.at(m), diff.error_at(m)
        better = vals < -bound
        if not better.any():
            break
        policy = np.where(better.any(axis=-1), np.argmin(vals, axis=-1), policy)
    return diff, vals, bound


def _segment_policy(mdp: MDP, a: float, b: float) -> tuple[_Differences, float]:
    """A policy optimal on an open neighbourhood of a point ``m`` of (a, b), and ``m``.

    Starts at the midpoint with backward induction's policy, improves it on the polynomial
    values until every other action is *certainly* worse at ``m`` (its difference exceeds
    the rounding-error bound :meth:`_Differences.error_at`; exact rational coefficients,
    :func:`_exact_difference_coefficients`, when float ones cannot tell), and moves ``m`` to
    the middle of the widest root-free gap while that fails or ``m`` is close to a root.

    Raises
    ------
    CriticalPrecisionError
        If no point of (a, b) gives a certified policy (breakpoints closer than float64
        separates).
    """
    m = 0.5 * (a + b)
    uncertain = 0
    for _ in range(8):
        diff, vals, bound = _improved(mdp, backward_induction(mdp, m).policy, m, exact=False)
        certain = bool(np.all((diff.inverse < 0) | (vals > bound)))
        if not certain:
            diff, vals, bound = _improved(mdp, diff.policy, m, exact=True)
            certain = bool(np.all((diff.inverse < 0) | (vals > bound)))
        uncertain = int(np.sum((diff.inverse >= 0) & (np.abs(vals) <= bound)))
        r = diff.roots[(diff.roots > a + ROOT_SNAP) & (diff.roots < b - ROOT_SNAP)]
        if certain and (r.size == 0 or np.abs(r - m).min() > 1e-6 * (b - a)):
            return diff, m
        pts = np.unique(np.concatenate([[a, b], r]))
        k = int(np.argmax(np.diff(pts)))
        m = 0.5 * (pts[k] + pts[k + 1])
    raise CriticalPrecisionError(
        f"critical_discount: no gamma-optimal policy could be certified in ({a!r}, {b!r}) "
        f"(T = {mdp.T}; {uncertain} action gaps at gamma = {float(m)!r} are below their "
        "float64 error bound even with exact coefficients): the gamma-optimal policy changes "
        "at breakpoints closer together than float64 can separate. Use a smaller horizon T, "
        "or evaluate single discounts with "
        "rt.tabular.solve.total_reward_range_of_gamma_optimal (its tie tolerance TIE_RTOL "
        "counts such near-ties as ties)"
    )


def _verify(mdp: MDP, diff: _Differences, g: float) -> None:
    """Backward induction at ``g`` must reproduce the polynomial values of the piece's policy."""
    V = backward_induction(mdp, g).V[:-1]  # (T, S)
    Vp = np.take_along_axis(_polyval(diff.C_Q, g), diff.policy[..., None], axis=2)[..., 0]
    scale = max(1.0, float(np.abs(V).max()))
    err = float(np.abs(V - Vp).max())
    if err > 1e-8 * scale:
        raise CriticalPrecisionError(
            f"critical_discount: polynomial values differ from backward induction by {err:.3g} "
            f"at gamma = {g!r} (ill-conditioned roots; T = {mdp.T}); use a smaller horizon T"
        )


def _merge_pieces(
    mdp: MDP,
    raw: list[tuple[Interval, np.ndarray, _Differences]],
    v1: np.ndarray,
    tol: float,
    over: str,
) -> list[Piece]:
    merged: list[tuple[Interval, np.ndarray]] = []
    for iv, mask, _ in raw:
        if merged and np.array_equal(merged[-1][1], mask):
            prev = merged[-1][0]
            merged[-1] = (Interval(prev.lo, iv.hi, prev.lo_closed, iv.hi_closed), mask)
        else:
            merged.append((iv, mask))
    pieces = []
    for iv, mask in merged:
        lo, hi = total_reward_range(mdp, mask)
        good = (mdp.mu @ lo >= mdp.mu @ v1 - tol) if over == "mu" else bool(np.all(lo >= v1 - tol))
        pieces.append(Piece(interval=iv, optimal_actions=mask, policy=np.argmax(mask, axis=-1),
                            total_range=(float(mdp.mu @ lo), float(mdp.mu @ hi)),
                            good=bool(good)))
    return pieces


def _merge_intervals(ivs: list[Interval]) -> list[Interval]:
    out: list[Interval] = []
    for iv in ivs:
        if out and out[-1].hi == iv.lo and (out[-1].hi_closed or iv.lo_closed):
            prev = out[-1]
            out[-1] = Interval(prev.lo, iv.hi, prev.lo_closed, iv.hi_closed)
        else:
            out.append(iv)
    return out
