"""``rt tabular tweak``: Algorithm 1 (reward tweaking) in a tabular world, per gamma: the plain
gamma-agent's total, the total reached by reward tweaking, and the episodes it took."""

from __future__ import annotations

from dataclasses import dataclass, field

from rt.tabular.mdp import MDP
from rt.tabular.solve import backward_induction
from rt.tabular.tweak import TweakConfig, reward_tweaking
from rt.tabular.worlds import chain_mdp, puddle_world

WORLDS = ("puddle", "chain")


@dataclass(frozen=True)
class Config:
    world: str = field(default="puddle", metadata={"help": "world", "choices": WORLDS})
    gamma: tuple[float, ...] = field(default=(0.3, 0.5), metadata={"help": "discounts, in (0, 1]"})
    iterations: int = field(default=60, metadata={"help": "iterations of Algorithm 1"})
    per_iteration: int = field(default=10, metadata={"help": "episodes played per iteration"})
    epsilon: float = field(default=0.1, metadata={"help": "epsilon of the behaviour policy"})
    explore: str = field(
        default="optimistic",
        metadata={
            "help": "behaviour: optimistic (unvisited u=+1) or pessimistic",
            "choices": ("optimistic", "pessimistic"),
        },
    )
    fit: str = field(default="lp", metadata={"help": "r~ fit", "choices": ("lp", "logistic")})
    seeds: tuple[int, ...] = field(default=(0,), metadata={"help": "random seeds, one run each"})
    chain_n: int = field(default=12, metadata={"help": "chain length N (world 'chain')"})
    horizon: int = field(default=16, metadata={"help": "chain horizon T (world 'chain')"})
    chain_step_reward: float = field(default=1.0, metadata={"help": "chain step reward"})
    chain_goal_reward: float = field(default=3.0, metadata={"help": "chain goal reward"})
    stop_when_optimal: bool = field(
        default=True, metadata={"help": "stop once the greedy total reaches the (known) optimum"}
    )


def build_world(cfg: Config) -> MDP:
    """The configured MDP (puddle: the paper's 8 x 8 geometry, T = 18)."""
    if cfg.world == "puddle":
        return puddle_world()
    return chain_mdp(
        cfg.chain_n,
        cfg.horizon,
        step_reward=cfg.chain_step_reward,
        goal_reward=cfg.chain_goal_reward,
    )


def run(cfg: Config) -> int:
    mdp = build_world(cfg)
    opt = backward_induction(mdp, 1.0).value(mdp)
    print(f"world={cfg.world} {mdp!r} optimal total={opt:g}")
    print(f"{'gamma':>6} {'seed':>5} {'plain':>8} {'tweaked':>8} {'episodes':>9} {'margin':>8} "
          f"{'acc':>6}")
    for g in cfg.gamma:
        reached = []
        for seed in cfg.seeds:
            tcfg = TweakConfig(
                n_iterations=cfg.iterations,
                trajectories_per_iteration=cfg.per_iteration,
                epsilon=cfg.epsilon,
                explore=cfg.explore,
                fit=cfg.fit,
                seed=seed,
                stop_when_optimal=cfg.stop_when_optimal,
            )
            res = reward_tweaking(mdp, g, tcfg, optimal_total=opt)
            last = res.log[-1]
            reach = res.trajectories_to_reach(opt)
            reached.append(reach is not None)
            print(
                f"{g:>6.3g} {seed:>5} {res.plain_total:>8.3g} {last.total:>8.3g} "
                f"{'-' if reach is None else reach:>9} {last.margin:>8.3g} {last.accuracy:>6.3f}"
            )
        if len(cfg.seeds) > 1:
            print(f"gamma={g:g}: reward tweaking reached the optimum {opt:g} in "
                  f"{sum(reached)} of {len(reached)} seeds")
    return 0
