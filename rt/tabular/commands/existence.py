"""``rt tabular existence``: does a *stationary* r~ exist for a world?  An exact LP.

For each gamma, :func:`rt.tabular.existence.stationary_reward_exists` decides whether a
stationary state reward ``r~(s)`` (the paper's Remark on the tabular case / Algorithm 1) makes
the total-reward-optimal policy gamma-optimal with a margin, and the smallest box
``|r~|_inf <= B_min`` allowing margin 1.  Printed next to the world's ``gamma_crit``
(:func:`rt.tabular.critical.critical_discount`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rt.tabular.commands import WorldOptions, world_field
from rt.tabular.critical import critical_discount
from rt.tabular.existence import existence_set


@dataclass(frozen=True)
class Config:
    world: WorldOptions = world_field("puddle")
    gammas: tuple[float, ...] = field(
        default=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99),
        metadata={"help": "discounts in [0, 1) to decide existence for"},
    )
    states: str = field(
        default="reachable",
        metadata={"help": "margin at the (t, s) the optimal policy reaches from mu, or at all",
                  "choices": ("reachable", "all")},
    )
    form: str = field(
        default="state",
        metadata={"help": "r~(s) (the paper's Remark) or r~(s, a) (a variant)",
                  "choices": ("state", "state_action")},
    )
    separate: str = field(
        default="all",
        metadata={"help": "separate pi* from every other action, or only from the total-"
                          "suboptimal ones (needs --states all)",
                  "choices": ("all", "suboptimal")},
    )


def run(cfg: Config) -> int:
    """Print gamma, exists, m*, B_min per gamma, and gamma_crit; returns 0.

    ``verified``: backward induction on the returned r~ (margin 1, ``|r~|_inf = B_min``)
    reproduces the margin and the gamma-agent on it earns ``v_1^*``.
    """
    world, mdp, _ = cfg.world.build()
    results = existence_set(mdp, cfg.gammas, states=cfg.states, form=cfg.form,
                            separate=cfg.separate)
    crit = critical_discount(mdp)
    att = "attained" if crit.gamma_crit_attained else "not attained"
    print(f"world {world.name}: {mdp!r}; optimal total reward v_1^* = {crit.v_star:.12g}")
    print(f"gamma_crit = {crit.gamma_crit:.15g} ({att})")
    print(f"stationary r~ ({cfg.form}), margin at {cfg.states!r} (t, s), separating pi* from "
          f"{'every other' if cfg.separate == 'all' else 'every total-suboptimal'} action")
    print(f"  {'gamma':>8}  {'exists':>6}  {'m*':>11}  {'B_min':>11}  {'rows':>5}  "
          f"{'v_1 of gamma-agent':>18}  {'verified':>8}  {'gamma < gamma_crit':>18}")
    for r in results:
        total = "-" if not r.exists else f"{r.total_reward:.6g}"
        verified = "-" if not r.exists else ("yes" if r.verified else "no")
        below = "yes" if r.gamma < crit.gamma_crit else "no"
        print(f"  {r.gamma:>8.6g}  {'yes' if r.exists else 'no':>6}  {r.margin:>11.4g}  "
              f"{r.B_min:>11.4g}  {r.n_constraints:>5}  {total:>18}  {verified:>8}  "
              f"{below:>18}")
    good = [r.gamma for r in results if r.exists]
    print("exists at gamma in {" + ", ".join(f"{g:g}" for g in good) + "}")
    return 0
