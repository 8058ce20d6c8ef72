"""``rt tabular critical``: the exact critical discount of a world (paper, Sec. 3).

Prints ``gamma_crit`` (whether attained), the good intervals, the Blackwell threshold, the
pieces of [0, 1] with constant gamma-optimal actions, and a table gamma -> ``v_1^{pi_gamma}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rt.tabular.commands import WorldOptions, world_field
from rt.tabular.critical import critical_discount
from rt.tabular.solve import total_reward_of_gamma_optimal, total_reward_range_of_gamma_optimal


@dataclass(frozen=True)
class Config:
    world: WorldOptions = world_field("four-state")
    over: str = field(
        default="mu",
        metadata={"help": "total-optimal from mu, or from every state", "choices": ("mu", "all")},
    )
    gamma: tuple[float, ...] = field(
        default=(0.0, 0.1, 0.2, 0.3, 1 / 3, 0.4, 0.5, 0.7, 0.9, 1.0),
        metadata={"help": "discounts for the table gamma -> v_1^{pi_gamma}"},
    )


def run(cfg: Config) -> int:
    """Print the critical-discount report; returns 0."""
    world, mdp, _ = cfg.world.build()
    res = critical_discount(mdp, over=cfg.over)
    att = "attained" if res.gamma_crit_attained else "not attained"
    batt = "attained" if res.blackwell_attained else "not attained"
    print(f"world {world.name}: {mdp!r}; optimal total reward v_1^* = {res.v_star:.12g}")
    print(f"gamma_crit = {res.gamma_crit:.15g} ({att}; total-optimal over {cfg.over!r})")
    print("good gammas: " + " U ".join(str(iv) for iv in res.good))
    print(f"blackwell = {res.blackwell:.15g} ({batt}): every gamma above it is good")
    print(f"\n{len(res.pieces)} pieces with constant gamma-optimal actions:")
    print(f"  {'interval':<40} {'v_1 over gamma-optimal':>24}  good")
    for p in res.pieces:
        lo, hi = p.total_range
        print(f"  {str(p.interval):<40} {lo:>11.6g} .. {hi:<11.6g}  {'yes' if p.good else 'no'}")
    print(f"\n  {'gamma':>10}  {'v_1^{pi_gamma}':>14}  {'min .. max over ties':>22}  good")
    for g in cfg.gamma:
        v = total_reward_of_gamma_optimal(mdp, g)
        lo, hi = total_reward_range_of_gamma_optimal(mdp, g)
        print(f"  {g:>10.6g}  {v:>14.6g}  {lo:>10.6g} .. {hi:<10.6g}  "
              f"{'yes' if res.is_good(g) else 'no'}")
    return 0
