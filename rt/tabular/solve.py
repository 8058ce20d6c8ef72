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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rt.tabular.mdp import MDP, check_gamma

#: Relative tolerance under which two action values count as tied.
TIE_RTOL = 1e-9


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
    """

    V: np.ndarray
    Q: np.ndarray
    policy: np.ndarray
    gamma: float

    def optimal_actions(self) -> np.ndarray:
        """(T, S, A) bool: every action tied with the best one under the tie tolerance."""
        return optimal_action_mask(self.Q)

    def value(self, mdp: MDP) -> float:
        """``mu^T V[0]``, the optimal discounted value from the initial distribution."""
        return float(mdp.mu @ self.V[0])


def backward_induction(mdp: MDP, gamma: float) -> Solution:
    """Solve ``max_pi v_gamma^pi`` exactly by backward induction.

    ``Q[t] = R[t] + gamma * P V[t + 1]``, ``V[t] = max_a Q[t]``, ``V[T] = R_T``; the policy
    follows the module's tie rule (so ``Q[t, s, policy[t, s]]`` is within the tie tolerance
    of ``V[t, s]``).
    Vectorized over states and actions; one (sparse) matrix product per step.

    Parameters
    ----------
    mdp : the MDP.
    gamma : discount in [0, 1] (0 and 1 included).
    """
    g = check_gamma(gamma)
    T, S, A = mdp.T, mdp.S, mdp.A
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
    return Solution(V=V, Q=Q, policy=policy, gamma=g)


def as_stochastic(mdp: MDP, policy: np.ndarray) -> np.ndarray:
    """Validate a policy and return it as probabilities (T, S, A).

    Accepts (T, S) action indices, (S,) stationary indices, (T, S, A) or (S, A) probabilities.
    """
    T, S, A = mdp.T, mdp.S, mdp.A
    pi = np.asarray(policy)
    if pi.shape in ((S,), (T, S)) and np.issubdtype(pi.dtype, np.integer):
        idx = np.broadcast_to(pi, (T, S))
        if (idx < 0).any() or (idx >= A).any():
            t, s = (int(i) for i in np.argwhere((idx < 0) | (idx >= A))[0])
            raise ValueError(f"policy[t={t}, s={s}] = {idx[t, s]}, expected an action in [0, {A})")
        out = np.zeros((T, S, A))
        np.put_along_axis(out, idx[..., None], 1.0, axis=2)
        return out
    if pi.shape in ((S, A), (T, S, A)):
        probs = np.broadcast_to(np.asarray(pi, dtype=float), (T, S, A))
        if not np.all(np.isfinite(probs)) or (probs < 0).any():
            t, s, a = (int(i) for i in np.argwhere(~np.isfinite(probs) | (probs < 0))[0])
            raise ValueError(f"policy[t={t}, s={s}, a={a}] = {float(probs[t, s, a])!r}, "
                             "expected a finite probability >= 0")
        sums = probs.sum(axis=2)
        if (np.abs(sums - 1) > 1e-8).any():
            t, s = (int(i) for i in np.argwhere(np.abs(sums - 1) > 1e-8)[0])
            raise ValueError(f"policy[t={t}, s={s}] sums to {sums[t, s]:.6g}, expected 1")
        return np.array(probs)
    raise ValueError(
        f"policy has shape {pi.shape} and dtype {pi.dtype}, expected (T, S) or (S,) integer "
        f"actions or (T, S, A) / (S, A) probabilities with T={T}, S={S}, A={A}"
    )


def evaluate(mdp: MDP, policy: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    """Exact value ``V`` (T + 1, S) of any (non-stationary, possibly stochastic) policy.

    ``V[t] = sum_a pi[t, :, a] (R[t] + gamma P V[t + 1])``; ``gamma = 1`` gives the total reward.
    """
    g = check_gamma(gamma)
    pi = as_stochastic(mdp, policy)
    V = np.empty((mdp.T + 1, mdp.S))
    V[mdp.T] = mdp.R_T
    for t in range(mdp.T - 1, -1, -1):
        V[t] = np.einsum("sa,sa->s", pi[t], mdp.R[t] + g * mdp.expect(V[t + 1]))
    return V


def policy_value(mdp: MDP, policy: np.ndarray, gamma: float = 1.0) -> float:
    """``mu^T V^pi_gamma[0]``: the expected objective from the initial distribution."""
    return float(mdp.mu @ evaluate(mdp, policy, gamma)[0])


def total_reward_of_gamma_optimal(
    mdp: MDP, gamma: float, surrogate: MDP | None = None
) -> float:
    """``v_1^{pi_gamma}``: total (undiscounted) reward from ``mu`` of the gamma-optimal policy.

    ``pi_gamma`` is :func:`backward_induction`'s greedy policy (smallest-index tie rule) for
    ``surrogate`` if given (an MDP with the same dynamics and a surrogate reward r~, e.g.
    from :mod:`rt.tabular.surrogate`), else for ``mdp``; its total reward is always measured
    with ``mdp``'s (true) reward.
    """
    planner = mdp if surrogate is None else surrogate
    if planner.S != mdp.S or planner.A != mdp.A or planner.T != mdp.T:
        raise ValueError(
            f"surrogate has (S, A, T) = {(planner.S, planner.A, planner.T)}, "
            f"expected {(mdp.S, mdp.A, mdp.T)} as in mdp"
        )
    return policy_value(mdp, backward_induction(planner, gamma).policy, 1.0)


def total_reward_range_of_gamma_optimal(mdp: MDP, gamma: float) -> tuple[float, float]:
    """(min, max) of ``v_1^pi`` from ``mu`` over *all* gamma-optimal deterministic policies.

    The gamma-optimal set is every policy that picks, at each (t, s), one of the actions of
    :meth:`Solution.optimal_actions`.  Computed exactly by a pessimistic and an optimistic
    backward induction of the total reward restricted to those actions.
    """
    sol = backward_induction(mdp, gamma)
    allowed = sol.optimal_actions()
    lo = np.empty((mdp.T + 1, mdp.S))
    hi = np.empty((mdp.T + 1, mdp.S))
    lo[mdp.T] = hi[mdp.T] = mdp.R_T
    for t in range(mdp.T - 1, -1, -1):
        qlo = mdp.R[t] + mdp.expect(lo[t + 1])
        qhi = mdp.R[t] + mdp.expect(hi[t + 1])
        lo[t] = np.where(allowed[t], qlo, np.inf).min(axis=1)
        hi[t] = np.where(allowed[t], qhi, -np.inf).max(axis=1)
    return float(mdp.mu @ lo[0]), float(mdp.mu @ hi[0])
