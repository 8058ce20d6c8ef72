"""Any finite-horizon :class:`~rt.tabular.mdp.MDP` as a gymnasium environment, and the paper's
worlds registered under namespaced, versioned ids (paper, Sec. 3 and Sec. 5.1).

Every world of the registry :data:`rt.tabular.worlds.WORLDS` is registered under its
``World.env_id`` (e.g. ``rt/PuddleWorld-v0`` for ``puddle``; :data:`ENV_IDS`) when this module
is imported (idempotent; ``import rt.tabular`` alone does not import gymnasium).  Without an
import, the module-prefixed id imports it: ``gymnasium.make("rt.tabular.envs:rt/Chain-v0")``.
The defaults are the world factories'; ``gymnasium.make`` keyword arguments override them by
name (``gymnasium.make("rt/Chain-v0", N=5, slip=0.3)``).

Observations are ``Discrete(S)`` state indices, actions ``Discrete(A)``.

Episode semantics of :class:`TabularMDPEnv`
-------------------------------------------
* ``reset``: ``s_0 ~ mu``; ``info = {"t": 0}``.
* ``step(a)`` at time ``t``: ``s_{t+1} ~ P[s_t, a]`` and reward ``R[t, s_t, a]``.
  ``terminated`` when ``s_{t+1}`` is a terminal state; ``truncated`` when ``t + 1 = T`` (and
  not terminated).  On the last step of an episode the reward also contains the **tail**
  ``info["tail_reward"]`` (0 on other steps):

  - truncation at ``T``: ``R_T[s_T]``;
  - termination at time ``k = t + 1`` in terminal ``s``: ``sum_{j=k}^{T-1} R[j, s, .] + R_T[s]``,
    the reward the MDP keeps earning while it sits in the absorbing state until ``T``
    (rewards in terminal states must not depend on the action; checked).

  Hence the undiscounted sum of an episode's rewards is, path by path, the MDP's total
  reward ``sum_{t<T} R[t, s_t, a_t] + R_T[s_T]``, and its expectation is
  :func:`~rt.tabular.solve.policy_value` with ``gamma = 1``.  For a discounted return
  discount ``reward - tail_reward`` at ``gamma^t`` and the tail's terms at their own times;
  every built-in world has a zero tail, except ``R_T`` of the state-reward puddle world,
  which is earned at ``t = T``.
* ``info = {"t": t + 1, "tail_reward": ...}``: ``t`` is the time index of the returned
  observation (the number of decisions taken).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import scipy.sparse as sp

from rt.tabular.mdp import MDP
from rt.tabular.worlds import WORLDS, GridSpec, get_world


class TabularMDPEnv(gym.Env[int, int]):
    """A gymnasium environment sampling episodes of a finite-horizon :class:`MDP`.

    Parameters
    ----------
    mdp : the MDP; ``P`` dense (S, A, S) or sparse (S * A, S), ``R`` (T, S, A), ``R_T`` (S,).
    grid : optional geometry of a grid world (kept as ``env.grid`` for plotting).

    Attributes
    ----------
    mdp, grid : as given.
    observation_space : ``Discrete(S)``; action_space : ``Discrete(A)``.
    state : the current state (None before ``reset``); t : the current time index.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, mdp: MDP, grid: GridSpec | None = None, render_mode: str | None = None):
        if not isinstance(mdp, MDP):
            raise ValueError(f"mdp = {mdp!r}, expected an rt.tabular.mdp.MDP")
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r}, expected None (no rendering)")
        if grid is not None and grid.S != mdp.S:
            raise ValueError(f"grid has S = {grid.S} states, but the mdp has {mdp.S}")
        self.mdp = mdp
        self.grid = grid
        self.render_mode = None
        self.observation_space = gym.spaces.Discrete(mdp.S)
        self.action_space = gym.spaces.Discrete(mdp.A)
        self._tail = _terminal_tail(mdp)
        P = mdp.P if mdp.is_sparse else mdp.dense_P().reshape(mdp.S * mdp.A, mdp.S)
        P = sp.csr_array(P)
        P.sum_duplicates()
        self._indptr, self._next, self._cdf = P.indptr, P.indices, _row_cumsums(P)
        self._mu_cdf = np.cumsum(mdp.mu)
        self.state: int | None = None
        self.t = 0
        self._done = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        """Start an episode: ``s_0 ~ mu`` drawn with ``self.np_random``."""
        super().reset(seed=seed)
        self.state = _draw(self._mu_cdf, self.np_random.random())
        self.t = 0
        self._done = False
        return self.state, {"t": 0}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        """Take ``action`` at time ``t``; see the module docstring for reward and flags."""
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        if not self.action_space.contains(action):
            raise ValueError(f"action = {action!r}, expected an integer in [0, {self.mdp.A})")
        s, a, t = self.state, int(action), self.t
        row = s * self.mdp.A + a
        lo, hi = self._indptr[row], self._indptr[row + 1]
        s_next = int(self._next[lo + _draw(self._cdf[lo:hi], self.np_random.random())])
        reward = float(self.mdp.R[t, s, a])
        terminated = bool(self.mdp.terminal[s_next])
        truncated = (t + 1 == self.mdp.T) and not terminated
        tail = float(self._tail[t + 1, s_next]) if (terminated or truncated) else 0.0
        self.state, self.t = s_next, t + 1
        self._done = terminated or truncated
        return s_next, reward + tail, terminated, truncated, {"t": t + 1, "tail_reward": tail}


def _terminal_tail(mdp: MDP) -> np.ndarray:
    """(T + 1, S): ``tail[k, s] = sum_{j=k}^{T-1} R[j, s, 0] + R_T[s]`` (used for terminal ``s``
    and, at ``k = T``, for every ``s``)."""
    R = np.asarray(mdp.R)
    term = np.flatnonzero(mdp.terminal)
    Rt = R[:, term, :]
    varies = np.abs(Rt - Rt[:, :, :1]) > 0
    if varies.any():
        t, i, a = (int(v) for v in np.argwhere(varies)[0])
        raise ValueError(
            f"R[t={t}, s={term[i]}, a={a}] = {Rt[t, i, a]!r} differs from R[t={t}, s={term[i]}, "
            f"a=0] = {Rt[t, i, 0]!r} in terminal state {term[i]}; TabularMDPEnv ends episodes "
            "there and needs an action-independent reward in terminal states"
        )
    tail = np.empty((mdp.T + 1, mdp.S))
    tail[mdp.T] = mdp.R_T
    tail[: mdp.T] = np.cumsum(R[::-1, :, 0], axis=0)[::-1] + mdp.R_T
    return tail


def _row_cumsums(P: sp.csr_array) -> np.ndarray:
    """Within-row cumulative sums of the stored entries of a CSR matrix (one vector)."""
    c = np.cumsum(P.data)
    start = np.repeat(np.concatenate([[0.0], c])[P.indptr[:-1]], np.diff(P.indptr))
    return c - start


def _draw(cdf: np.ndarray, u: float) -> int:
    """Index ``k`` with ``cdf[k-1] <= u * cdf[-1] < cdf[k]`` (inverse-CDF sampling)."""
    k = int(np.searchsorted(cdf, u * cdf[-1], side="right"))
    return min(k, len(cdf) - 1)


# ---------------------------------------------------------------------------------- registry
def make_env(world: str, **kwargs: Any) -> TabularMDPEnv:
    """The entry point of every id in :data:`ENV_IDS`: :data:`~rt.tabular.worlds.WORLDS`
    ``[world]`` built with ``kwargs`` overriding its defaults (``gymnasium.make`` keyword
    arguments pass through), with its grid for grid worlds."""
    mdp, grid = get_world(world).build(**kwargs)
    return TabularMDPEnv(mdp, grid=grid)


#: Registered ids -> world names, one per entry of :data:`~rt.tabular.worlds.WORLDS`.
ENV_IDS: dict[str, str] = {w.env_id: name for name, w in WORLDS.items()}


def register_envs() -> None:
    """Register :data:`ENV_IDS` with gymnasium; ids already registered are left alone."""
    for env_id, world in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"{__name__}:make_env", kwargs={"world": world})


register_envs()
