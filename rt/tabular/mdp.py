"""The finite-horizon MDP value object and its validation (paper, Sec. 2 "Preliminaries").

Conventions used throughout :mod:`rt.tabular`
---------------------------------------------
* ``S`` states, ``A`` actions, horizon ``T`` (number of decisions).
* ``P``: (S, A, S) with ``P[s, a, s'] = Pr(s' | s, a)``; or, for large sparse worlds, a
  ``scipy.sparse`` matrix of shape (S * A, S) whose row ``s * A + a`` is ``P[s, a, :]``.
* Rewards are stored canonically as ``R``: (T, S, A), the expected reward of taking ``a`` in
  ``s`` at step ``t``, plus a terminal reward ``R_T``: (S,) earned in the state reached after
  the last decision.  The gamma-discounted objective of a trajectory is

      sum_{t=0}^{T-1} gamma^t R[t, s_t, a_t] + gamma^T R_T[s_T],

  which is the paper's ``sum_{t=0}^{T} gamma^t r_t`` with ``r_T = R_T(s_T)``.  ``gamma = 1``
  gives the total reward; ``0^0 = 1``.
* Accepted reward inputs (``reward_kind="auto"`` infers them from the shape):

  ============================  ===================  =========================================
  kind                          shape                meaning
  ============================  ===================  =========================================
  ``"state"``                   (S,)                 ``r(s_t)`` for t = 0..T (terminal included)
  ``"state_action"``            (S, A)               ``r(s_t, a_t)`` for t < T, ``R_T = 0``
  ``"time_state"``              (T, S) or (T+1, S)   ``r_t(s_t)``; row T, if given, is ``R_T``
  ``"time_state_action"``       (T, S, A)            ``r_t(s_t, a_t)``, ``R_T = 0``
  ============================  ===================  =========================================

  ``r_terminal`` (S,) overrides ``R_T`` for any kind.
* Terminal (absorbing) states: ``terminal`` (S,) bool; every action in a terminal state must
  return to it with probability 1.  Episodes of the gymnasium adapters end there.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
import scipy.sparse as sp

RewardKind = Literal["auto", "state", "state_action", "time_state", "time_state_action"]

#: Tolerance on row sums of ``P`` and on ``mu`` summing to one.
PROB_ATOL = 1e-8
#: Largest value bound (:meth:`MDP.value_bound`) accepted by the solvers.
VALUE_LIMIT = float(np.finfo(float).max) / 4


def _finite_or_raise(name: str, x: np.ndarray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name}[{', '.join(map(str, idx))}] is {float(x[idx])!r}, expected a finite number"
        )


def real_array(name: str, x: object) -> np.ndarray:
    """``np.asarray(x, dtype=float)``, raising ``ValueError`` naming ``name`` for complex input.

    numpy would silently drop the imaginary part (with only a ``ComplexWarning``).
    """
    try:
        arr = np.asarray(x)
    except ValueError as e:  # a ragged nested list ("inhomogeneous shape ...")
        raise ValueError(f"{name} is ragged (rows of different lengths): {e}") from None
    if np.iscomplexobj(arr):
        raise ValueError(f"{name} has complex dtype {arr.dtype}, expected real numbers")
    try:
        return np.asarray(arr, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} has dtype {arr.dtype} and cannot be read as real numbers"
        ) from None


def check_finite(name: str, value: float) -> float:
    """Return ``float(value)`` or raise ``ValueError`` naming ``name`` if it is not finite."""
    if isinstance(value, (bool, np.bool_)) or np.iscomplexobj(value):
        raise ValueError(f"{name} = {value!r}, expected a finite real number")
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name} = {value!r}, expected a finite number")
    return v


def check_gamma(gamma: float, name: str = "gamma") -> float:
    """Return ``float(gamma)`` or raise ``ValueError`` if it is not a number in [0, 1].

    Booleans are rejected (``gamma=True`` is almost certainly a mistake, not ``1.0``).
    """
    if isinstance(gamma, (bool, np.bool_)):
        raise ValueError(f"{name} = {gamma!r} is a bool, expected a number in [0, 1]")
    try:
        g = float(gamma)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} = {gamma!r} is not a number, expected a value in [0, 1]"
        ) from None
    if not (0.0 <= g <= 1.0):  # also rejects NaN
        raise ValueError(f"{name} = {gamma!r}, expected a value in [0, 1]")
    return g


def _check_atol(atol: object) -> float:
    """``atol`` as a float, raising ``ValueError`` unless it is a finite number >= 0."""
    if isinstance(atol, (bool, np.bool_)) or not isinstance(atol, (int, float, np.number)):
        raise ValueError(f"atol = {atol!r}, expected a finite number >= 0")
    try:
        tol = check_finite("atol", atol)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"atol = {atol!r}, expected a finite number >= 0") from None
    if tol < 0:
        raise ValueError(f"atol = {atol!r}, expected a finite number >= 0")
    return tol


def _fmt_sum(x: float) -> str:
    """A probability sum for an error message: 6 digits, or all of them if that reads as 1."""
    short = f"{x:.6g}"
    return repr(float(x)) if short == "1" else short


def _check_horizon(T: object) -> int:
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)):
        raise ValueError(f"T = {T!r}, expected an integer >= 1")
    if T < 1:
        raise ValueError(f"T = {T}, expected an integer >= 1")
    return int(T)


def _check_dense_P(P: np.ndarray, atol: float) -> np.ndarray:
    if P.ndim != 3 or P.shape[0] != P.shape[2] or P.shape[0] < 1 or P.shape[1] < 1:
        raise ValueError(f"P has shape {P.shape}, expected (S, A, S) with S, A >= 1")
    _finite_or_raise("P", P)
    neg = P < 0
    if neg.any():
        s, a, s2 = (int(i) for i in np.argwhere(neg)[0])
        raise ValueError(
            f"P[s={s}, a={a}, s'={s2}] = {float(P[s, a, s2])!r}, expected a probability >= 0"
        )
    sums = P.sum(axis=2)
    off = np.abs(sums - 1.0) > atol
    if off.any():
        s, a = (int(i) for i in np.argwhere(off)[0])
        raise ValueError(f"P[s={s}, a={a}] sums to {_fmt_sum(sums[s, a])}, expected 1")
    return P


def _check_sparse_P(P: sp.sparray | sp.spmatrix, A: int, atol: float) -> sp.csr_array:
    if np.issubdtype(P.dtype, np.complexfloating):
        raise ValueError(f"P has complex dtype {P.dtype}, expected real numbers")
    P = sp.csr_array(P, dtype=float)
    rows, S = P.shape
    if A < 1 or S < 1 or rows != S * A:
        raise ValueError(
            f"sparse P has shape {P.shape}, expected (S * A, S) with S >= 1 and A = {A} >= 1"
        )
    P.sum_duplicates()
    if not np.all(np.isfinite(P.data)):
        k = int(np.argmax(~np.isfinite(P.data)))
        row = int(np.searchsorted(P.indptr, k, side="right") - 1)
        raise ValueError(
            f"P[s={row // A}, a={row % A}, s'={int(P.indices[k])}] = {float(P.data[k])!r}, "
            "expected a finite probability"
        )
    if (P.data < 0).any():
        k = int(np.argmax(P.data < 0))
        row = int(np.searchsorted(P.indptr, k, side="right") - 1)
        raise ValueError(
            f"P[s={row // A}, a={row % A}, s'={int(P.indices[k])}] = {float(P.data[k])!r}, "
            "expected a probability >= 0"
        )
    sums = np.asarray(P.sum(axis=1)).ravel()
    off = np.abs(sums - 1.0) > atol
    if off.any():
        row = int(np.argmax(off))
        raise ValueError(
            f"P[s={row // A}, a={row % A}] sums to {_fmt_sum(sums[row])}, expected 1"
        )
    return P


def canonical_reward(
    r: np.ndarray,
    S: int,
    A: int,
    T: int,
    reward_kind: RewardKind = "auto",
    r_terminal: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Map any accepted reward input to ``(R, R_T)`` of shapes (T, S, A) and (S,).

    See the module docstring for the accepted kinds.  Raises ``ValueError`` naming the field
    for a wrong shape, an ambiguous shape (pass ``reward_kind``) or a non-finite entry.
    """
    r = np.array(real_array("r", r))  # a private copy: R may be a read-only broadcast view of it
    kind = reward_kind
    if kind == "auto":
        candidates = []
        if r.shape == (S,):
            candidates.append("state")
        if r.shape == (S, A):
            candidates.append("state_action")
        if r.shape in ((T, S), (T + 1, S)):
            candidates.append("time_state")
        if r.shape == (T, S, A):
            candidates.append("time_state_action")
        if not candidates:
            raise ValueError(
                f"r has shape {r.shape}, expected one of (S,)={(S,)}, (S, A)={(S, A)}, "
                f"(T, S)={(T, S)}, (T+1, S)={(T + 1, S)} or (T, S, A)={(T, S, A)}"
            )
        if len(candidates) > 1:
            raise ValueError(
                f"r has shape {r.shape}, which is ambiguous between {candidates}; "
                "pass reward_kind explicitly"
            )
        kind = candidates[0]
    expected = {
        "state": [(S,)],
        "state_action": [(S, A)],
        "time_state": [(T, S), (T + 1, S)],
        "time_state_action": [(T, S, A)],
    }
    if kind not in expected:
        raise ValueError(f"reward_kind = {reward_kind!r}, expected one of {['auto', *expected]}")
    if r.shape not in expected[kind]:
        raise ValueError(f"r has shape {r.shape}, expected {expected[kind]} for {kind!r}")
    _finite_or_raise("r", r)
    R_T = np.zeros(S)
    if kind == "state":
        R = np.broadcast_to(r[None, :, None], (T, S, A))
        R_T = r.copy()
    elif kind == "state_action":
        R = np.broadcast_to(r[None], (T, S, A))
    elif kind == "time_state":
        R = np.broadcast_to(r[:T, :, None], (T, S, A))
        if r.shape[0] == T + 1:
            R_T = r[T].copy()
    else:
        R = r.copy()
    if r_terminal is not None:
        R_T = real_array("r_terminal", r_terminal)
        if R_T.shape != (S,):
            raise ValueError(f"r_terminal has shape {R_T.shape}, expected (S,) = {(S,)}")
        _finite_or_raise("r_terminal", R_T)
        R_T = R_T.copy()
    return R, R_T


@dataclass(frozen=True, eq=False)
class MDP:
    """A validated finite-horizon MDP (immutable).

    Build it with :meth:`MDP.create` (or :func:`make_mdp`), which validates every field.

    Attributes
    ----------
    P : ndarray (S, A, S) or scipy.sparse.csr_array (S * A, S)
        Transition kernel, ``P[s, a, s'] = Pr(s' | s, a)``.
    R : ndarray (T, S, A)
        Expected reward at step ``t`` for action ``a`` in state ``s`` (read-only; a
        broadcast view without copies when the reward does not depend on ``t``).
    R_T : ndarray (S,)
        Terminal reward earned in ``s_T``.
    T : int
        Horizon (number of decisions), ``T >= 1``.
    mu : ndarray (S,)
        Initial state distribution.
    terminal : ndarray (S,) of bool
        Absorbing states where episodes end.
    """

    P: np.ndarray | sp.csr_array
    R: np.ndarray
    R_T: np.ndarray
    T: int
    mu: np.ndarray
    terminal: np.ndarray

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(
        cls,
        P: np.ndarray | sp.sparray | sp.spmatrix,
        r: np.ndarray,
        T: int,
        mu: np.ndarray | None = None,
        *,
        terminal: np.ndarray | None = None,
        r_terminal: np.ndarray | None = None,
        reward_kind: RewardKind = "auto",
        n_actions: int | None = None,
        atol: float = PROB_ATOL,
    ) -> MDP:
        """Validate the inputs and build an :class:`MDP`.

        Parameters
        ----------
        P : array (S, A, S), or scipy.sparse (S * A, S) together with ``n_actions``.
        r : reward in any of the shapes of the module docstring.
        T : horizon, integer >= 1.
        mu : (S,) initial distribution; uniform if omitted.
        terminal : (S,) bool mask of absorbing states; none if omitted.
        r_terminal : (S,) terminal reward overriding the one implied by ``r``.
        reward_kind : how to read ``r`` when its shape is ambiguous.
        n_actions : number of actions, required for a sparse ``P``.
        atol : tolerance on probability sums, a finite number >= 0.

        Raises
        ------
        ValueError
            Naming the field, the index and the value of the first malformed entry.
        """
        T = _check_horizon(T)
        atol = _check_atol(atol)
        if sp.issparse(P):
            if n_actions is None:
                raise ValueError("n_actions is None, expected the number of actions for a sparse P")
            Pc: np.ndarray | sp.csr_array = _check_sparse_P(P, int(n_actions), atol)
            S, A = Pc.shape[1], int(n_actions)
        else:
            Pd = real_array("P", P)
            Pc = _check_dense_P(Pd, atol).copy()
            S, A = Pd.shape[0], Pd.shape[1]
            if n_actions is not None and n_actions != A:
                raise ValueError(f"n_actions = {n_actions}, but P has {A} actions")
        R, R_T = canonical_reward(r, S, A, T, reward_kind, r_terminal)
        if mu is None:
            mu_arr = np.full(S, 1.0 / S)
        else:
            mu_arr = real_array("mu", mu)
            if mu_arr.shape != (S,):
                raise ValueError(f"mu has shape {mu_arr.shape}, expected (S,) = {(S,)}")
            _finite_or_raise("mu", mu_arr)
            if (mu_arr < 0).any():
                s = int(np.argmax(mu_arr < 0))
                raise ValueError(f"mu[s={s}] = {float(mu_arr[s])!r}, expected a probability >= 0")
            if abs(mu_arr.sum() - 1.0) > atol:
                raise ValueError(f"mu sums to {_fmt_sum(mu_arr.sum())}, expected 1")
            mu_arr = mu_arr.copy()
        if terminal is None:
            term = np.zeros(S, dtype=bool)
        else:
            term = np.asarray(terminal)
            if term.shape != (S,) or term.dtype != bool:
                raise ValueError(
                    f"terminal has shape {term.shape} and dtype {term.dtype}, expected (S,) bool"
                )
            term = term.copy()
            for s in np.flatnonzero(term):
                stay = _row(Pc, A, int(s))[:, s]
                if np.any(np.abs(stay - 1.0) > atol):
                    a = int(np.argmax(np.abs(stay - 1.0) > atol))
                    raise ValueError(
                        f"P[s={s}, a={a}, s'={s}] = {stay[a]:.6g} for terminal state {s}, "
                        "expected 1 (terminal states are absorbing)"
                    )
        for arr in (R, R_T, mu_arr, term):
            arr.setflags(write=False)
        if isinstance(Pc, np.ndarray):
            Pc.setflags(write=False)
        return cls(P=Pc, R=R, R_T=R_T, T=T, mu=mu_arr, terminal=term)

    @classmethod
    def from_pymdptoolbox(
        cls, P: np.ndarray, R: np.ndarray, T: int, mu: np.ndarray | None = None, **kw
    ) -> MDP:
        """Adapter from pymdptoolbox's layout: ``P`` (A, S, S) and ``R`` (S,), (S, A) or (A, S, S).

        pymdptoolbox's ``FiniteHorizon`` earns rewards for t < T only, so a state reward (S,)
        is mapped to ``r(s, a) = R[s]`` with zero terminal reward, matching its value function.
        """
        P = np.asarray(P, dtype=float)
        if P.ndim != 3 or P.shape[1] != P.shape[2]:
            raise ValueError(f"P has shape {P.shape}, expected pymdptoolbox's (A, S, S)")
        A, S, _ = P.shape
        R = np.asarray(R, dtype=float)
        if R.shape == (S,):
            r = np.repeat(R[:, None], A, axis=1)
        elif R.shape == (S, A):
            r = R
        elif R.shape == (A, S, S):
            r = np.einsum("ast,ast->sa", P, R)
        else:
            raise ValueError(f"R has shape {R.shape}, expected (S,), (S, A) or (A, S, S)")
        return cls.create(np.transpose(P, (1, 0, 2)), r, T, mu, reward_kind="state_action", **kw)

    # ------------------------------------------------------------------ shapes
    @property
    def S(self) -> int:
        """Number of states."""
        return int(self.P.shape[-1])

    @property
    def A(self) -> int:
        """Number of actions."""
        return int(self.R.shape[2])

    @property
    def is_sparse(self) -> bool:
        """Whether ``P`` is stored as a scipy sparse (S * A, S) matrix."""
        return sp.issparse(self.P)

    # ------------------------------------------------------------------ checks
    def value_bound(self, gamma: float = 1.0) -> float:
        """Upper bound on ``|v_gamma^pi|`` over all policies, states and steps.

        ``sum_{t<T} gamma^t max|R[t]| + gamma^T max|R_T|`` (``inf`` when it overflows
        float64); every value and action value of backward induction is at most this.
        """
        g = check_gamma(gamma)
        with np.errstate(over="ignore", invalid="ignore", under="ignore"):
            disc = g ** np.arange(self.T + 1, dtype=float)
            bound = float(disc[:-1] @ self._reward_scale) + disc[-1] * self._terminal_scale
        return bound if np.isfinite(bound) else float("inf")

    def check_value_range(self, gamma: float = 1.0) -> None:
        """Raise ``ValueError`` if the gamma-discounted values may overflow float64.

        Values are bounded by :meth:`value_bound`; it must stay below
        :data:`VALUE_LIMIT` (a quarter of the largest float, leaving room for the sums of
        backward induction and its tie tolerance).
        """
        bound = self.value_bound(gamma)
        if not bound <= VALUE_LIMIT:
            raise ValueError(
                f"values overflow float64: |r| * T = {float(self._reward_scale.max()):.3g} * "
                f"{self.T} (+ |r_T| = {self._terminal_scale:.3g}) bounds |V| by {bound:.3g} at "
                f"gamma = {float(gamma)!r}, expected <= {VALUE_LIMIT:.3g}; rescale the rewards"
            )

    @cached_property
    def _reward_scale(self) -> np.ndarray:
        """(T,) ``max_{s, a} |R[t, s, a]|`` (cached; no (T, S, A) temporary)."""
        R = self.R
        if R.strides[0] == 0:  # time-independent broadcast view
            return np.full(self.T, float(np.abs(R[0]).max()))
        return np.maximum(R.max(axis=(1, 2)), -R.min(axis=(1, 2)))

    @cached_property
    def _terminal_scale(self) -> float:
        return float(np.abs(self.R_T).max())

    def mismatch(
        self, other: MDP, fields: tuple[str, ...] = ("T", "S", "A", "P", "mu")
    ) -> list[str]:
        """The ``fields`` in which ``other`` differs from this MDP, each with a description.

        Compares ``T``, ``S``, ``A`` by value and the arrays ``P``, ``mu``, ``R``, ``R_T``,
        ``terminal`` by exact equality (shared arrays are equal without a scan).  An empty
        list means equal in every field asked for.
        """
        out: list[str] = []
        for name in fields:
            if name in ("T", "S", "A"):
                a, b = getattr(self, name), getattr(other, name)
                if a != b:
                    out.append(f"{name} = {b} (expected {a})")
                continue
            if out and name in ("P", "mu", "R", "R_T", "terminal") and any(
                d.split(" ")[0] in ("S", "A", "T") for d in out
            ):
                continue  # shapes already differ
            x, y = getattr(self, name), getattr(other, name)
            if x is y:
                continue
            if sp.issparse(x) and sp.issparse(y):
                equal = x.shape == y.shape and (sp.csr_array(x) != sp.csr_array(y)).nnz == 0
            elif name == "P" and (sp.issparse(x) or sp.issparse(y)):  # mixed storage
                equal = np.array_equal(self.dense_P(), other.dense_P())
            else:
                equal = np.array_equal(np.asarray(x), np.asarray(y))
            if not equal:
                out.append(f"{name} differs")
        return out

    # ------------------------------------------------------------------ operations
    def expect(self, v: np.ndarray) -> np.ndarray:
        """``(P v)[s, a] = sum_s' P[s, a, s'] v[s']``.

        Parameters
        ----------
        v : (S,) or (S, K)

        Returns
        -------
        (S, A) or (S, A, K)
        """
        v = np.asarray(v, dtype=float)
        out = self.P @ v if self.is_sparse else np.tensordot(self.P, v, axes=([2], [0]))
        return np.asarray(out).reshape((self.S, self.A) + v.shape[1:])

    @cached_property
    def _P_action_major(self) -> np.ndarray | sp.csr_array:
        """``P`` as an (A * S, S) matrix whose row ``a * S + s`` is ``P[s, a, :]`` (cached)."""
        if self.is_sparse:
            order = np.arange(self.S * self.A).reshape(self.S, self.A).T.ravel()
            return sp.csr_array(self.P[order])
        P_asn = np.ascontiguousarray(np.transpose(self.P, (1, 0, 2)))
        return P_asn.reshape(self.A * self.S, self.S)

    def expect_action_major(self, v: np.ndarray) -> np.ndarray:
        """``(P v)[a, s] = sum_s' P[s, a, s'] v[s']`` as an (A, S) array, for v: (S,).

        The layout the backward induction works in: reductions over actions then run along
        the long, contiguous state axis.
        """
        return np.asarray(self._P_action_major @ np.asarray(v, dtype=float)).reshape(self.A, self.S)

    def dense_P(self) -> np.ndarray:
        """``P`` as a dense (S, A, S) array (a copy for sparse storage)."""
        if self.is_sparse:
            return self.P.toarray().reshape(self.S, self.A, self.S)
        return np.asarray(self.P)

    def with_reward(
        self,
        r: np.ndarray,
        *,
        r_terminal: np.ndarray | None = None,
        reward_kind: RewardKind = "auto",
    ) -> MDP:
        """The same dynamics with another (validated) reward, e.g. a surrogate r~."""
        R, R_T = canonical_reward(r, self.S, self.A, self.T, reward_kind, r_terminal)
        R.setflags(write=False)
        R_T.setflags(write=False)
        return MDP(P=self.P, R=R, R_T=R_T, T=self.T, mu=self.mu, terminal=self.terminal)

    def with_horizon(self, T: int) -> MDP:
        """The same MDP with horizon ``T`` (requires a time-independent ``R``)."""
        T = _check_horizon(T)
        if not np.all(self.R == self.R[:1]):
            raise ValueError(
                "with_horizon needs a time-independent reward R; this MDP's varies with t"
            )
        R = np.broadcast_to(self.R[:1], (T, self.S, self.A))  # read-only view, no (T, S, A) copy
        return MDP(P=self.P, R=R, R_T=self.R_T, T=T, mu=self.mu, terminal=self.terminal)

    def __repr__(self) -> str:
        storage = "sparse" if self.is_sparse else "dense"
        return f"MDP(S={self.S}, A={self.A}, T={self.T}, P={storage})"


def _row(P: np.ndarray | sp.csr_array, A: int, s: int) -> np.ndarray:
    """``P[s, :, :]`` as a dense (A, S) array."""
    if sp.issparse(P):
        return P[s * A : (s + 1) * A].toarray()
    return np.asarray(P[s])


def make_mdp(*args, **kwargs) -> MDP:
    """Shorthand for :meth:`MDP.create`."""
    return MDP.create(*args, **kwargs)
