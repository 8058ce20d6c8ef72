"""``rt tabular solve``: solve a world exactly for several discounts and print, per gamma, the
total reward ``v_1^{pi_gamma}`` of the gamma-optimal policy, the optimal total ``v_1^*`` and
the gamma-optimal path from the start (paper, Sec. 3 and Sec. 5.1)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rt.tabular.mdp import MDP
from rt.tabular.solve import (
    backward_induction,
    policy_value,
    total_reward_range_of_gamma_optimal,
)
from rt.tabular.worlds import (
    CHAIN_ACTIONS,
    FOUR_STATE_ACTIONS,
    FOUR_STATE_STATES,
    GRID_ACTIONS,
    GridSpec,
    authors_puddle_grid,
    chain_mdp,
    four_state_mdp,
    paper_puddle_grid,
    puddle_world,
    puddle_world_authors,
)

WORLDS = ("four-state", "chain", "puddle", "puddle-authors")


@dataclass(frozen=True)
class Config:
    world: str = field(
        default="puddle", metadata={"help": "which world to solve", "choices": WORLDS}
    )
    gamma: tuple[float, ...] = field(
        default=(0.0, 0.5, 0.7, 0.72, 0.9, 1.0), metadata={"help": "discounts to solve for"}
    )
    horizon: int | None = field(
        default=None, metadata={"help": "horizon T (default: the world's own; chain: 2 N)"}
    )
    chain_n: int = field(default=10, metadata={"help": "chain length N (world 'chain' only)"})


def build_world(cfg: Config) -> tuple[MDP, GridSpec | None, tuple[str, ...], list[str]]:
    """(mdp, grid or None, action names, state names) of the configured world."""
    T = cfg.horizon
    if cfg.world == "four-state":
        if T is not None:
            raise ValueError(f"horizon = {T}, but the four-state MDP has a fixed horizon 2")
        return four_state_mdp(), None, FOUR_STATE_ACTIONS, list(FOUR_STATE_STATES)
    if cfg.world == "chain":
        mdp = chain_mdp(cfg.chain_n, 2 * cfg.chain_n if T is None else T)
        return mdp, None, CHAIN_ACTIONS, [f"S_{i + 1}" for i in range(mdp.S)]
    if cfg.world in ("puddle", "puddle-authors"):
        paper = cfg.world == "puddle"
        grid = paper_puddle_grid() if paper else authors_puddle_grid()
        make = puddle_world if paper else puddle_world_authors
        mdp = make(grid) if T is None else make(grid, T)
        return mdp, grid, GRID_ACTIONS, [str(grid.xy_of(s)) for s in range(grid.S)]
    raise ValueError(f"world = {cfg.world!r}, expected one of {WORLDS}")


def greedy_path(mdp: MDP, policy: np.ndarray) -> tuple[list[int], list[int]]:
    """States (k + 1) and actions (k) from the most likely start, following the most likely
    next state under ``policy`` (T, S) until a terminal state or ``T`` (exact for
    deterministic worlds)."""
    s = int(np.argmax(mdp.mu))
    states, actions = [s], []
    for t in range(mdp.T):
        if mdp.terminal[s]:
            break
        a = int(policy[t, s])
        row = mdp.P[[s * mdp.A + a]].toarray()[0] if mdp.is_sparse else mdp.P[s, a]
        s = int(np.argmax(row))
        actions.append(a)
        states.append(s)
    return states, actions


def run(cfg: Config) -> int:
    """Print one block per gamma; returns 0."""
    mdp, grid, action_names, state_names = build_world(cfg)
    v_star = backward_induction(mdp, 1.0).value(mdp)
    print(f"world {cfg.world}: {mdp!r}; optimal total reward v_1^* = {v_star:g}")
    if grid is not None:
        print(f"grid {grid.width} x {grid.height}, start {grid.start}, "
              f"{len(grid.goal)} goal cells, {len(grid.puddle)} puddle cells")
    for gamma in cfg.gamma:
        sol = backward_induction(mdp, gamma)
        v = policy_value(mdp, sol.policy, 1.0)
        lo, hi = total_reward_range_of_gamma_optimal(mdp, gamma)
        states, actions = greedy_path(mdp, sol.policy)
        flag = "optimal" if np.isclose(v, v_star, rtol=0, atol=1e-9) else "SUB-OPTIMAL"
        print(f"\ngamma = {gamma:g}: v_1^(pi_gamma) = {v:g} ({flag}), v_1^* = {v_star:g}; "
              f"all gamma-optimal policies (ties included): {lo:g} .. {hi:g}")
        print("  path:    " + " -> ".join(state_names[s] for s in states))
        print("  actions: " + " ".join(action_names[a] for a in actions))
    return 0
