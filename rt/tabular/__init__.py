"""Exact finite-horizon MDP toolkit for reward tweaking (never imports torch).

Importing it registers the worlds as gymnasium environments (``rt/PuddleWorld-v0``,
``rt/PuddleWorldAuthors-v0``, ``rt/Chain-v0``, ``rt/FourState-v0``; see
:mod:`rt.tabular.envs`).
"""

from rt.tabular import envs as _envs  # noqa: F401  (registers the gymnasium ids)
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
