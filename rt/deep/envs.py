"""Environments for the deep experiments (paper Sec. 5.2 and appendix "Experimental Details").

* :class:`RemainingTime` appends the normalized remaining time ``(T - t) / T`` to the
  observation (1 at reset, 0 at the limit), which makes the finite-horizon task Markov.
* :func:`bootstrap_mask` is the one place that says whether the critic bootstraps from
  ``s_{t+1}``: in the finite-horizon mode (the paper) the time limit ends the return, as a
  termination does; in the infinite-horizon mode (Fujimoto et al.'s TD3) it bootstraps.
* :class:`ContinuousPuddleEnv` (``rt/ContinuousPuddle-v0``) is a fast continuous version of
  the paper's puddle world (Sec. 5.1), used as a testbed for reward tweaking.

Continuous puddle geometry (defaults; distances in cells, one cell = the largest move per
axis in one step)::

    box [0, 8] x [0, 8], start (0.5, 0.5) (bottom-left), action a in [-1, 1]^2,
    s' = clip(s + a), puddle [1, 5] x [1, 5] (closed), goal: x' >= 8 (the right wall).
    reward of the entered state: -1 ordinary, -0.5 puddle, 0 goal (terminates). T = 100.

The return of an episode is ``sum_{t=0}^{T-1} r(s_{t+1})`` (the start state's reward is not
paid, unlike the paper's ``sum_{t=0}^T r_t``; a constant -1 offset).

* Optimal total -4.5 (8 steps). x grows by at most 1 a step, so the goal takes at least 8
  steps from x = 0.5. Any state with x in (5, 8) is ordinary, and from the last puddle state
  (x <= 5) at least 3 more steps are needed, two of them ordinary (x in (5, 8)); reaching
  x = 5 from x = 0.5 takes >= 5 steps (the states s_1..s_5 can all be in the puddle, e.g.
  a = (1, 1) then (1, 0) ... with x_5 = 5 exactly). Leaving from x < 5 costs >= 3 ordinary
  states (-1 each) where the extra puddle state costs only -0.5; the best is therefore
  5 puddle states + 2 ordinary states + goal = -2.5 - 2 = -4.5.
* Puddle-staying total -50: enter the puddle at the first step (a = (1, 1) -> (1.5, 1.5))
  and stay: 100 x (-0.5).
* gamma_crit ~ 1 / sqrt(2): at the puddle's right edge (x = 5) with many steps left, leaving
  is worth -(1 + gamma), staying -0.5 / (1 - gamma); leaving is better iff
  1 - gamma^2 < 0.5. (The tabular 8x8 world of the notes has the same structure: the best
  path leaves the puddle through exactly two ordinary states.)

``tests/test_deep_envs.py`` checks both totals by rolling the two policies out.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

Mode = Literal["finite", "infinite"]
MODES: tuple[str, ...] = ("finite", "infinite")
PUDDLE_ID = "rt/ContinuousPuddle-v0"
PUDDLE_T = 100


def check_mode(mode: str) -> Mode:
    """Return ``mode`` if it is ``"finite"`` or ``"infinite"``, else raise ``ValueError``."""
    if mode not in MODES:
        raise ValueError(f"mode={mode!r}, expected one of {MODES}")
    return mode  # type: ignore[return-value]


def bootstrap_mask(terminated: bool, truncated: bool, mode: Mode) -> float:
    """Discount multiplier on ``Q(s_{t+1}, .)`` in the critic target (dm_env's ``discount``).

    ``y = r_t + gamma * bootstrap_mask * Q'(s_{t+1}, pi'(s_{t+1}))``.

    * finite horizon (paper, App. "Experimental Details"): 0 at a termination and at the
      time limit (the return ends at T; the remaining time is in the state), else 1.
    * infinite horizon (Fujimoto et al. 2018): 0 only at a true termination; the time limit
      bootstraps ("termination signals due to timeout" are non-terminal).
    """
    check_mode(mode)
    if terminated:
        return 0.0
    if truncated and mode == "finite":
        return 0.0
    return 1.0


class RemainingTime(gym.ObservationWrapper):
    """Append ``(T - t) / T`` to a flat Box observation: 1 at reset, 0 at ``t = T``.

    ``T`` is the time limit (``env.spec.max_episode_steps`` unless given). The feature is the
    last component of the observation, which the replay buffer relabels for segments.
    Gymnasium's ``TimeAwareObservation`` gives the elapsed ``t / T`` instead.
    """

    def __init__(self, env: gym.Env, T: int | None = None):
        super().__init__(env)
        if T is None:
            T = env.spec.max_episode_steps if env.spec is not None else None
        if T is None or int(T) < 1:
            raise ValueError(f"T={T!r}: RemainingTime needs a positive time limit")
        self.T = int(T)
        self.t = 0
        box = env.observation_space
        if not isinstance(box, spaces.Box) or len(box.shape) != 1:
            raise ValueError(f"observation_space={box!r}, expected a 1-D Box")
        low = np.append(box.low, 0.0).astype(np.float32)
        high = np.append(box.high, 1.0).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)

    def reset(self, **kwargs: Any):
        self.t = 0
        return super().reset(**kwargs)

    def step(self, action):
        self.t += 1
        return super().step(action)

    def observation(self, observation):
        tau = (self.T - self.t) / self.T
        return np.append(observation, tau).astype(np.float32)


def make_env(env_id: str, mode: Mode, **kwargs: Any) -> gym.Env:
    """``gym.make(env_id)`` with a time limit, plus :class:`RemainingTime` if ``mode == "finite"``.

    The caller owns the loop (one env, explicit terminated / truncated, no autoreset).
    """
    check_mode(mode)
    env = gym.make(env_id, **kwargs)
    if env.spec is None or env.spec.max_episode_steps is None:
        raise ValueError(f"env_id={env_id!r} has no time limit (max_episode_steps)")
    if mode == "finite":
        env = RemainingTime(env)
    return env


def time_limit(env: gym.Env) -> int:
    """The episode limit T of an env made by :func:`make_env`."""
    return int(env.spec.max_episode_steps)


class ContinuousPuddleEnv(gym.Env):
    """Continuous-state, continuous-action puddle world (geometry in the module docstring).

    Observation: position / size in [0, 1]^2 (float32), shape (2,). Action: velocity in
    [-1, 1]^2 (cells per step), clipped. Deterministic: ``reset`` always returns the start.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        size: float = 8.0,
        puddle: tuple[float, float, float, float] = (1.0, 5.0, 1.0, 5.0),
        start: tuple[float, float] = (0.5, 0.5),
        r_step: float = -1.0,
        r_puddle: float = -0.5,
        r_goal: float = 0.0,
    ):
        x0, x1, y0, y1 = puddle
        if not (0 <= x0 < x1 < size and 0 <= y0 < y1 <= size):
            raise ValueError(f"puddle={puddle!r} must be x0 < x1 < size={size}, y0 < y1 <= size")
        if not (0 <= start[0] < size and 0 <= start[1] <= size):
            raise ValueError(f"start={start!r} must lie in [0, {size})x[0, {size}]")
        self.size = float(size)
        self.puddle = tuple(float(v) for v in puddle)
        self.start = np.asarray(start, dtype=np.float64)
        self.r_step, self.r_puddle, self.r_goal = float(r_step), float(r_puddle), float(r_goal)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.pos = self.start.copy()

    def in_puddle(self, pos: np.ndarray) -> np.ndarray:
        """Whether positions ``pos: (..., 2)`` lie in the (closed) puddle rectangle."""
        x0, x1, y0, y1 = self.puddle
        x, y = pos[..., 0], pos[..., 1]
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def _obs(self) -> np.ndarray:
        return (self.pos / self.size).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.pos = self.start.copy()
        return self._obs(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self.pos = np.clip(self.pos + a, 0.0, self.size)
        if self.pos[0] >= self.size:
            return self._obs(), self.r_goal, True, False, {"puddle": False}
        puddle = bool(self.in_puddle(self.pos))
        reward = self.r_puddle if puddle else self.r_step
        return self._obs(), reward, False, False, {"puddle": puddle}


if PUDDLE_ID not in gym.registry:
    gym.register(
        id=PUDDLE_ID, entry_point="rt.deep.envs:ContinuousPuddleEnv", max_episode_steps=PUDDLE_T
    )
