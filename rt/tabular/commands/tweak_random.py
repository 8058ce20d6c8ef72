"""``rt tabular tweak-random``: the generality study of Algorithm 1 (issue 30) on seeded random
MDPs (:func:`rt.tabular.worlds.random_mdp`: deterministic transitions, state rewards with
"jackpot" states, S in 50 / 100 / 200, T in 10 / 20 / 30), each at three discounts below its
gamma_crit (grid estimate): per run, does the existence LP say an r~ exists, and does Algorithm
1 reach ``v_1^*`` (exact backward induction)?  Resumable (one JSON per run under ``--out``);
writes ``config.json``, ``records.json``, ``skipped.json`` and ``table.md`` there.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from rt.tabular.tweak import TweakConfig
from rt.tabular.tweak_study import random_study, random_table

#: Algorithm 1's settings of the generality study: the plan-margin LP and the frontier
#: exploration, 60 iterations of 10 episodes, no early stop.
RANDOM_TWEAK = TweakConfig(loss="plan-margin", explore="frontier", n_iterations=60,
                           patience=0, max_cuts=3, max_pairs=5000, n_holdout=50)


@dataclass(frozen=True)
class Config:
    n_mdps: int = field(default=20, metadata={"help": "random MDPs (generator seeds 0, 1, ... "
                                                      "whose plain agent fails somewhere)"})
    actions: int = field(default=3, metadata={"help": "actions per state"})
    n_gammas: int = field(default=3, metadata={"help": "discounts per MDP, below gamma_crit"})
    out: str = field(default="studies/results/tabular-random",
                     metadata={"help": "folder for the cached runs and the table"})
    tweak: TweakConfig = field(default_factory=lambda: RANDOM_TWEAK, metadata={"prefix": ""})

    def __post_init__(self) -> None:
        for name in ("n_mdps", "actions", "n_gammas"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} = {v!r}, expected an integer >= 1")


def run(cfg: Config) -> int:
    """Run (or load) the runs, print and write the table; returns 0."""
    records, skipped = random_study(cfg.out, cfg.n_mdps, cfg.tweak, A=cfg.actions,
                                    n_gammas=cfg.n_gammas, param=cfg.tweak.param)
    out = Path(cfg.out)
    table = random_table(records)
    (out / "table.md").write_text(table + "\n")
    (out / "records.json").write_text(json.dumps(records, indent=0, sort_keys=True))
    (out / "skipped.json").write_text(json.dumps(skipped, indent=0, sort_keys=True))
    print(table)
    print(f"skipped generator seeds (plain agent optimal at almost every gamma): "
          f"{[s['seed'] for s in skipped]}")
    print(f"wrote {out / 'table.md'}, {out / 'records.json'}")
    return 0
