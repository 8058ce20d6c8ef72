"""``rt tabular tweak-study``: Algorithm 1 over worlds x gamma x parametrization x loss x seeds
(:mod:`rt.tabular.tweak_study`): the fraction of seeds whose gamma-agent with the learned r~
earns the optimal total, the episodes used, ``max |r~| / max |r|`` and the correlation with
Theorem 1's kappa-PI r~.  Resumable: each run is cached as JSON under ``--out``; writes
``table.md``, ``records.json`` (one record per run), ``summary.json`` (per cell) and the
figure ``tweak_study.<format>`` there.

The early stop at the known optimum is **off** (``--no-stop-when-optimal``, the default): a
learner does not know v*; runs stop by the patience rule (``--patience``) or after
``--n-iterations``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from rt.tabular.tweak import PAPER_LOSSES, PARAMS, TweakConfig
from rt.tabular.tweak_study import (
    EXTRA_WORLDS,
    STUDY_GAMMAS,
    STUDY_WORLDS,
    load_cached,
    markdown_tables,
    run_grid,
    summarize,
)

#: The study's Algorithm 1 settings (smaller than ``rt tabular tweak``'s so that the 1800-run
#: grid fits in under an hour on one shared core).
STUDY_TWEAK = TweakConfig(n_iterations=15, trajectories_per_iteration=10, max_cuts=3,
                          max_pairs=5000, n_holdout=50, patience=5)


@dataclass(frozen=True)
class Config:
    worlds: tuple[str, ...] = field(
        default=tuple(STUDY_WORLDS),
        metadata={"help": "study worlds: " + "; ".join(
            f"{k} = {v[0]} {v[1] or ''}" for k, v in STUDY_WORLDS.items())
            + "; also " + ", ".join(EXTRA_WORLDS) + " (16 x 16 puddle, T = 40)"},
    )
    gammas: tuple[float, ...] = field(default=STUDY_GAMMAS, metadata={"help": "discounts"})
    params: tuple[str, ...] = field(default=PARAMS, metadata={"help": "parametrizations"})
    losses: tuple[str, ...] = field(
        default=PAPER_LOSSES,
        metadata={"help": "losses: the paper's lp, qp, logistic (the default grid), and the plan "
                          "losses plan-margin, plan-logistic (not for theorem2: n/a)"})
    n_seeds: int = field(default=10, metadata={"help": "seeds per cell: seed, seed + 1, ..."})
    out: str = field(default="runs/tweak-study",
                     metadata={"help": "folder for the cached runs, table and figure"})
    format: str = field(default="png", metadata={"help": "figure format",
                                                  "choices": ("png", "pdf", "svg")})
    summarize_only: bool = field(
        default=False,
        metadata={"help": "run nothing: summarize every cached run under --out in the grid "
                          "(any seed), e.g. after runs with different --seed / --n-seeds"})
    tweak: TweakConfig = field(default_factory=lambda: STUDY_TWEAK, metadata={"prefix": ""})

    def __post_init__(self) -> None:
        n = self.n_seeds
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n_seeds = {n!r}, expected an integer >= 1")
        if self.format not in ("png", "pdf", "svg"):
            raise ValueError(f"format = {self.format!r}, expected 'png', 'pdf' or 'svg'")
        for g in self.gammas:
            if not (0.0 <= g < 1.0):
                raise ValueError(f"gammas contains {g!r}, expected discounts in [0, 1)")


def run(cfg: Config) -> int:
    """Run (or load) the grid, print and write the tables and the figure; returns 0."""
    import matplotlib

    matplotlib.use("Agg")
    from rt.tabular.figures import study_figure

    t0 = time.perf_counter()
    seeds = range(cfg.tweak.seed, cfg.tweak.seed + cfg.n_seeds)
    t = cfg.tweak
    print(f"tweak-study: worlds {cfg.worlds}, gammas {cfg.gammas}, params {cfg.params}, "
          f"losses {cfg.losses}, {cfg.n_seeds} seeds; pairs = {t.pairs}, pairing = {t.pairing}, "
          f"bound = {t.bound} (0: none for qp/logistic, 1 for lp), explore = {t.explore}, "
          f"stop_when_optimal = {t.stop_when_optimal}")
    if cfg.summarize_only:
        records = load_cached(cfg.out, cfg.worlds, cfg.gammas, cfg.params, cfg.losses,
                              cfg.tweak)
        print(f"summarizing {len(records)} cached runs under {cfg.out} (no new runs)")
    else:
        records = run_grid(cfg.out, cfg.worlds, cfg.gammas, cfg.params, cfg.losses, seeds,
                           cfg.tweak)
    summary = summarize(records)
    table = markdown_tables(summary, cfg.worlds, cfg.gammas, cfg.params, cfg.losses)
    out = Path(cfg.out)
    (out / "table.md").write_text(table + "\n")
    (out / "records.json").write_text(json.dumps(records, indent=0, sort_keys=True))
    rows = [dict(world=k[0], param=k[1], loss=k[2], gamma=k[3],
                 **{f: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for f, v in val.items()})
            for k, val in sorted(summary.items())]
    (out / "summary.json").write_text(json.dumps(rows, indent=0, sort_keys=True))
    fig = study_figure(summary, cfg.worlds, cfg.gammas, cfg.params, cfg.losses)
    path = out / f"tweak_study.{cfg.format}"
    fig.savefig(path, dpi=120)
    print(table)
    print(f"wrote {out / 'table.md'}, {out / 'records.json'}, {path} "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0
