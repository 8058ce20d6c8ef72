"""``rt deep train``: finite-horizon TD3, optionally with reward tweaking (paper Sec. 5.2).

``--preset NAME`` applies a named method (:mod:`rt.deep.presets`, e.g. ``td3``, ``rt``) where it
stands on the command line; options after it override it. ``--seeds 0-9`` trains those seeds
in one process with stacked networks (:mod:`rt.deep.multiseed`), each in its own run folder.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from rt.deep import runs
from rt.deep.train import TrainConfig, finished, train


@dataclass(frozen=True)
class Config(TrainConfig):
    """``rt deep train``'s options: :class:`rt.deep.train.TrainConfig` and ``--seeds``."""

    seeds: str = field(default="", metadata={"help": (
        "train these seeds (e.g. 0-9 or 0,3,5) in ONE process, their TD3 networks stacked "
        "(rt.deep.multiseed: about 3x the throughput of single runs for 10 seeds of 64-64 "
        "networks, 1.2x for 256-256, docs/benchmarks.md; not bit-identical to them). Each "
        "seed's folder is --run-dir with {seed} replaced, or its default folder; --seed is "
        "then not used")})

    def train_config(self, **changes) -> TrainConfig:
        """This config without ``seeds``, as :class:`TrainConfig` (what ``config.json``
        records), with ``changes`` applied by flat names."""
        cfg = TrainConfig(**{f.name: getattr(self, f.name)
                             for f in dataclasses.fields(TrainConfig)})
        return cfg.replace(**changes) if changes else cfg

__all__ = ["Config", "expand_argv", "run"]


def expand_argv(argv: list[str]) -> list[str]:
    """``--preset NAME`` (or ``--preset=NAME``) replaced in place by the options of the method
    preset ``NAME`` (:data:`rt.deep.presets.PRESETS`): options typed after it override it.
    ``ValueError`` naming an unknown preset or a missing name."""
    from rt.deep.presets import preset_argv

    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--preset" or tok.startswith("--preset="):
            if tok == "--preset":
                if i + 1 >= len(argv) or argv[i + 1].startswith("-"):
                    raise ValueError("--preset needs a name, e.g. --preset rt")
                name, i = argv[i + 1], i + 2
            else:
                name, i = tok.split("=", 1)[1], i + 1
            out += preset_argv(name)
        else:
            out.append(tok)
            i += 1
    return out


def run(cfg: Config) -> int:
    """Train, then print the run folder(s) and the final re-evaluation.

    Returns 0 also when a signal stopped the run after a checkpoint (the resume command was
    printed): the job did what it was asked, nothing is lost.
    """
    if cfg.seeds:
        from rt.deep.multiseed import train_seeds
        from rt.deep.study import parse_seeds

        if cfg.seed != 0:
            raise ValueError(f"seed={cfg.seed} and seeds={cfg.seeds!r}: give one of them")
        seeds = parse_seeds(cfg.seeds)
        dirs = train_seeds([cfg.train_config(seed=s) for s in seeds], seeds_text=cfg.seeds)
    else:
        dirs = [train(cfg.train_config())]
    for run_dir in dirs:
        print(f"run folder: {run_dir}")
        if not finished(run_dir):
            print("stopped before the end (checkpoint written); see the resume command above")
            continue
        final = runs.read_final(run_dir / runs.FINAL)
        for name in ("best", "last"):
            f = final[name]
            print(f"{name:>4} policy: {f['mean']:.2f} +- {f.get('std', float('nan')):.2f} "
                  f"over {f.get('episodes', 0)} episodes")
    return 0
