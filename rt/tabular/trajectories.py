"""Trajectories, sub-trajectory returns, discounted occupancy features and ranked pairs
(paper, Sec. 4: eq. (loss), Remark "tabular", eq. (diff objective)).

Storage (:class:`Trajectories`)
-------------------------------
``K`` trajectories of an MDP with horizon ``T`` are stored as arrays:

* ``states``: (K, T + 1) int, ``s_0 .. s_T``;
* ``actions``: (K, T) int, ``a_0 .. a_{T-1}``;
* ``rewards``: (K, T) float, ``r_t = R[t, s_t, a_t]`` (the MDP's *expected* reward);
* ``terminal_rewards``: (K,) float, ``r_T = R_T[s_T]``;
* ``lengths``: (K,) int, the number of decisions before the episode ends;
* ``probabilities``: (K,) float for an enumeration (None for samples).

When episodes end.  An episode ends at the first ``t`` with ``s_t`` terminal (absorbing), so
``lengths[k] = min{t : terminal[s_t]}`` (``T`` when it never gets there).  The arrays are **not**
cut there: the agent stays in the absorbing state until ``T`` and its rewards keep being
recorded, exactly as :func:`rt.tabular.solve.backward_induction` and
:func:`rt.tabular.solve.policy_value` count them.  This is what makes ``phi^T r~`` below equal
the discounted r~-objective that the planner maximizes (a terminal state's r~ counts at every
``t`` it is occupied); in the paper's worlds the goal's reward is 0, so the total reward is
the same as that of the cut episode.

Hand-built trajectories (:meth:`Trajectories.from_paths`) may be shorter than ``T + 1``; the
missing entries are ``-1`` ("no state"), contribute no feature and no reward.

Features (Remark "tabular")
---------------------------
For a sub-trajectory ``tau^n`` (the part from step ``n`` on) and a stationary r~ (S,)::

    phi(tau^n)[s] = sum_{t=n}^{T} gamma^(t-n) 1(s = s_t),          phi: (S,)

and for a time-dependent r~ (T + 1, S) with **absolute** time indices (r~(s_t, t), the reward
the planner sees at step ``t`` in the MDP)::

    phi(tau^n)[t, s] = gamma^(t-n) 1(s = s_t) for t >= n, else 0,  phi: (T + 1, S)

so that ``phi(tau^n)^T r~ = sum_{t>=n} gamma^(t-n) r~_t`` is the discounted r~-return from
``n`` (``0^0 = 1``).  The true return of the sub-trajectory is
``R(tau^n) = sum_{t=n}^{T-1} r_t + r_T`` (:meth:`Trajectories.returns`).

Pairs (eq. (diff objective))
----------------------------
:func:`make_pairs` orders sub-trajectories by true return.  Default ``offsets="same_start"``:
only sub-trajectories with the same start state *and* start time are compared; a
time-dependent r~ can always rank those (Theorem 2: ``r~(s, t) = r(s) / gamma^t``).
``offsets="all"`` compares any ``(i, n)`` with any ``(j, m)`` as in eq. (diff objective); such
pairs can be unrankable by every r~ (the LP in :mod:`rt.tabular.maxmargin` detects it and
returns a certificate).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp

from rt.tabular.mdp import MDP, check_gamma
from rt.tabular.solve import as_stochastic

#: Absolute tolerance under which two returns count as tied in :func:`make_pairs`.
RETURN_TIE_ATOL = 1e-9


def _check_rng(rng: object) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(
            f"rng = {rng!r}, expected a numpy.random.Generator (np.random.default_rng)"
        )
    return rng


@dataclass(frozen=True, eq=False)
class Trajectories:
    """``K`` trajectories of horizon ``T`` stored as arrays (see the module docstring).

    Attributes
    ----------
    states : (K, T + 1) int; ``-1`` marks "no state" in hand-built, shorter paths.
    actions : (K, T) int; ``-1`` where no action was taken.
    rewards : (K, T) float, ``R[t, s_t, a_t]``.
    terminal_rewards : (K,) float, ``R_T[s_T]``.
    lengths : (K,) int, decisions before the episode ends (first terminal state, else ``T``).
    S : number of states.
    probabilities : (K,) float, the probability of each trajectory (enumerations), or None.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminal_rewards: np.ndarray
    lengths: np.ndarray
    S: int
    probabilities: np.ndarray | None = None

    def __post_init__(self) -> None:
        st = np.asarray(self.states)
        if st.ndim != 2 or st.shape[1] < 2 or not np.issubdtype(st.dtype, np.integer):
            raise ValueError(
                f"states has shape {st.shape} and dtype {st.dtype}, expected (K, T+1) int"
            )
        K, T1 = st.shape
        T = T1 - 1
        shapes = {"actions": (K, T), "rewards": (K, T), "terminal_rewards": (K,), "lengths": (K,)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(
                    f"{name} has shape {np.shape(getattr(self, name))}, expected {shape}"
                )
        if (st < -1).any() or (st >= self.S).any():
            k, t = (int(i) for i in np.argwhere((st < -1) | (st >= self.S))[0])
            raise ValueError(
                f"states[k={k}, t={t}] = {st[k, t]}, expected a state in [0, {self.S})"
            )
        if self.probabilities is not None and np.shape(self.probabilities) != (K,):
            raise ValueError(
                f"probabilities has shape {np.shape(self.probabilities)}, expected {(K,)}"
            )
        for name in (
            "states",
            "actions",
            "rewards",
            "terminal_rewards",
            "lengths",
            "probabilities",
        ):
            v = getattr(self, name)
            if v is not None:
                v = np.array(v)
                v.setflags(write=False)
                object.__setattr__(self, name, v)

    # ------------------------------------------------------------------ shapes
    @property
    def K(self) -> int:
        """Number of trajectories."""
        return int(self.states.shape[0])

    @property
    def T(self) -> int:
        """Horizon (number of decisions)."""
        return int(self.states.shape[1] - 1)

    def __len__(self) -> int:
        return self.K

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_paths(
        cls, paths: list[list[int]], S: int, state_reward: np.ndarray, T: int | None = None
    ) -> Trajectories:
        """Hand-built state paths of possibly different lengths (e.g. the paper's Proposition).

        Parameters
        ----------
        paths : K lists of states ``[s_0, s_1, ...]``; each path has at least two states.
        S : number of states.
        state_reward : (S,) reward ``r(s_t)`` earned at every ``t`` of the path (``t = T``
            included, the paper's ``sum_{t=0}^{T} r_t``).
        T : horizon; default the longest path's number of steps.

        Missing entries are ``-1``; ``lengths`` = number of steps of each path.
        """
        r = np.asarray(state_reward, dtype=float)
        if r.shape != (S,):
            raise ValueError(f"state_reward has shape {r.shape}, expected (S,) = {(S,)}")
        if not paths:
            raise ValueError("paths is empty, expected at least one path")
        lens = np.array([len(p) for p in paths])
        if (lens < 2).any():
            k = int(np.argmax(lens < 2))
            raise ValueError(f"paths[{k}] has {lens[k]} state(s), expected at least 2")
        T = int(lens.max() - 1) if T is None else int(T)
        if lens.max() > T + 1:
            raise ValueError(f"a path has {lens.max()} states, more than T + 1 = {T + 1}")
        states = np.full((len(paths), T + 1), -1, dtype=np.int64)
        for k, p in enumerate(paths):
            states[k, : len(p)] = p
        if (states >= S).any():
            k, t = (int(i) for i in np.argwhere(states >= S)[0])
            raise ValueError(f"paths[{k}][{t}] = {states[k, t]}, expected a state in [0, {S})")
        per_step = np.where(states >= 0, r[np.maximum(states, 0)], 0.0)
        return cls(
            states=states,
            actions=np.full((len(paths), T), -1, dtype=np.int64),
            rewards=per_step[:, :T],
            terminal_rewards=per_step[:, T],
            lengths=lens - 1,
            S=S,
        )

    def concat(self, other: Trajectories) -> Trajectories:
        """Both sets of trajectories (same ``T`` and ``S``); probabilities are dropped."""
        if other.T != self.T or other.S != self.S:
            raise ValueError(
                f"cannot concatenate trajectories with T={other.T}, S={other.S} to T={self.T}, "
                f"S={self.S}"
            )
        return Trajectories(
            states=np.concatenate([self.states, other.states]),
            actions=np.concatenate([self.actions, other.actions]),
            rewards=np.concatenate([self.rewards, other.rewards]),
            terminal_rewards=np.concatenate([self.terminal_rewards, other.terminal_rewards]),
            lengths=np.concatenate([self.lengths, other.lengths]),
            S=self.S,
        )

    def subset(self, idx: np.ndarray) -> Trajectories:
        """The trajectories ``idx`` (any numpy index)."""
        idx = np.asarray(idx)
        return Trajectories(
            states=self.states[idx],
            actions=self.actions[idx],
            rewards=self.rewards[idx],
            terminal_rewards=self.terminal_rewards[idx],
            lengths=self.lengths[idx],
            S=self.S,
            probabilities=None if self.probabilities is None else self.probabilities[idx],
        )

    # ------------------------------------------------------------------ returns
    def returns(self) -> np.ndarray:
        """``R(tau^n) = sum_{t=n}^{T-1} r_t + r_T`` for every start ``n``: (K, T + 1).

        Column 0 is the total reward of each trajectory; column ``T`` is ``r_T``.
        """
        full = np.concatenate([self.rewards, self.terminal_rewards[:, None]], axis=1)
        return np.cumsum(full[:, ::-1], axis=1)[:, ::-1]

    def visited(self) -> np.ndarray:
        """(T + 1, S) bool: whether any trajectory occupies ``s`` at step ``t``."""
        out = np.zeros((self.T + 1, self.S), dtype=bool)
        k, t = np.nonzero(self.states >= 0)
        out[t, self.states[k, t]] = True
        return out


# ---------------------------------------------------------------------------------- sampling
def _sample_rows(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One index per row of ``p`` (K, n) drawn with probabilities ``p`` (inverse CDF)."""
    c = np.cumsum(p, axis=1)
    u = rng.random(p.shape[0]) * c[:, -1]
    return np.argmax(c > u[:, None], axis=1)


def _next_state_probs(mdp: MDP, s: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``P[s_k, a_k, :]`` for every k: (K, S)."""
    if mdp.is_sparse:
        return mdp.P[s * mdp.A + a].toarray()
    return np.asarray(mdp.P)[s, a]


def _lengths(mdp: MDP, states: np.ndarray) -> np.ndarray:
    term = mdp.terminal[states]  # (K, T + 1)
    return np.where(term.any(axis=1), np.argmax(term, axis=1), mdp.T).astype(np.int64)


def sample_trajectories(
    mdp: MDP,
    policy: np.ndarray,
    n_trajectories: int,
    rng: np.random.Generator,
    *,
    start_states: np.ndarray | None = None,
) -> Trajectories:
    """Sample ``n_trajectories`` trajectories of ``mdp`` under ``policy``, vectorized over K.

    Parameters
    ----------
    mdp : the MDP (dense or sparse ``P``).
    policy : (T, S) or (S,) action indices, or (T, S, A) / (S, A) probabilities.
    n_trajectories : K >= 1.
    rng : a seeded ``np.random.Generator``; same seed, same trajectories.
    start_states : (K,) optional start states; drawn from ``mdp.mu`` if omitted.

    Returns
    -------
    Trajectories with ``probabilities = None``.
    """
    rng = _check_rng(rng)
    if (
        isinstance(n_trajectories, bool)
        or not isinstance(n_trajectories, (int, np.integer))
        or (n_trajectories < 1)
    ):
        raise ValueError(f"n_trajectories = {n_trajectories!r}, expected an integer >= 1")
    K, T = int(n_trajectories), mdp.T
    pi = as_stochastic(mdp, policy)
    states = np.empty((K, T + 1), dtype=np.int64)
    actions = np.empty((K, T), dtype=np.int64)
    rewards = np.empty((K, T))
    if start_states is None:
        s = _sample_rows(np.broadcast_to(mdp.mu, (K, mdp.S)), rng)
    else:
        s = np.asarray(start_states, dtype=np.int64)
        if s.shape != (K,) or (s < 0).any() or (s >= mdp.S).any():
            raise ValueError(
                f"start_states = {start_states!r}, expected {K} state indices in [0, {mdp.S})"
            )
    states[:, 0] = s
    for t in range(T):
        a = _sample_rows(pi[t, s], rng)
        actions[:, t] = a
        rewards[:, t] = mdp.R[t, s, a]
        s = _sample_rows(_next_state_probs(mdp, s, a), rng)
        states[:, t + 1] = s
    return Trajectories(states, actions, rewards, mdp.R_T[s], _lengths(mdp, states), mdp.S)


def enumerate_trajectories(
    mdp: MDP, policy: np.ndarray | None = None, *, max_trajectories: int = 200_000
) -> Trajectories:
    """Every trajectory of positive probability under ``policy``, with its probability.

    Parameters
    ----------
    mdp : a small MDP.
    policy : as in :func:`sample_trajectories`; default the uniform policy (every action).
    max_trajectories : raise ``ValueError`` when the enumeration would exceed this many.

    Notes
    -----
    Once a trajectory is in a terminal state whose rewards do not depend on the action (from
    then on), its action branches are merged into one (the action recorded is the first of
    positive probability) so that the count does not grow by ``A`` per step after the end.
    The probabilities sum to 1.
    """
    T, S, A = mdp.T, mdp.S, mdp.A
    pi = np.full((T, S, A), 1.0 / A) if policy is None else as_stochastic(mdp, policy)
    P = mdp.dense_P()
    # terminal states whose reward is action independent at every t: safe to merge actions
    merge = mdp.terminal & np.all(mdp.R == mdp.R[:, :, :1], axis=(0, 2))
    s0 = np.flatnonzero(mdp.mu > 0)
    states = s0[:, None]
    prob = mdp.mu[s0]
    actions = np.empty((len(s0), 0), dtype=np.int64)
    for t in range(T):
        s = states[:, t]
        W = pi[t, s][:, :, None] * P[s]  # (K, A, S)
        m = merge[s]
        if m.any():
            first = np.argmax(pi[t, s] > 0, axis=1)
            collapsed = np.zeros_like(W)
            collapsed[np.flatnonzero(m), first[m], s[m]] = 1.0
            W = np.where(m[:, None, None], collapsed, W)
        k, a, s2 = np.nonzero(W > 0)
        if len(k) > max_trajectories:
            raise ValueError(
                f"enumeration reaches {len(k)} trajectories at t={t + 1}, more than "
                f"max_trajectories = {max_trajectories}"
            )
        prob = prob[k] * W[k, a, s2]
        states = np.concatenate([states[k], s2[:, None]], axis=1)
        actions = np.concatenate([actions[k], a[:, None]], axis=1)
    t_idx = np.arange(T)[None, :]
    rewards = mdp.R[t_idx, states[:, :T], actions]
    return Trajectories(
        states.astype(np.int64),
        actions.astype(np.int64),
        rewards,
        mdp.R_T[states[:, T]],
        _lengths(mdp, states),
        S,
        probabilities=prob,
    )


# ---------------------------------------------------------------------------------- features
def discount_weights(T: int, gamma: float, n: np.ndarray | int) -> np.ndarray:
    """``w[k, t] = gamma^(t - n_k)`` for ``t >= n_k``, else 0: (K, T + 1) (``0^0 = 1``)."""
    g = check_gamma(gamma)
    n = np.atleast_1d(np.asarray(n, dtype=np.int64))
    lag = np.arange(T + 1)[None, :] - n[:, None]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        w = np.where(lag >= 0, np.power(g, np.maximum(lag, 0).astype(float)), 0.0)
    return w


def _check_starts(
    traj: Trajectories, k: np.ndarray, n: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    k = np.atleast_1d(np.asarray(k, dtype=np.int64))
    n = np.atleast_1d(np.asarray(n, dtype=np.int64))
    k, n = np.broadcast_arrays(k, n)
    if ((k < 0) | (k >= traj.K)).any():
        raise ValueError(f"trajectory index {k[(k < 0) | (k >= traj.K)][0]} outside [0, {traj.K})")
    if ((n < 0) | (n > traj.T)).any():
        raise ValueError(f"start offset n = {n[(n < 0) | (n > traj.T)][0]} outside [0, {traj.T}]")
    return k, n


def sparse_features(
    traj: Trajectories,
    k: np.ndarray,
    weights: np.ndarray,
    *,
    time_dependent: bool,
) -> sp.csr_array:
    """Rows ``sum_t weights[p, t] e_(t, s_t)`` for trajectories ``k`` (P,): csr (P, d).

    ``d = S`` (stationary; the time index is summed out) or ``(T + 1) * S`` (time-dependent,
    flattened row-major from an array (T + 1, S)).  ``weights`` (P, T + 1); states ``-1`` are
    skipped.  The building block of :func:`occupancy_features` and of the pair differences.
    """
    st = traj.states[k]  # (P, T + 1)
    keep = (st >= 0) & (weights != 0)
    p_idx, t_idx = np.nonzero(keep)
    cols = st[p_idx, t_idx] + (t_idx * traj.S if time_dependent else 0)
    d = (traj.T + 1) * traj.S if time_dependent else traj.S
    M = sp.csr_array((weights[p_idx, t_idx], (p_idx, cols)), shape=(len(k), d))
    M.sum_duplicates()
    return M


def occupancy_features(
    traj: Trajectories,
    gamma: float,
    n: np.ndarray | int = 0,
    *,
    time_dependent: bool = False,
    k: np.ndarray | None = None,
) -> np.ndarray:
    """Discounted occupancy ``phi(tau_k^n)`` of the Remark "tabular" (dense).

    Parameters
    ----------
    traj : the trajectories.
    gamma : discount in [0, 1].
    n : start offset, an int or one per row.
    time_dependent : False -> phi (S,) for a stationary r~ (S,); True -> phi (T + 1, S) with
        absolute time indices for r~ (T + 1, S).
    k : trajectory indices (default all K).

    Returns
    -------
    (P, S) or (P, T + 1, S), with ``phi^T r~ = sum_{t>=n} gamma^(t-n) r~_t``.
    """
    k = np.arange(traj.K) if k is None else k
    k, n = _check_starts(traj, k, n)
    w = discount_weights(traj.T, gamma, n)
    M = sparse_features(traj, k, w, time_dependent=time_dependent).toarray()
    return M.reshape(len(k), traj.T + 1, traj.S) if time_dependent else M


def discounted_utility(
    traj: Trajectories, r_tilde: np.ndarray, gamma: float, n: np.ndarray | int = 0
) -> np.ndarray:
    """``sum_{t>=n} gamma^(t-n) r~(s_t[, t])`` computed directly along the states: (K,).

    ``r_tilde`` (S,) stationary or (T + 1, S) time-dependent (absolute time).  An oracle for
    ``phi^T r~`` written without features.
    """
    r = np.asarray(r_tilde, dtype=float)
    st = traj.states
    t_idx = np.broadcast_to(np.arange(traj.T + 1), st.shape)
    if r.shape == (traj.S,):
        vals = r[np.maximum(st, 0)]
    elif r.shape == (traj.T + 1, traj.S):
        vals = r[t_idx, np.maximum(st, 0)]
    else:
        raise ValueError(
            f"r_tilde has shape {r.shape}, expected (S,) = {(traj.S,)} or "
            f"(T + 1, S) = {(traj.T + 1, traj.S)}"
        )
    n = np.broadcast_to(np.asarray(n, dtype=np.int64), (traj.K,))
    w = discount_weights(traj.T, gamma, n)
    return np.sum(np.where(st >= 0, w * vals, 0.0), axis=1)


# ---------------------------------------------------------------------------------- pairs
@dataclass(frozen=True, eq=False)
class Pairs:
    """Ranked pairs of sub-trajectories ``(tau_i^n, tau_j^m)`` with ``R_i >= R_j``.

    Attributes
    ----------
    i, n : (P,) int, the better sub-trajectory (trajectory index, start offset).
    j, m : (P,) int, the worse one.
    R_i, R_j : (P,) true returns ``R(tau_i^n) >= R(tau_j^m)``.
    tie : (P,) bool, ``|R_i - R_j| <= tie_tol``.
    """

    i: np.ndarray
    n: np.ndarray
    j: np.ndarray
    m: np.ndarray
    R_i: np.ndarray
    R_j: np.ndarray
    tie: np.ndarray

    def __len__(self) -> int:
        return int(len(self.i))

    def subset(self, idx: np.ndarray) -> Pairs:
        """The pairs ``idx``."""
        return Pairs(*(getattr(self, f)[idx] for f in ("i", "n", "j", "m", "R_i", "R_j", "tie")))

    @property
    def same_start(self) -> np.ndarray:
        """(P,) bool: the two sub-trajectories start at the same time (``n == m``)."""
        return self.n == self.m


def valid_starts(traj: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    """All sub-trajectory starts ``(k, n)`` with ``0 <= n <= T - 1`` and ``n < lengths[k]``.

    Sub-trajectories that start in the absorbing state after the episode ended (or with no
    decision left) are not ranked.  Returns two (P,) int arrays.
    """
    n = np.arange(traj.T)[None, :]
    ok = n < traj.lengths[:, None]
    k, n = np.nonzero(ok)
    return k.astype(np.int64), n.astype(np.int64)


def _pairs_within_groups(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All unordered index pairs (a, b), a != b, with ``keys[a] == keys[b]`` (vectorized)."""
    N = len(keys)
    if N == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    ends = np.r_[np.flatnonzero(np.diff(sk)) + 1, N]
    end_of = ends[np.searchsorted(ends, np.arange(N), side="right")]
    counts = end_of - np.arange(N) - 1
    first = np.repeat(np.arange(N), counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return order[first], order[first + 1 + offs]


def _best_versus_rest(keys: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (best of the group, other member) for each group of equal ``keys``."""
    N = len(keys)
    if N == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    order = np.lexsort((-G, keys))  # by group, then by decreasing return
    sk = keys[order]
    starts = np.r_[0, np.flatnonzero(np.diff(sk)) + 1]
    best_pos = starts[np.searchsorted(starts, np.arange(N), side="right") - 1]
    rest = np.setdiff1d(np.arange(N), starts)
    return order[best_pos[rest]], order[rest]


def _sample_index_pairs(N: int, M: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``M`` unordered index pairs ``a != b`` of ``range(N)`` drawn uniformly (distinct pairs)."""
    a = rng.integers(0, N, size=M)
    b = rng.integers(0, N - 1, size=M)
    b = np.where(b >= a, b + 1, b)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    _, first = np.unique(lo * N + hi, return_index=True)
    first = np.sort(first)
    return lo[first], hi[first]


def make_pairs(
    traj: Trajectories,
    *,
    offsets: Literal["same_start", "all"] = "same_start",
    starts: tuple[np.ndarray, np.ndarray] | None = None,
    pairing: Literal["all", "best"] = "all",
    ties: Literal["skip", "keep"] = "skip",
    tie_tol: float = RETURN_TIE_ATOL,
    max_pairs: int | None = None,
    rng: np.random.Generator | None = None,
) -> Pairs:
    """Ranked pairs of sub-trajectories for eq. (diff objective).

    Parameters
    ----------
    traj : the trajectories.
    offsets : ``"same_start"`` pairs sub-trajectories with the same start state and start time;
        ``"all"`` pairs any two starts (different times included; may be unrankable).
    starts : the candidate sub-trajectories ``(k, n)``; default :func:`valid_starts`.
    pairing : ``"all"``: every two sub-trajectories of a group (quadratic in the group size);
        ``"best"``: best-versus-rest, the group's best sub-trajectory (first of the largest
        return) against each other member (linear; enough for the planner's argmax).
    ties : ``"skip"`` drops pairs with equal returns; ``"keep"`` keeps them flagged ``tie``
        (the LP can then constrain them to equal utility).
    tie_tol : returns within this absolute tolerance are tied.
    max_pairs : keep a uniform random subset of at most this many pairs (needs ``rng``).  With
        ``offsets="all", pairing="all"`` and more than ``4 max_pairs`` candidate pairs (the
        count is quadratic in ``K T``), ``2 max_pairs`` index pairs are drawn directly
        (uniform, distinct) instead of listing all of them, then ties dropped and subsampled.
    rng : generator for the subsampling.

    Returns
    -------
    Pairs oriented so that ``R_i >= R_j``.
    """
    if offsets not in ("same_start", "all"):
        raise ValueError(f"offsets = {offsets!r}, expected 'same_start' or 'all'")
    if pairing not in ("all", "best"):
        raise ValueError(f"pairing = {pairing!r}, expected 'all' or 'best'")
    if ties not in ("skip", "keep"):
        raise ValueError(f"ties = {ties!r}, expected 'skip' or 'keep'")
    if not (tie_tol >= 0):
        raise ValueError(f"tie_tol = {tie_tol!r}, expected a number >= 0")
    k, n = valid_starts(traj) if starts is None else _check_starts(traj, *starts)
    G = traj.returns()[k, n]
    if offsets == "same_start":
        keys = n * traj.S + traj.states[k, n]
    else:
        keys = np.zeros(len(k), dtype=np.int64)
    n_all = len(k) * (len(k) - 1) // 2
    if offsets == "all" and pairing == "all" and max_pairs is not None and n_all > 4 * max_pairs:
        # too many to list (quadratic in K T): draw index pairs uniformly instead
        rng = _check_rng(rng) if rng is not None else None
        if rng is None:
            raise ValueError(f"max_pairs = {max_pairs} needs rng, got rng = None")
        a, b = _sample_index_pairs(len(k), 2 * int(max_pairs), rng)
    elif pairing == "all":
        a, b = _pairs_within_groups(keys)
    else:
        a, b = _best_versus_rest(keys, G)
    if offsets == "all":  # the same sub-trajectory is never compared with itself
        keep = (k[a] != k[b]) | (n[a] != n[b])
        a, b = a[keep], b[keep]
    tie = np.abs(G[a] - G[b]) <= tie_tol
    if ties == "skip":
        a, b, tie = a[~tie], b[~tie], tie[~tie]
    swap = G[a] < G[b]
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    if max_pairs is not None and len(a) > max_pairs:
        if rng is None:
            raise ValueError(f"max_pairs = {max_pairs} needs rng, got rng = None")
        sel = np.sort(_check_rng(rng).choice(len(a), size=int(max_pairs), replace=False))
        a, b, tie = a[sel], b[sel], tie[sel]
    return Pairs(i=k[a], n=n[a], j=k[b], m=n[b], R_i=G[a], R_j=G[b], tie=tie)


def pair_differences(
    traj: Trajectories,
    pairs: Pairs,
    gamma: float,
    *,
    time_dependent: bool,
    parametrization: Literal["r", "u"] = "r",
) -> sp.csr_array:
    """Feature differences of the ranked pairs: csr (P, d).

    ``parametrization="r"``: rows ``phi(tau_i^n) - phi(tau_j^m)``, so that
    ``row @ r~ = sum_{t>=n} gamma^(t-n) r~_i,t - sum_{t>=m} gamma^(t-m) r~_j,t``.

    ``parametrization="u"`` (time-dependent only): the well-conditioned substitution
    ``u(s, t) = gamma^t r~(s, t)``; since ``phi(tau^n)^T r~ = gamma^(-n) sum_{t>=n} u(s_t, t)``,
    each row is multiplied by ``gamma^max(n, m)`` (a positive factor, so the sign of every
    ranking constraint is unchanged): ``gamma^(M-n) psi(tau_i^n) - gamma^(M-m) psi(tau_j^m)``
    with ``psi`` the *undiscounted* time-indexed occupancy.  Same-start rows do not depend on
    gamma at all.  Needs ``gamma > 0``.
    """
    g = check_gamma(gamma)
    if parametrization not in ("r", "u"):
        raise ValueError(f"parametrization = {parametrization!r}, expected 'r' or 'u'")
    T = traj.T
    if parametrization == "r":
        wi = discount_weights(T, g, pairs.n)
        wj = discount_weights(T, g, pairs.m)
    else:
        if not time_dependent:
            raise ValueError("parametrization = 'u' needs time_dependent = True")
        if g == 0.0:
            raise ValueError("parametrization = 'u' needs gamma > 0 (r~ = u / gamma^t)")
        M = np.maximum(pairs.n, pairs.m)
        t = np.arange(T + 1)[None, :]
        wi = np.where(t >= pairs.n[:, None], 1.0, 0.0) * g ** (M - pairs.n)[:, None]
        wj = np.where(t >= pairs.m[:, None], 1.0, 0.0) * g ** (M - pairs.m)[:, None]
    Fi = sparse_features(traj, pairs.i, wi, time_dependent=time_dependent)
    Fj = sparse_features(traj, pairs.j, wj, time_dependent=time_dependent)
    D = (Fi - Fj).tocsr()
    D.eliminate_zeros()
    return D
