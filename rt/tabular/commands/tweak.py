"""``rt tabular tweak``: Algorithm 1 (reward tweaking, paper Sec. 4) in a tabular world, per
gamma and seed: the plain gamma-agent's total, the total of the gamma-agent planning with the
learned r~, whether that is the optimum ``v_1^*`` (exact backward induction, for reporting
only), the episodes it took, the last fit's status, its margin ``min_p D_p w`` and the
normalized direction's margin ``min_p D_p w / ||w||_2`` (``dir.marg``; for the logistic loss
the direction tends to the L2 max-margin one), and ``max |r~| / max |r|``.

The settings of Algorithm 1 are :class:`rt.tabular.tweak.TweakConfig` itself, nested with its
own names and defaults (``--param stationary|time|theorem2``, ``--loss lp|qp|logistic``,
``--pairs same-start|all-offset``, ``--bound``, ``--n-iterations``, ``--seed``, ...), so the
command line and ``reward_tweaking(mdp, gamma, TweakConfig(...))`` take the same words and give
the same results.  ``--stop-when-optimal`` (off by default) stops at the known optimum: for
demos only, a learner does not know v*.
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
    gamma: tuple[float, ...] = field(default=(0.3, 0.5), metadata={"help": "discounts, in [0, 1]"})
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
    t = cfg.tweak
    print(f"world={world.name} {mdp!r} optimal total={opt:g}")
    print(f"param={t.param} loss={t.loss} pairs={t.pairs} pairing={t.pairing} "
          f"bound={t.box if t.box is not None else 'none'} explore={t.explore} "
          f"stop_when_optimal={t.stop_when_optimal}")
    print(f"{'gamma':>6} {'seed':>5} {'plain':>8} {'tweaked':>8} {'optimal':>7} {'episodes':>9} "
          f"{'fit':>13} {'margin':>9} {'dir.marg':>9} {'|r~|/|r|':>9}")
    seeds = range(t.seed, t.seed + cfg.n_seeds)
    for g in cfg.gamma:
        reached = []
        for seed in seeds:
            res = reward_tweaking(mdp, g, dataclasses.replace(t, seed=seed), optimal_total=opt)
            last = res.log[-1]
            reach = res.trajectories_to_reach(opt)
            reached.append(res.reached_optimum)
            print(
                f"{g:>6.3g} {seed:>5} {res.plain_total:>8.3g} {res.final_total:>8.3g} "
                f"{'yes' if res.reached_optimum else 'no':>7} "
                f"{'-' if reach is None else reach:>9} {last.fit_status:>13} "
                f"{last.margin:>9.3g} {last.direction_margin:>9.3g} {res.r_scale:>9.3g}"
            )
        if cfg.n_seeds > 1:
            print(f"gamma={g:g}: the gamma-agent with the learned r~ ends at the optimum {opt:g} "
                  f"in {sum(reached)} of {len(reached)} seeds")
    return 0
