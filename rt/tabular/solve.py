"""Backward induction and exact policy evaluation for finite-horizon MDPs (paper, Sec. 2).

Objective (see :mod:`rt.tabular.mdp`)::

    v_gamma^pi(s) = E^pi[ sum_{t=0}^{T-1} gamma^t R[t, s_t, a_t] + gamma^T R_T[s_T] | s_0 = s ]

for any ``gamma`` in [0, 1]; ``gamma = 1`` is the total reward ``v_1^pi``.

Tie-breaking rule
-----------------
At each (t, s) the actions whose value is within ``tie_tol(Q[t, s])`` of the maximum are
*optimal* (:meth:`Solution.optimal_actions`); the greedy policy picks the **smallest index**
among them.  ``tie_tol(q) = TIE_RTOL * max(1, max_a |q_a|)``.  Ties matter at ``gamma = 0``,
where many actions share the same immediate reward.

Arrays: ``V`` (T + 1, S) with ``V[T] = R_T``; ``Q`` (T, S, A); deterministic policies (T, S)
of action indices; stochastic policies (T, S, A) of probabilities.

Policy inputs (:func:`as_stochastic`)
-------------------------------------
``kind="actions"``: integer action indices (T, S) or stationary (S,).
``kind="probabilities"``: probabilities (T, S, A) or stationary (S, A).
``kind="auto"`` (the default) reads integer arrays as actions and floating arrays as
probabilities.  When ``T == S == A`` a floating (S, A) array has the shape of (T, S) actions
too; if its entries are also valid action indices (integers in [0, A)), the reading is
ambiguous and ``ValueError`` asks for ``kind`` (or an integer dtype).

Guards
------
Values are bounded by :meth:`~rt.tabular.mdp.MDP.value_bound`; the solvers raise
``ValueError`` ("values overflow float64 ...") instead of returning ``nan`` when it exceeds
:data:`~rt.tabular.mdp.VALUE_LIMIT`.  Their working arrays grow with ``T * S * A``; above
``max_bytes`` (default :data:`MAX_SOLVE_BYTES`) they raise ``ValueError`` naming ``T``, ``S``,
``A`` and the size before allocating (``max_bytes=None`` proceeds anyway).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from rt.tabular.mdp import MDP, check_gamma, real_array

#: Relative tolerance under which two action values count as tied.
TIE_RTOL = 1e-9
#: Default limit on the working memory of one solver call (bytes; 1 GiB).
MAX_SOLVE_BYTES = 2**30

PolicyKind = Literal["auto", "actions", "probabilities"]


def check_memory(
    what: str, mdp: MDP, nbytes: float, max_bytes: float | None = MAX_SOLVE_BYTES
) -> None:
    """Raise ``ValueError`` if ``what`` would allocate more than ``max_bytes`` for ``mdp``.

    Parameters
    ----------
    what : the operation, e.g. ``"backward induction"``.
    mdp : its MDP (for ``T``, ``S``, ``A`` in the message).
    nbytes : the bytes it would allocate.
    max_bytes : the limit; ``None`` disables the check.
    """
    if max_bytes is not None and nbytes > max_bytes:
        raise ValueError(
            f"{what} with T = {mdp.T}, S = {mdp.S}, A = {mdp.A} would allocate "
            f"{nbytes / 2**30:.3g} GiB, above max_bytes = {max_bytes / 2**30:.3g} GiB; "
            "lower the horizon T, or pass max_bytes=None to proceed anyway"
        )


def tie_tolerance(Q: np.ndarray) -> np.ndarray:
    """Per-(t, s) tolerance ``TIE_RTOL * max(1, max_a |Q|)``; shape ``Q.shape[:-1] + (1,)``."""
    return TIE_RTOL * np.maximum(1.0, np.abs(Q).max(axis=-1, keepdims=True))


def optimal_action_mask(Q: np.ndarray) -> np.ndarray:
    """Boolean mask of the actions within the tie tolerance of ``max_a Q`` (same shape as Q)."""
    return Q >= Q.max(axis=-1, keepdims=True) - tie_tolerance(Q)


def greedy(Q: np.ndarray) -> np.ndarray:
    """Smallest-index action among the tied maximisers of ``Q`` (…, A) -> (…) int."""
    return np.argmax(optimal_action_mask(Q), axis=-1)


@dataclass(frozen=True)
class Solution:
    """Result of :func:`backward_induction`.

    Attributes
    ----------
    V : (T + 1, S) optimal discounted values, ``V[T] = R_T``.
    Q : (T, S, A) optimal action values.
    policy : (T, S) greedy deterministic non-stationary policy (smallest-index tie rule).
    gamma : the discount used.
    mdp : the MDP solved (checked by :meth:`value`); ``None`` for a hand-built Solution.
    """

    V: np.ndarray
    Q: np.ndarray
    policy: np.ndarray
    gamma: float
    mdp: MDP | None = field(default=None, repr=False, compare=False)

    def optimal_actions(self) -> np.ndarray:
        """(T, S, A) bool: every action tied with the best one under the tie tolerance."""
        return optimal_action_mask(self.Q)

    def value(self, mdp: MDP | None = None) -> float:
        """``mu^T V[0]``, the optimal discounted value from the initial distribution.

        ``mdp`` defaults to the MDP solved; another one must equal it (``T``, ``S``, ``A``,
        ``P``, ``R``, ``R_T`` and ``mu``), else ``ValueError`` names what differs.
        """
        solved = self.mdp
        if mdp is None:
            if solved is None:
                raise ValueError("mdp is None and this Solution does not record its MDP")
            mdp = solved
        elif solved is not None and mdp is not solved:
            diff = solved.mismatch(mdp, ("T", "S", "A", "P", "R", "R_T", "mu"))
            if diff:
                raise ValueError(
                    f"mdp is not the MDP this Solution solved: {', '.join(diff)}"
                )
        if mdp.mu.shape != self.V[0].shape:
            raise ValueError(f"mdp has S = {mdp.S}, expected {self.V.shape[1]} as solved")
        return float(mdp.mu @ self.V[0])


def backward_induction(
    mdp: MDP, gamma: float, *, max_bytes: float | None = MAX_SOLVE_BYTES
) -> Solution:
    """Solve ``max_pi v_gamma^pi`` exactly by backward induction.

    ``Q[t] = R[t] + gamma * P V[t + 1]``, ``V[t] = max_a Q[t]``, ``V[T] = R_T``; the policy
    follows the module's tie rule (so ``Q[t, s, policy[t, s]]`` is within the tie tolerance
    of ``V[t, s]``).
    Vectorized over states and actions; one (sparse) matrix product per step.

    Parameters
    ----------
    mdp : the MDP.
    gamma : discount in [0, 1] (0 and 1 included).
    max_bytes : memory limit of ``V``, ``Q`` and ``policy`` (see the module docstring).

    Raises
    ------
    ValueError
        If the values may overflow float64, or the arrays exceed ``max_bytes``.
    """
    g = check_gamma(gamma)
    T, S, A = mdp.T, mdp.S, mdp.A
    check_memory("backward induction", mdp, 8.0 * ((T + 1) * S + T * S * A + T * S), max_bytes)
    mdp.check_value_range(g)
    V = np.empty((T + 1, S))
    Qa = np.empty((T, A, S))  # action-major work layout; Q below is its (T, S, A) view
    Ra = np.swapaxes(mdp.R, 1, 2)
    policy = np.empty((T, S), dtype=np.int64)
    V[T] = mdp.R_T
    for t in range(T - 1, -1, -1):
        q = Qa[t]
        np.multiply(mdp.expect_action_major(V[t + 1]), g, out=q)
        q += Ra[t]
        np.max(q, axis=0, out=V[t])
        # The tie rule of greedy(), with max_a |q| = max(max_a q, -min_a q).
        scale = np.maximum(V[t], -q.min(axis=0))
        np.maximum(scale, 1.0, out=scale)
        policy[t] = np.argmax(q >= V[t] - TIE_RTOL * scale, axis=0)
    Q = np.swapaxes(Qa, 1, 2)
    return Solution(V=V, Q=Q, policy=policy, gamma=g, mdp=mdp)


def as_stochastic(mdp: MDP, policy: np.ndarray, *, kind: PolicyKind = "auto") -> np.ndarray:
    """Validate a policy and return it as probabilities (T, S, A).

    Parameters
    ----------
    mdp : the MDP (for ``T``, ``S``, ``A``).
    policy : (T, S) or (S,) action indices, or (T, S, A) or (S, A) probabilities.
    kind : ``"actions"``, ``"probabilities"`` or ``"auto"`` (integer dtype -> actions,
        floating -> probabilities; see the module docstring for the ambiguous case).

    Raises
    ------
    ValueError
        For a wrong shape, dtype or ``kind``, an action out of range, a negative or
        non-finite probability, rows not summing to 1, or an ambiguous reading.
    """
    T, S, A = mdp.T, mdp.S, mdp.A
    if kind not in ("auto", "actions", "probabilities"):
        raise ValueError(f"kind = {kind!r}, expected 'auto', 'actions' or 'probabilities'")
    pi = np.asarray(policy)
    if np.iscomplexobj(pi) or pi.dtype == bool or pi.dtype == object:
        raise ValueError(f"policy has dtype {pi.dtype}, expected integer actions or real "
                         "probabilities")
    action_shape = pi.shape in ((S,), (T, S))
    prob_shape = pi.shape in ((S, A), (T, S, A))
    integer = np.issubdtype(pi.dtype, np.integer)
    if kind == "auto":
        if integer and action_shape:
            kind = "actions"
        elif prob_shape:
            if action_shape and np.all(np.isfinite(pi)) and np.all(pi == np.round(pi)) and (
                    np.all((pi >= 0) & (pi < A))):
                raise ValueError(
                    f"policy has shape {pi.shape} and dtype {pi.dtype}, which is ambiguous "
                    f"between (T, S) actions and (S, A) probabilities (T = S = A = {A}); pass "
                    "kind='actions' or kind='probabilities', or integer actions"
                )
            kind = "probabilities"
    if kind == "actions" and action_shape:
        if not integer:
            if not (np.all(np.isfinite(pi)) and np.all(pi == np.round(pi))):
                bad = np.argwhere(~np.isfinite(pi) | (pi != np.round(pi)))[0]
                raise ValueError(f"policy[{', '.join(map(str, bad))}] = "
                                 f"{float(pi[tuple(bad)])!r}, expected an integer action")
            pi = pi.astype(np.int64)
        idx = np.broadcast_to(pi, (T, S))
        if (idx < 0).any() or (idx >= A).any():
            t, s = (int(i) for i in np.argwhere((idx < 0) | (idx >= A))[0])
            raise ValueError(f"policy[t={t}, s={s}] = {idx[t, s]}, expected an action in [0, {A})")
        out = np.zeros((T, S, A))
        np.put_along_axis(out, idx[..., None], 1.0, axis=2)
        return out
    if kind == "probabilities" and prob_shape:
        probs = np.broadcast_to(real_array("policy", pi), (T, S, A))
        if not np.all(np.isfinite(probs)) or (probs < 0).any():
            t, s, a = (int(i) for i in np.argwhere(~np.isfinite(probs) | (probs < 0))[0])
            raise ValueError(f"policy[t={t}, s={s}, a={a}] = {float(probs[t, s, a])!r}, "
                             "expected a finite probability >= 0")
        sums = probs.sum(axis=2)
        if (np.abs(sums - 1) > 1e-8).any():
            t, s = (int(i) for i in np.argwhere(np.abs(sums - 1) > 1e-8)[0])
            raise ValueError(f"policy[t={t}, s={s}] sums to {sums[t, s]:.6g}, expected 1")
        return np.array(probs)
    expected = {
        "auto": "(T, S) or (S,) integer actions or (T, S, A) / (S, A) probabilities",
        "actions": "(T, S) or (S,) actions",
        "probabilities": "(T, S, A) or (S, A) probabilities",
    }[kind]
    raise ValueError(
        f"policy has shape {pi.shape} and dtype {pi.dtype}, expected {expected} "
        f"with T={T}, S={S}, A={A}"
    )


def evaluate(
    mdp: MDP,
    policy: np.ndarray,
    gamma: float = 1.0,
    *,
    kind: PolicyKind = "auto",
    max_bytes: float | None = MAX_SOLVE_BYTES,
) -> np.ndarray:
    """Exact value ``V`` (T + 1, S) of any (non-stationary, possibly stochastic) policy.

    ``V[t] = sum_a pi[t, :, a] (R[t] + gamma P V[t + 1])``; ``gamma = 1`` gives the total reward.
    ``kind`` says how to read ``policy`` (:func:`as_stochastic`); ``max_bytes`` limits the
    (T, S, A) probabilities and ``V`` (module docstring).
    """
    g = check_gamma(gamma)
    check_memory("policy evaluation", mdp, 8.0 * (mdp.T * mdp.S * mdp.A + (mdp.T + 1) * mdp.S),
                 max_bytes)
    mdp.check_value_range(g)
    pi = as_stochastic(mdp, policy, kind=kind)
    V = np.empty((mdp.T + 1, mdp.S))
    V[mdp.T] = mdp.R_T
    for t in range(mdp.T - 1, -1, -1):
        V[t] = np.einsum("sa,sa->s", pi[t], mdp.R[t] + g * mdp.expect(V[t + 1]))
    return V


def policy_value(
    mdp: MDP, policy: np.ndarray, gamma: float = 1.0, *, kind: PolicyKind = "auto"
) -> float:
    """``mu^T V^pi_gamma[0]``: the expected objective from the initial distribution.

    ``kind`` as in :func:`as_stochastic`.
    """
    return float(mdp.mu @ evaluate(mdp, policy, gamma, kind=kind)[0])


def total_reward_of_gamma_optimal(
    mdp: MDP, gamma: float, surrogate: MDP | None = None
) -> float:
    """``v_1^{pi_gamma}``: total (undiscounted) reward from ``mu`` of the gamma-optimal policy.

    ``pi_gamma`` is :func:`backward_induction`'s greedy policy (smallest-index tie rule) for
    ``surrogate`` if given (an MDP with the same dynamics and a surrogate reward r~, e.g.
    from :mod:`rt.tabular.surrogate`), else for ``mdp``; its total reward is always measured
    with ``mdp``'s (true) reward.  A surrogate with another ``T``, ``S``, ``A``, ``P`` or
    ``mu`` raises ``ValueError`` naming the difference.
    """
    planner = mdp if surrogate is None else surrogate
    diff = mdp.mismatch(planner, ("T", "S", "A", "P", "mu"))
    if diff:
        raise ValueError(
            f"surrogate differs from mdp: {', '.join(diff)}; expected the same dynamics "
            "(T, S, A, P, mu) with another reward"
        )
    return policy_value(mdp, backward_induction(planner, gamma).policy, 1.0)


def total_reward_range(mdp: MDP, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of ``v_1^pi[0]`` over the deterministic policies restricted to ``allowed``.

    Parameters
    ----------
    mdp : the MDP.
    allowed : (T, S, A) bool, the actions a policy may pick at each (t, s) (each row
        non-empty).

    Returns
    -------
    (lo (S,), hi (S,)): exact pessimistic and optimistic backward induction of the total
    reward (gamma = 1) over the allowed actions.
    """
    lo = np.array(mdp.R_T, dtype=float)
    hi = lo.copy()
    for t in range(mdp.T - 1, -1, -1):
        lo = np.where(allowed[t], mdp.R[t] + mdp.expect(lo), np.inf).min(axis=1)
        hi = np.where(allowed[t], mdp.R[t] + mdp.expect(hi), -np.inf).max(axis=1)
    return lo, hi


def total_reward_range_of_gamma_optimal(
    mdp: MDP, gamma: float, *, max_bytes: float | None = MAX_SOLVE_BYTES
) -> tuple[float, float]:
    """(min, max) of ``v_1^pi`` from ``mu`` over *all* gamma-optimal deterministic policies.

    The gamma-optimal set is every policy that picks, at each (t, s), one of the actions of
    :meth:`Solution.optimal_actions`.  Computed exactly by a pessimistic and an optimistic
    backward induction of the total reward restricted to those actions
    (:func:`total_reward_range`).
    """
    sol = backward_induction(mdp, gamma, max_bytes=max_bytes)
    mdp.check_value_range(1.0)
    lo, hi = total_reward_range(mdp, sol.optimal_actions())
    return float(mdp.mu @ lo), float(mdp.mu @ hi)
