"""Exact finite-horizon MDP toolkit for reward tweaking (never imports torch or gymnasium).

The worlds of the paper are in :mod:`rt.tabular.worlds` (the registry ``WORLDS``); importing
:mod:`rt.tabular.envs` registers them as gymnasium environments (``rt/PuddleWorld-v0``, ...),
which ``import rt.tabular`` does not do, so that the exact core stays free of gymnasium.
"""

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
