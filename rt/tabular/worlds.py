"""The paper's tabular worlds as :class:`~rt.tabular.mdp.MDP` objects (paper, Sec. 3 figure and
Sec. 5.1).

* :func:`four_state_mdp`: the 4-state, horizon-2 MDP of the Sec. 3 figure (left);
  ``gamma_crit = (r_a - r_b) / (r_c - r_a) = 1/3`` for the defaults.
* :func:`chain_mdp`: the chain of length ``N`` of the same figure (right): reach ``S_N`` as fast
  as possible; the episode ends at ``S_N`` or after ``T`` steps.
* :func:`puddle_world`: the puddle world of Sec. 5.1 in a geometry that reproduces the paper's
  three numbers (optimal total -6.5, puddle-staying total -11, ``gamma_crit ~ 0.7``; exactly
  0.71131365955506, the root in (0, 1) of the difference of the two path values).
* :func:`puddle_world_authors`: the geometry of the authors' public code, a second configuration
  (optimal total -3.5, puddle-staying total -9.5, ``gamma_crit = 0.70853161903910``).

The registry :data:`WORLDS` (``name -> World``: factory, gymnasium id, action and state
names) is the one list of worlds: the ``rt tabular`` commands (``--world NAME``, ``--world-param
KEY=VALUE``), :mod:`rt.tabular.envs` and :mod:`rt.tabular.figures` all build worlds through it
(:func:`make_world`, :func:`get_world`), and the factories' keyword defaults are the worlds'
only defaults.

Grid conventions (:class:`GridSpec`)
------------------------------------
Cells are ``(x, y)`` with ``x`` the column (0 = left) and ``y`` the row (0 = **bottom**).  The
state index is ``s = y * width + x`` (row-major from the bottom), so ``v.reshape(height, width)``
(or :meth:`GridSpec.to_grid`) is an image with ``[y, x]`` indexing, to be shown with
``imshow(..., origin="lower")``.  Moves into a wall leave the agent in place.  Goal cells are
terminal (absorbing) states.

Reward timing
-------------
``"state"`` (the paper's ``sum_{t=0}^{T} r_t``): the reward of the occupied cell is earned at
every ``t = 0..T``, the start cell's included; an (S,) state reward of :class:`MDP`.
``"arrival"`` (the authors' code, "reward of the entered cell"): each of the ``T`` moves earns
the reward of the cell it enters, the start cell earns nothing and ``R_T = 0``; a state-action
reward ``r(s, a) = sum_s' P(s' | s, a) r(s')``.
"""

from __future__ import annotations

import inspect
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rt.tabular.mdp import MDP, check_finite

Cell = tuple[int, int]
RewardTiming = Literal["state", "arrival"]

#: Action names of the grid worlds, in action-index order, and their moves ``(dx, dy)``.
GRID_ACTIONS: tuple[str, ...] = ("up", "down", "left", "right")
GRID_MOVES: np.ndarray = np.array([(0, 1), (0, -1), (-1, 0), (1, 0)])

#: Names of the chain's actions, in action-index order.
CHAIN_ACTIONS: tuple[str, ...] = ("forward", "back")

#: The chain's default horizon is ``T = CHAIN_HORIZON_PER_STATE * N``.  The paper (Sec. 3,
#: chain figure) only says that the game ends at ``S_N`` or after ``T`` steps.  ``T`` must be
#: at least ``N - 1`` for ``S_N`` to be reachable; ``2 N`` leaves ``N + 1`` spare steps, so a
#: slow policy (one that paces with ``back``) still differs from the fastest one by a whole
#: chain's length -- the distinction the sparse reward fails to make at gamma = 1 -- and the
#: slack scales with ``N``.  It was already the horizon of ``rt/Chain-v0`` (N = 10, T = 20)
#: and of ``rt tabular solve`` / ``critical``.
CHAIN_HORIZON_PER_STATE = 2

#: Names of the 4-state MDP's states and actions, in index order.
FOUR_STATE_STATES: tuple[str, ...] = ("s", "a", "b", "c")
FOUR_STATE_ACTIONS: tuple[str, ...] = ("left", "right")


def _check_int(name: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} = {value!r}, expected an integer >= {low}")
    return int(value)


def _check_prob(name: str, value: float) -> float:
    v = float(value)
    if not (0.0 <= v <= 1.0):
        raise ValueError(f"{name} = {value!r}, expected a probability in [0, 1]")
    return v


# ---------------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class GridSpec:
    """Geometry of a grid world; see the module docstring for the conventions.

    Attributes
    ----------
    width, height : grid size; ``S = width * height`` states.
    start : the start cell ``(x, y)``.
    goal : the goal cells (terminal, absorbing), sorted.
    puddle : the puddle cells, sorted.
    """

    width: int
    height: int
    start: Cell
    goal: tuple[Cell, ...]
    puddle: tuple[Cell, ...] = ()

    def __post_init__(self) -> None:
        _check_int("width", self.width, 1)
        _check_int("height", self.height, 1)
        object.__setattr__(self, "start", self._cell("start", self.start))
        goal = tuple(sorted({self._cell("goal", c) for c in self.goal}))
        puddle = tuple(sorted({self._cell("puddle", c) for c in self.puddle}))
        if not goal:
            raise ValueError("goal = (), expected at least one goal cell")
        both = set(goal) & set(puddle)
        if both:
            raise ValueError(f"cell {min(both)} is both a goal and a puddle cell")
        if self.start in goal:
            raise ValueError(f"start = {self.start} is a goal cell, expected a non-goal cell")
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "puddle", puddle)

    def _cell(self, name: str, c: object) -> Cell:
        try:
            x, y = (int(v) for v in c)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise ValueError(f"{name} cell {c!r} is not a pair (x, y) of integers") from None
        if not (0 <= x < self.width and 0 <= y < self.height):
            raise ValueError(
                f"{name} cell {(x, y)} lies outside the {self.width} x {self.height} grid"
            )
        return (x, y)

    @property
    def S(self) -> int:
        """Number of states, ``width * height``."""
        return self.width * self.height

    def state_of(self, x: int, y: int) -> int:
        """State index of cell ``(x, y)``: ``y * width + x``."""
        x, y = self._cell("(x, y)", (x, y))
        return y * self.width + x

    def xy_of(self, s: int) -> Cell:
        """Cell ``(x, y)`` of state ``s``."""
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not 0 <= s < self.S:
            raise ValueError(f"s = {s!r}, expected a state index in [0, {self.S})")
        return (int(s) % self.width, int(s) // self.width)

    @property
    def start_state(self) -> int:
        """State index of the start cell."""
        return self.state_of(*self.start)

    def coords(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)``: two (S,) int arrays, the cell of every state."""
        s = np.arange(self.S)
        return s % self.width, s // self.width

    def mask(self, cells: tuple[Cell, ...]) -> np.ndarray:
        """(S,) bool, true at the states of ``cells``."""
        m = np.zeros(self.S, dtype=bool)
        for c in cells:
            m[self.state_of(*c)] = True
        return m

    @property
    def goal_mask(self) -> np.ndarray:
        """(S,) bool, the goal (terminal) states."""
        return self.mask(self.goal)

    @property
    def puddle_mask(self) -> np.ndarray:
        """(S,) bool, the puddle states."""
        return self.mask(self.puddle)

    def distance_from_start(self) -> np.ndarray:
        """(S,) int Manhattan distance ``d(s, s_0)`` to the start (the paper's heatmap time)."""
        x, y = self.coords()
        return np.abs(x - self.start[0]) + np.abs(y - self.start[1])

    def to_grid(self, v: np.ndarray) -> np.ndarray:
        """Reshape per-state values (..., S) to an image (..., height, width) indexed ``[y, x]``."""
        v = np.asarray(v)
        if v.shape[-1:] != (self.S,):
            raise ValueError(f"v has shape {v.shape}, expected (..., S) with S = {self.S}")
        return v.reshape(v.shape[:-1] + (self.height, self.width))

    def cell_rewards(self, r_step: float, r_puddle: float, r_goal: float) -> np.ndarray:
        """(S,) reward of each cell: ``r_goal`` on goal cells, ``r_puddle`` on puddle cells,
        ``r_step`` elsewhere."""
        r = np.full(self.S, check_finite("r_step", r_step))
        r[self.puddle_mask] = check_finite("r_puddle", r_puddle)
        r[self.goal_mask] = check_finite("r_goal", r_goal)
        return r

    def transitions(self, slip: float = 0.0) -> np.ndarray:
        """P: (S, 4, S) for the moves :data:`GRID_ACTIONS`; walls stop the move, goals absorb.

        With probability ``slip`` the intended move is replaced by one of the four moves drawn
        uniformly (so the intended one still happens with probability ``1 - 3 slip / 4``).
        """
        slip = _check_prob("slip", slip)
        x, y = self.coords()
        nx = np.clip(x[:, None] + GRID_MOVES[None, :, 0], 0, self.width - 1)
        ny = np.clip(y[:, None] + GRID_MOVES[None, :, 1], 0, self.height - 1)
        nxt = np.where(self.goal_mask[:, None], np.arange(self.S)[:, None], ny * self.width + nx)
        P = np.zeros((self.S, len(GRID_ACTIONS), self.S))
        np.put_along_axis(P, nxt[..., None], 1.0, axis=2)
        return (1.0 - slip) * P + slip * P.mean(axis=1, keepdims=True)


def paper_puddle_grid(
    width: int = 8,
    height: int = 8,
    puddle_x: tuple[int, int] = (2, 4),
    puddle_y: tuple[int, int] = (1, 3),
    start: Cell = (0, 0),
) -> GridSpec:
    """The paper's puddle-world geometry (Sec. 5.1): goal = the right wall ``x = width - 1``.

    The puddle is the rectangle ``puddle_x[0] <= x <= puddle_x[1]``,
    ``puddle_y[0] <= y <= puddle_y[1]`` (bounds inclusive); the start is the bottom-left cell.
    The defaults (8 x 8, puddle x in 2..4, y in 1..3) reproduce the paper's numbers with
    :func:`puddle_world`'s defaults.
    """
    width = _check_int("width", width, 2)
    height = _check_int("height", height, 1)
    goal = tuple((width - 1, y) for y in range(height))
    return GridSpec(width, height, start, goal, _rectangle(puddle_x, puddle_y))


def authors_puddle_grid(
    width: int = 6,
    height: int = 6,
    puddle_center: Cell = (2, 1),
    puddle_radius: int = 1,
    start: Cell = (0, 0),
) -> GridSpec:
    """The geometry of the authors' public code: goal = the whole top row ``y = height - 1``,
    a ``(2 r + 1)``-square puddle centred at ``puddle_center`` (cut at the grid's edges)."""
    width = _check_int("width", width, 1)
    height = _check_int("height", height, 2)
    r = _check_int("puddle_radius", puddle_radius, 0)
    cx, cy = puddle_center
    puddle = tuple(
        c
        for c in _rectangle((cx - r, cx + r), (cy - r, cy + r))
        if 0 <= c[0] < width and 0 <= c[1] < height
    )
    goal = tuple((x, height - 1) for x in range(width))
    return GridSpec(width, height, start, goal, puddle)


def _rectangle(xs: tuple[int, int], ys: tuple[int, int]) -> tuple[Cell, ...]:
    (x0, x1), (y0, y1) = xs, ys
    if x0 > x1 or y0 > y1:
        raise ValueError(f"puddle rectangle x in {xs}, y in {ys} is empty, expected low <= high")
    return tuple((x, y) for x in range(x0, x1 + 1) for y in range(y0, y1 + 1))


# ---------------------------------------------------------------------------------- worlds
def grid_world(
    grid: GridSpec,
    T: int,
    *,
    r_step: float = -1.0,
    r_puddle: float = -0.5,
    r_goal: float = 0.0,
    slip: float = 0.0,
    reward_timing: RewardTiming = "state",
) -> MDP:
    """A grid world on ``grid`` with horizon ``T`` (moves) and start ``grid.start``.

    Parameters
    ----------
    grid : the geometry.
    T : number of moves (decisions).
    r_step, r_puddle, r_goal : reward of an ordinary, a puddle and a goal cell.
    slip : probability that a uniformly drawn move replaces the intended one.
    reward_timing : ``"state"`` (paper: ``r(s_t)`` for t = 0..T, an (S,) state reward) or
        ``"arrival"`` (authors: each move earns the entered cell's reward,
        ``r(s, a) = sum_s' P[s, a, s'] r(s')``, (S, A), ``R_T = 0``).
    """
    P = grid.transitions(slip)
    r_cell = grid.cell_rewards(r_step, r_puddle, r_goal)
    mu = np.zeros(grid.S)
    mu[grid.start_state] = 1.0
    if reward_timing == "state":
        return MDP.create(P, r_cell, T, mu, terminal=grid.goal_mask, reward_kind="state")
    if reward_timing == "arrival":
        r_sa = np.tensordot(P, r_cell, axes=([2], [0]))
        return MDP.create(P, r_sa, T, mu, terminal=grid.goal_mask, reward_kind="state_action")
    raise ValueError(f"reward_timing = {reward_timing!r}, expected 'state' or 'arrival'")


def puddle_world(
    grid: GridSpec | None = None,
    T: int = 18,
    *,
    r_step: float = -1.0,
    r_puddle: float = -0.5,
    r_goal: float = 0.0,
    slip: float = 0.0,
    reward_timing: RewardTiming = "state",
) -> MDP:
    """The paper's puddle world (Sec. 5.1), by default in a geometry reproducing its numbers.

    Defaults: :func:`paper_puddle_grid` (8 x 8, puddle x in 2..4, y in 1..3, start (0, 0),
    goal = the right wall, absorbing), ``T = 18`` moves, step -1, puddle -0.5, goal 0, the
    paper's objective ``sum_{t=0}^{T} r(s_t)`` (start cell counted).  Exact values: optimal
    total -6.5 (three puddle cells, then two ordinary cells, then the wall); a gamma-optimal
    agent with ``gamma < gamma_crit = 0.71131365955506`` enters the puddle at t = 3 and stays
    there: -11.  At ``gamma = 0`` every action ties (the state reward ``r(s_t)`` does not
    depend on ``a_t``), and for ``gamma`` below about 1.5e-3 differences such as
    ``0.5 gamma^3`` fall under :data:`rt.tabular.solve.TIE_RTOL` and spurious ties appear.
    See :func:`grid_world` for the parameters.
    """
    return grid_world(
        paper_puddle_grid() if grid is None else grid,
        T,
        r_step=r_step,
        r_puddle=r_puddle,
        r_goal=r_goal,
        slip=slip,
        reward_timing=reward_timing,
    )


def puddle_world_authors(
    grid: GridSpec | None = None,
    T: int = 19,
    *,
    r_step: float = -1.0,
    r_puddle: float = -0.5,
    r_goal: float = 0.0,
    slip: float = 0.0,
) -> MDP:
    """The authors' public puddle world: :func:`authors_puddle_grid` (6 x 6, goal = top row,
    3 x 3 puddle centred at (2, 1)), ``T = 19`` moves, each move earning the entered cell's
    reward (``reward_timing="arrival"``).

    Exact values: optimal total -3.5, puddle-staying total -9.5 (not the paper's -6.5 and -11),
    ``gamma_crit = 0.70853161903910``; the myopic agent (``gamma = 0``) enters the puddle at
    once and stays (-9.5) without ties, because arrival rewards depend on the action.
    """
    return grid_world(
        authors_puddle_grid() if grid is None else grid,
        T,
        r_step=r_step,
        r_puddle=r_puddle,
        r_goal=r_goal,
        slip=slip,
        reward_timing="arrival",
    )


def four_state_mdp(r_a: float = 0.5, r_b: float = 0.0, r_c: float = 2.0) -> MDP:
    """The 4-state MDP of the paper's Sec. 3 figure (left), horizon ``T = 2``, start ``s``.

    States :data:`FOUR_STATE_STATES` = (s, a, b, c), actions :data:`FOUR_STATE_ACTIONS` =
    (left, right).  ``s --left--> a --any--> a`` and ``s --right--> b --any--> c``; ``a`` and
    ``c`` loop on themselves.  Rewards on arrival, ``r(s, a) = sum_s' P(s' | s, a) r(s')``
    with ``r(s) = 0``, ``R_T = 0``: going left is worth ``(1 + gamma) r_a``, right
    ``r_b + gamma r_c``, so right is gamma-optimal iff ``gamma > (r_a - r_b) / (r_c - r_a)``
    (when ``r_c > r_a``): ``gamma_crit = 1/3`` for the defaults.
    """
    r_state = np.array([0.0, check_finite("r_a", r_a), check_finite("r_b", r_b),
                        check_finite("r_c", r_c)])
    s, a, b, c = range(4)
    nxt = np.array([[a, b], [a, a], [c, c], [c, c]])
    P = np.zeros((4, 2, 4))
    np.put_along_axis(P, nxt[..., None], 1.0, axis=2)
    r_sa = np.tensordot(P, r_state, axes=([2], [0]))
    mu = np.eye(4)[s]
    return MDP.create(P, r_sa, 2, mu, reward_kind="state_action")


def chain_mdp(
    N: int = 10,
    T: int | None = None,
    *,
    step_reward: float = -1.0,
    goal_reward: float = 0.0,
    slip: float = 0.0,
    back_reward: float | None = None,
) -> MDP:
    """The chain MDP of length ``N`` (paper, Sec. 3 figure, right): reach ``S_N`` fast.

    States ``S_1..S_N`` are indices ``0..N-1``; the start is ``S_1``; ``S_N`` is terminal
    (absorbing, reward 0).  The horizon ``T`` defaults to
    ``CHAIN_HORIZON_PER_STATE * N = 2 N`` (the paper gives no number; see
    :data:`CHAIN_HORIZON_PER_STATE` for why).  Actions :data:`CHAIN_ACTIONS`: ``forward``
    (``S_i -> S_{i+1}``) and ``back`` (``S_i -> S_{i-1}``; stays at ``S_1``).  With
    probability ``slip`` an action fails and the agent stays where it is.

    Reward (state-action, ``R_T = 0``): each step from a non-terminal state earns
    ``step_reward``, plus ``goal_reward`` when it reaches ``S_N``.  The paper asks for "reach
    ``S_N`` as fast as possible", which is the default true objective (``step_reward = -1``,
    ``goal_reward = 0``: total = minus the number of steps spent outside ``S_N``; optimal
    ``-(N - 1)`` when ``T >= N - 1``).  ``back_reward`` (default: ``step_reward``) replaces the step
    reward of ``back``: ``back_reward = -0.5`` makes a distractor like the puddle's, a cheaper
    step that leads nowhere, so that a gamma-agent with ``gamma^(N-1)`` small prefers to pace
    at ``S_1`` (total ``-0.5 T``) although going forward is total-optimal when
    ``N - 1 < 0.5 T`` ("N large against T" puts ``gamma_crit`` close to 1).
    ``step_reward = 0, goal_reward = 1`` is the paper's sparse reward ("r(s) = 0 except
    r(S_N) > 0 is a solution for gamma > 0"): for every
    gamma in (0, 1) only ``forward`` is gamma-optimal (where ``S_N`` is reachable in time);
    at gamma = 1 it does not reward speed (every policy reaching ``S_N`` by ``T`` ties) and
    at gamma = 0 every action ties except ``forward`` in ``S_{N-1}``.  Numerically the action
    gap ``d`` steps from ``S_N`` is of order ``gamma^d``: below
    :data:`rt.tabular.solve.TIE_RTOL` (relative 1e-9) backward induction reports ties (e.g.
    ``N = 10``, ``gamma = 0.1``).
    """
    N = _check_int("N", N, 2)
    T = CHAIN_HORIZON_PER_STATE * N if T is None else T
    slip = _check_prob("slip", slip)
    step_reward = check_finite("step_reward", step_reward)
    goal_reward = check_finite("goal_reward", goal_reward)
    s = np.arange(N)
    goal = N - 1
    fwd = np.where(s == goal, goal, np.minimum(s + 1, goal))
    back = np.where(s == goal, goal, np.maximum(s - 1, 0))
    P = np.zeros((N, 2, N))
    np.put_along_axis(P, np.stack([fwd, back], axis=1)[..., None], 1.0, axis=2)
    P = (1.0 - slip) * P
    P[s, :, s] += slip
    back_reward = step_reward if back_reward is None else check_finite("back_reward", back_reward)
    r = np.array([step_reward, back_reward])[None, :] + goal_reward * P[:, :, goal]
    r[goal] = 0.0
    terminal = s == goal
    return MDP.create(P, r, T, np.eye(N)[0], terminal=terminal, reward_kind="state_action")


def random_mdp(
    S: int = 50,
    A: int = 3,
    T: int = 20,
    seed: int = 0,
    *,
    jackpot_fraction: float = 0.1,
    jackpot_reward: float = 2.0,
) -> MDP:
    """A seeded random MDP with deterministic transitions and a state reward (issue 30's
    generality study of Algorithm 1), start state 0, no terminal state.

    Each ``(s, a)`` leads to a uniformly drawn state; ``r(s)`` is drawn uniformly from
    ``{-1, -0.9, ..., 0}`` except for a ``jackpot_fraction`` of the states, which pay
    ``jackpot_reward``: reaching and circling them is worth a detour, which a short-horizon
    agent may not see (``gamma_crit > 0``).  The objective is the paper's
    ``sum_{t=0}^{T} r(s_t)`` (``reward_kind="state"``, the Remark's stationary setting).
    The same arguments give the same MDP.

    Raises
    ------
    ValueError
        Naming ``S``, ``A``, ``T``, ``seed``, ``jackpot_fraction`` or ``jackpot_reward``.
    """
    S = _check_int("S", S, 2)
    A = _check_int("A", A, 1)
    T = _check_int("T", T, 1)
    seed = _check_int("seed", seed, 0)
    frac = _check_prob("jackpot_fraction", jackpot_fraction)
    jackpot = check_finite("jackpot_reward", jackpot_reward)
    rng = np.random.default_rng([seed, S, A, T])
    nxt = rng.integers(0, S, size=(S, A))
    P = np.zeros((S, A, S))
    np.put_along_axis(P, nxt[..., None], 1.0, axis=2)
    r = -rng.integers(0, 11, size=S) / 10.0
    r[rng.random(S) < frac] = jackpot
    return MDP.create(P, r, T, np.eye(S)[0], reward_kind="state")


def large_puddle_world(size: int = 16, T: int = 40) -> MDP:
    """The puddle world scaled up (issue 30: how episodes to v* grow with S and T): a
    ``size x size`` grid, goal the right wall, puddle ``x in 2..size-6``, ``y in 1..size/2-1``,
    the rewards of :func:`puddle_world`; ``size = 8`` is *not* the paper's grid (use
    :func:`puddle_world`)."""
    size = _check_int("size", size, 8)
    grid = paper_puddle_grid(size, size, (2, size - 6), (1, size // 2 - 1))
    return puddle_world(grid, T)


# ---------------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class World:
    """One entry of :data:`WORLDS`: a world of the paper (Sec. 3 figure, Sec. 5.1), its factory
    and how to name what it builds.

    The factory's keyword defaults are the world's defaults, the only ones: every command,
    :mod:`rt.tabular.envs` and :mod:`rt.tabular.figures` build the world through
    :meth:`build` (or :func:`make_world`) and override single parameters by name.

    Attributes
    ----------
    name : the world's name (``rt tabular ... --world NAME``).
    make : the factory, ``make(**params) -> MDP``; :attr:`defaults` are its keyword defaults.
    env_id : the gymnasium id under which :mod:`rt.tabular.envs` registers the world.
    actions : action names, in action-index order.
    summary : one line saying what the world is (paper section).
    grid : for a grid world, the geometry ``make`` uses when ``grid`` is None (or not given);
        None for other worlds.
    states : fixed state names in index order, or None (grid cells ``(x, y)``, else
        ``S_1 .. S_S``).
    """

    name: str
    make: Callable[..., MDP]
    env_id: str
    actions: tuple[str, ...]
    summary: str
    grid: Callable[[], GridSpec] | None = None
    states: tuple[str, ...] | None = None

    @property
    def defaults(self) -> dict[str, Any]:
        """``{parameter: default}`` of :attr:`make` (every parameter has one)."""
        return {p.name: p.default for p in inspect.signature(self.make).parameters.values()}

    def build(self, **params: Any) -> tuple[MDP, GridSpec | None]:
        """``(mdp, grid)``: the world with ``params`` overriding :attr:`defaults`.

        ``grid`` is the geometry of a grid world (``params["grid"]`` or :attr:`grid`), None
        otherwise.

        Raises
        ------
        ValueError
            For a parameter the factory does not take (naming it, its value and the world's
            parameters), for any bad value (raised by the factory), and for rewards whose total
            overflows float64 (:meth:`~rt.tabular.mdp.MDP.check_value_range` at gamma = 1).
            Every message names a parameter and its value: one that does not begin with a
            parameter given (numpy's "Maximum allowed dimension exceeded" for
            ``T=100000000000000000000``, say) is prefixed with the parameters given.
        MemoryError
            When the world is too large to allocate, prefixed in the same way.
        """
        self._check_names(params)
        grid = None
        given = params
        if self.grid is not None:
            grid = params.get("grid") or self.grid()
            params = {**params, "grid": grid}
        try:
            mdp = self.make(**params)
            mdp.check_value_range(1.0)
        except (ValueError, OverflowError, MemoryError) as exc:
            msg = " ".join(str(exc).split()) or type(exc).__name__
            if not given or any(msg.startswith((f"{k} =", f"{k}=")) for k in given):
                raise
            named = ", ".join(f"{k}={v!r}" for k, v in given.items())
            kind = MemoryError if isinstance(exc, MemoryError) else ValueError
            raise kind(f"{named}: world {self.name!r}: {msg}") from exc
        return mdp, grid

    def _check_names(self, params: dict[str, Any]) -> None:
        unknown = sorted(set(params) - set(self.defaults))
        if unknown:
            raise ValueError(
                f"{unknown[0]} = {params[unknown[0]]!r}: world {self.name!r} has no parameter "
                f"{unknown[0]!r} (its parameters: {', '.join(self.defaults)})"
            )

    def state_names(self, mdp: MDP, grid: GridSpec | None = None) -> list[str]:
        """Names of ``mdp``'s states: grid cells, :attr:`states`, or ``S_1 .. S_S``."""
        if grid is not None:
            return [str(grid.xy_of(s)) for s in range(grid.S)]
        if self.states is not None:
            return list(self.states)
        return [f"S_{i + 1}" for i in range(mdp.S)]

    def parse_params(self, items: Sequence[str]) -> dict[str, Any]:
        """``["N=12", "slip=0.1"]`` -> ``{"N": 12, "slip": 0.1}``, typed by :attr:`make`'s
        annotations, or by the default's type where there is none (the command line's
        ``--world-param``).

        Raises
        ------
        ValueError
            For an item without ``=``, an unknown parameter, a parameter given twice, a value
            of the wrong type, or a parameter that is not a number or a word (a
            :class:`GridSpec`).
        """
        hints = typing.get_type_hints(self.make)
        out: dict[str, Any] = {}
        texts: dict[str, str] = {}
        for item in items:
            key, sep, text = item.partition("=")
            key, text = key.strip(), text.strip()
            if not sep:
                raise ValueError(f"world_param = {item!r}, expected KEY=VALUE")
            if key in texts:  # the last one would silently win
                raise ValueError(
                    f"{key}={text}: world parameter {key!r} is given twice ({key}={texts[key]}, "
                    f"then {key}={text}); give each parameter once"
                )
            texts[key] = text
            self._check_names({key: text})
            hint = hints.get(key, type(self.defaults[key]))  # unannotated: the default's type
            out[key] = _parse_value(key, text, hint)
        return out


def _parse_value(key: str, text: str, hint: Any) -> Any:
    """``text`` as the type ``hint`` of parameter ``key`` (int, float, a Literal, or Optional)."""
    options = [a for a in typing.get_args(hint) if a is not type(None)]
    base = options[0] if typing.get_origin(hint) in (typing.Union, types.UnionType) else hint
    if typing.get_origin(base) is Literal:
        if text not in typing.get_args(base):
            raise ValueError(f"{key} = {text!r}, expected one of {typing.get_args(base)}")
        return text
    if base in (int, float):
        try:
            return base(text)
        except ValueError:
            raise ValueError(f"{key} = {text!r}, expected {base.__name__}") from None
    raise ValueError(f"{key} = {text!r}: a {base} cannot be given as text")


#: The registry: world name -> :class:`World`.  Adding a world is adding one entry here.
WORLDS: dict[str, World] = {
    w.name: w
    for w in (
        World("four-state", four_state_mdp, "rt/FourState-v0", FOUR_STATE_ACTIONS,
              "the 4-state MDP of the Sec. 3 figure (left)", states=FOUR_STATE_STATES),
        World("chain", chain_mdp, "rt/Chain-v0", CHAIN_ACTIONS,
              "the chain of the Sec. 3 figure (right): reach S_N as fast as possible"),
        World("puddle", puddle_world, "rt/PuddleWorld-v0", GRID_ACTIONS,
              "the puddle world of Sec. 5.1, in a geometry reproducing the paper's numbers",
              grid=paper_puddle_grid),
        World("puddle-authors", puddle_world_authors, "rt/PuddleWorldAuthors-v0", GRID_ACTIONS,
              "the puddle world of the authors' public code", grid=authors_puddle_grid),
    )
}


def get_world(name: str) -> World:
    """The :class:`World` called ``name``.

    Raises
    ------
    ValueError
        If no world has that name (naming it and the known names).
    """
    try:
        return WORLDS[name]
    except (KeyError, TypeError):
        raise ValueError(f"world = {name!r}, expected one of {tuple(WORLDS)}") from None


def make_world(name: str, **params: Any) -> MDP:
    """The world ``name`` as an :class:`MDP`, ``params`` overriding its defaults
    (``make_world("chain", N=12)``); see :meth:`World.build`."""
    return get_world(name).build(**params)[0]
