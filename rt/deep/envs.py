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

Variants (same geometry, T = 100, same optimum -4.5 and gamma_crit)
--------------------------------------------------------------------
In the base env the optimum is SHORT (8 steps) and the main distractor, puddle-staying, is
LONG (100 steps), so a ranking of episodes by length ("longer is better", a survival bias)
prefers the distractor. Two variants (parameters of :class:`ContinuousPuddleEnv`) remove or
invert what length says:

* ``rt/ContinuousPuddleAbsorbing-v0`` (``goal="absorbing"``): reaching x' >= 8 does not end
  the episode; the agent stays at the goal (every action is ignored) and receives
  ``r_goal = 0`` each step until the time limit truncates at T. Every episode has length
  T = 100, so length carries no information. Totals (the rewards are those of the base
  env, plus zeros after the goal): optimum -4.5 (the base's 8-step path, then 92 x 0; a path
  of the base env and its total are unchanged, and the goal pays 0, the maximal reward, so
  the base's argument above applies verbatim); straight along the bottom -7; puddle-staying
  -50; never reaching the goal and never entering the puddle -100 (the worst total). A
  survival- or length-biased r~ has nothing to pick up here: it is constant across
  episodes. gamma_crit is the base's 1 / sqrt(2): leaving the puddle at x = 5 is worth
  -(1 + gamma) (two ordinary states, then the goal's zeros) in both, staying -0.5 / (1 - gamma).
* ``rt/ContinuousPuddleTrap-v0`` (``trap=(0, 0.5, 1.5, 8)``, ``r_trap=-60``): entering the
  closed rectangle ``[0, 0.5] x [1.5, 8]`` (a strip along the left wall above the start)
  ends the episode at once (``terminated``) with reward ``r_trap``. Totals: optimum -4.5,
  straight along the bottom -7, puddle-staying -50, trap at once (a = (0, 1) from the start
  to (0.5, 1.5), one step) -60, puddle then trap (a = (1, 1), then (-1, 0) to (0.5, 1.5))
  -60.5. Every trap episode totals at most ``r_trap = -60 < -50``, because every other
  reward is <= 0; so the trap never helps and the optimum is the base's -4.5: an optimal
  base path has x_t >= t (x_8 >= 8 and x grows by at most 1 a step), so x_t >= 1 > 0.5 for
  t >= 1 and it never enters the trap. Now length does not predict return in
  either direction: trap episodes are short and worst, goal episodes short and best,
  puddle-staying long and in between. A "shorter is better" ranker (an r~ that learned a
  per-step penalty, "ending is good") ranks the trap at once (-60, 1 step) above the
  optimum (-4.5, 8 steps) and the trap far above puddle-staying; a "longer is better"
  ranker prefers puddle-staying to the goal, as in the base; the return ranks goal >
  puddle > trap. gamma_crit is again 1 / sqrt(2), and the trap is gamma-optimal for no
  gamma: from any state, a = (1, 0) reaches the goal within 8 steps without entering the
  trap (x grows past 0.5 at once), a discounted total >= -8 > -60.

Independent oracle: ``tests/test_deep_envs.py`` builds each env's restriction to a
0.5-lattice of positions and actions in {-1, -0.5, 0, 0.5, 1}^2 with the env's own ``step``
and solves it by backward induction (every documented optimal path lies on that lattice).
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

Mode = Literal["finite", "infinite"]
MODES: tuple[str, ...] = ("finite", "infinite")
PUDDLE_ID = "rt/ContinuousPuddle-v0"
PUDDLE_ABSORBING_ID = "rt/ContinuousPuddleAbsorbing-v0"
PUDDLE_TRAP_ID = "rt/ContinuousPuddleTrap-v0"
#: The three continuous puddles: base (goal terminates), absorbing goal, terminal trap.
PUDDLE_IDS: tuple[str, ...] = (PUDDLE_ID, PUDDLE_ABSORBING_ID, PUDDLE_TRAP_ID)
PUDDLE_T = 100
GoalKind = Literal["terminal", "absorbing"]
GOALS: tuple[str, ...] = ("terminal", "absorbing")
#: The trap of ``rt/ContinuousPuddleTrap-v0``: ``(x0, x1, y0, y1)`` and its reward.
PUDDLE_TRAP = (0.0, 0.5, 1.5, 8.0)
PUDDLE_R_TRAP = -60.0
#: Exact totals (module docstring) per env id: optimum and the named distractors.
PUDDLE_TOTALS: dict[str, dict[str, float]] = {
    PUDDLE_ID: {"optimal": -4.5, "bottom": -7.0, "puddle": -50.0},
    PUDDLE_ABSORBING_ID: {"optimal": -4.5, "bottom": -7.0, "puddle": -50.0, "wander": -100.0},
    PUDDLE_TRAP_ID: {"optimal": -4.5, "bottom": -7.0, "puddle": -50.0, "trap": -60.0,
                     "puddle_then_trap": -60.5},
}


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

    Parameters
    ----------
    size, puddle, start, r_step, r_puddle, r_goal : geometry and rewards (module docstring).
    goal : ``"terminal"`` (default: entering x >= size ends the episode) or ``"absorbing"``
        (the agent stays at the goal, ``r_goal`` every step, no termination; the time limit
        truncates).
    trap : ``(x0, x1, y0, y1)``, a closed rectangle whose entry ends the episode at once
        (``terminated``, reward ``r_trap``, ``info["trap"] = True``), or ``None`` (default).
        It must not contain the start.
    r_trap : reward of entering the trap.
    render_mode : ``None`` (default) or ``"rgb_array"``: :meth:`render` returns a
        ``(RENDER_PX, RENDER_PX, 3)`` uint8 frame (what ``rt deep eval --video`` records).

    ``info`` holds ``"puddle"`` (bool), plus ``"trap"`` when there is a trap and ``"goal"``
    when the goal is absorbing. With the defaults the env is the base one, number for number.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    #: Side of a rendered frame in pixels: the box inside an 8-pixel wall (a multiple of 16, so
    #: video encoders take it as it is).
    RENDER_PX = 256

    def __init__(
        self,
        size: float = 8.0,
        puddle: tuple[float, float, float, float] = (1.0, 5.0, 1.0, 5.0),
        start: tuple[float, float] = (0.5, 0.5),
        r_step: float = -1.0,
        r_puddle: float = -0.5,
        r_goal: float = 0.0,
        goal: GoalKind = "terminal",
        trap: tuple[float, float, float, float] | None = None,
        r_trap: float = PUDDLE_R_TRAP,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r}, expected None or one of "
                             f"{self.metadata['render_modes']}")
        self.render_mode = render_mode
        self._trail: list[np.ndarray] = []  # the positions rendered since reset
        x0, x1, y0, y1 = puddle
        if not (0 <= x0 < x1 < size and 0 <= y0 < y1 <= size):
            raise ValueError(f"puddle={puddle!r} must be x0 < x1 < size={size}, y0 < y1 <= size")
        if not (0 <= start[0] < size and 0 <= start[1] <= size):
            raise ValueError(f"start={start!r} must lie in [0, {size})x[0, {size}]")
        if goal not in GOALS:
            raise ValueError(f"goal={goal!r}, expected one of {GOALS}")
        for name, v in (("r_step", r_step), ("r_puddle", r_puddle), ("r_goal", r_goal),
                        ("r_trap", r_trap)):
            if not np.isfinite(float(v)):
                raise ValueError(f"{name}={v!r}, expected a finite number")
        self.size = float(size)
        self.puddle = tuple(float(v) for v in puddle)
        self.start = np.asarray(start, dtype=np.float64)
        self.r_step, self.r_puddle, self.r_goal = float(r_step), float(r_puddle), float(r_goal)
        self.goal: GoalKind = goal
        self.trap: tuple[float, ...] | None = None
        if trap is not None:
            if len(tuple(trap)) != 4:
                raise ValueError(f"trap={trap!r}, expected (x0, x1, y0, y1) or None")
            t0, t1, u0, u1 = (float(v) for v in trap)
            if not (0 <= t0 < t1 < size and 0 <= u0 < u1 <= size):
                raise ValueError(f"trap={trap!r} must be x0 < x1 < size={size}, y0 < y1 <= size")
            self.trap = (t0, t1, u0, u1)
            if self.in_trap(self.start):
                raise ValueError(f"trap={trap!r} contains the start={start!r}")
        self.r_trap = float(r_trap)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.pos = self.start.copy()

    @staticmethod
    def _in_rect(rect: tuple[float, ...], pos: np.ndarray) -> np.ndarray:
        x0, x1, y0, y1 = rect
        x, y = pos[..., 0], pos[..., 1]
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def in_puddle(self, pos: np.ndarray) -> np.ndarray:
        """Whether positions ``pos: (..., 2)`` lie in the (closed) puddle rectangle."""
        return self._in_rect(self.puddle, pos)

    def in_trap(self, pos: np.ndarray) -> np.ndarray:
        """Whether positions ``pos: (..., 2)`` lie in the (closed) trap (False without one)."""
        if self.trap is None:
            return np.zeros(np.shape(pos)[:-1], dtype=bool)
        return self._in_rect(self.trap, pos)

    def _obs(self) -> np.ndarray:
        return (self.pos / self.size).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.pos = self.start.copy()
        self._trail = []
        return self._obs(), {}

    def render(self) -> np.ndarray | None:
        """The ``rgb_array`` frame: the box (grid of cells, y up, start bottom-left), the
        puddle (blue), the trap (red), the goal wall x = size (green), the path so far (orange:
        the positions of the frames rendered since reset) and the agent (black disc).

        ``None`` (with a warning) when the env was made without ``render_mode``.
        """
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: make the env with "
                            "render_mode='rgb_array'")
            return None
        if not self._trail or not np.array_equal(self._trail[-1], self.pos):
            self._trail.append(self.pos.copy())
        n, wall = self.RENDER_PX, 8
        cell = (n - 2 * wall) / self.size

        def col(x: float) -> int:
            return int(round(wall + x * cell))

        def row(y: float) -> int:
            return int(round(n - wall - y * cell))

        def rect(x0: float, x1: float, y0: float, y1: float, rgb) -> None:
            frame[row(y1):row(y0), col(x0):col(x1)] = rgb

        frame = np.empty((n, n, 3), np.uint8)
        frame[:] = (90, 90, 90)  # the walls
        frame[:, col(self.size):] = (40, 170, 70)  # the goal: the right wall
        rect(0.0, self.size, 0.0, self.size, (246, 246, 240))
        for k in range(1, int(np.ceil(self.size))):
            frame[row(self.size):row(0.0), col(k)] = (222, 222, 214)
            frame[row(k), col(0.0):col(self.size)] = (222, 222, 214)
        rect(*self.puddle, (110, 160, 225))
        if self.trap is not None:
            rect(*self.trap, (205, 60, 60))
        sx, sy = self.start
        rect(sx - 0.15, sx + 0.15, sy - 0.15, sy + 0.15, (150, 150, 150))
        pts = np.array([(col(x), row(y)) for x, y in self._trail], np.float64)
        for (c0, r0), (c1, r1) in zip(pts[:-1], pts[1:], strict=True):
            m = int(np.hypot(c1 - c0, r1 - r0)) + 2
            cs = np.rint(np.linspace(c0, c1, m)).astype(int)
            rs = np.rint(np.linspace(r0, r1, m)).astype(int)
            for dc in (-1, 0):
                for dr in (-1, 0):
                    frame[np.clip(rs + dr, 0, n - 1), np.clip(cs + dc, 0, n - 1)] = (240, 140, 30)
        rr, cc = np.ogrid[:n, :n]
        ac, ar = col(self.pos[0]), row(self.pos[1])
        frame[(rr - ar) ** 2 + (cc - ac) ** 2 <= 7**2] = (20, 20, 20)
        return frame

    def step(self, action):
        if self.goal == "absorbing" or self.trap is not None:
            return self._step_variant(action)
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self.pos = np.clip(self.pos + a, 0.0, self.size)
        if self.pos[0] >= self.size:
            return self._obs(), self.r_goal, True, False, {"puddle": False}
        puddle = bool(self.in_puddle(self.pos))
        reward = self.r_puddle if puddle else self.r_step
        return self._obs(), reward, False, False, {"puddle": puddle}

    def _step_variant(self, action):
        """:meth:`step` with an absorbing goal and / or a trap (the base path stays as it was).

        Order: at the goal already (absorbing) -> stay; else move, then goal, trap, puddle.
        """
        absorbing = self.goal == "absorbing"
        info: dict[str, bool] = {"puddle": False}
        if self.trap is not None:
            info["trap"] = False
        if absorbing:
            info["goal"] = False
            if self.pos[0] >= self.size:  # absorbed: every action is ignored
                info["goal"] = True
                return self._obs(), self.r_goal, False, False, info
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self.pos = np.clip(self.pos + a, 0.0, self.size)
        if self.pos[0] >= self.size:
            if absorbing:
                info["goal"] = True
            return self._obs(), self.r_goal, not absorbing, False, info
        if self.trap is not None and bool(self.in_trap(self.pos)):
            info["trap"] = True
            return self._obs(), self.r_trap, True, False, info
        info["puddle"] = bool(self.in_puddle(self.pos))
        reward = self.r_puddle if info["puddle"] else self.r_step
        return self._obs(), reward, False, False, info


_PUDDLE_KWARGS: dict[str, dict[str, Any]] = {
    PUDDLE_ID: {},
    PUDDLE_ABSORBING_ID: {"goal": "absorbing"},
    PUDDLE_TRAP_ID: {"trap": PUDDLE_TRAP, "r_trap": PUDDLE_R_TRAP},
}
for _id, _kwargs in _PUDDLE_KWARGS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point="rt.deep.envs:ContinuousPuddleEnv",
                     max_episode_steps=PUDDLE_T, kwargs=_kwargs)
