"""``rt tabular solve``: solve a world exactly for several discounts and print, per gamma, the
total reward ``v_1^{pi_gamma}`` of the gamma-optimal policy, the optimal total ``v_1^*`` and
the gamma-optimal path from the start (paper, Sec. 3 and Sec. 5.1)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rt.tabular.commands import WorldOptions, world_field
from rt.tabular.mdp import MDP
from rt.tabular.solve import (
    backward_induction,
    policy_value,
    total_reward_range_of_gamma_optimal,
)


@dataclass(frozen=True)
class Config:
    world: WorldOptions = world_field("puddle")
    gamma: tuple[float, ...] = field(
        default=(0.0, 0.5, 0.7, 0.72, 0.9, 1.0), metadata={"help": "discounts to solve for"}
    )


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
    world, mdp, grid = cfg.world.build()
    state_names = world.state_names(mdp, grid)
    v_star = backward_induction(mdp, 1.0).value(mdp)
    print(f"world {world.name}: {mdp!r}; optimal total reward v_1^* = {v_star:g}")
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
        print("  actions: " + " ".join(world.actions[a] for a in actions))
    return 0
