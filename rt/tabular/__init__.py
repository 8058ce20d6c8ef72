"""Exact finite-horizon MDP toolkit for reward tweaking (never imports torch)."""

from rt.tabular.mdp import MDP, make_mdp
from rt.tabular.solve import (
    Solution,
    backward_induction,
    evaluate,
    policy_value,
    total_reward_of_gamma_optimal,
)

__all__ = [
    "MDP",
    "Solution",
    "backward_induction",
    "evaluate",
    "make_mdp",
    "policy_value",
    "total_reward_of_gamma_optimal",
]
