"""``rt tabular tweak``: Algorithm 1 (reward tweaking, paper Sec. 4) in a tabular world, per
gamma and seed: the plain gamma-agent's total, the total reached by reward tweaking, and the
episodes it took.

The settings of Algorithm 1 are :class:`rt.tabular.tweak.TweakConfig` itself, nested with its
own names and defaults (``--n-iterations``, ``--trajectories-per-iteration``, ``--seed``, ...),
so the command line and ``reward_tweaking(mdp, gamma, TweakConfig(...))`` take the same words
and give the same results.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from rt.tabular.commands import WorldOptions, world_field
from rt.tabular.solve import backward_induction
from rt.tabular.tweak import TweakConfig, reward_tweaking


@dataclass(frozen=True)
class Config:
    world: WorldOptions = world_field("puddle")
    gamma: tuple[float, ...] = field(default=(0.3, 0.5), metadata={"help": "discounts, in (0, 1]"})
    n_seeds: int = field(
        default=1, metadata={"help": "runs per gamma, with seeds seed, seed + 1, ..."}
    )
    tweak: TweakConfig = field(default_factory=TweakConfig, metadata={"prefix": ""})

    def __post_init__(self) -> None:
        n = self.n_seeds
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n_seeds = {n!r}, expected an integer >= 1")


def run(cfg: Config) -> int:
    """Print one row per (gamma, seed) and, with several seeds, a summary per gamma; returns 0."""
    world, mdp, _ = cfg.world.build()
    opt = backward_induction(mdp, 1.0).value(mdp)
    print(f"world={world.name} {mdp!r} optimal total={opt:g}")
    print(f"{'gamma':>6} {'seed':>5} {'plain':>8} {'tweaked':>8} {'episodes':>9} {'margin':>8} "
          f"{'acc':>6}")
    seeds = range(cfg.tweak.seed, cfg.tweak.seed + cfg.n_seeds)
    for g in cfg.gamma:
        reached = []
        for seed in seeds:
            tcfg = dataclasses.replace(cfg.tweak, seed=seed)
            res = reward_tweaking(mdp, g, tcfg, optimal_total=opt)
            last = res.log[-1]
            reach = res.trajectories_to_reach(opt)
            reached.append(reach is not None)
            print(
                f"{g:>6.3g} {seed:>5} {res.plain_total:>8.3g} {last.total:>8.3g} "
                f"{'-' if reach is None else reach:>9} {last.margin:>8.3g} {last.accuracy:>6.3f}"
            )
        if cfg.n_seeds > 1:
            print(f"gamma={g:g}: reward tweaking reached the optimum {opt:g} in "
                  f"{sum(reached)} of {len(reached)} seeds")
    return 0
