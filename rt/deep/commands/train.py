"""``rt deep train``: finite-horizon TD3, optionally with reward tweaking (paper Sec. 5.2).

``--preset NAME`` applies a named method (:mod:`rt.deep.presets`, e.g. ``td3``, ``rt``) or a
size (``quick``) where it stands on the command line; options after it override it.
``--config FILE`` reads options from a TOML file (:func:`file_defaults`); every option on the
command line overrides the file. ``--seeds 0-9`` trains those seeds in one process with
stacked networks (:mod:`rt.deep.multiseed`), each in its own run folder.

Only :mod:`rt.deep.config` is imported here: ``--help`` and a refused option cost no torch
import; the training loop is imported when a run starts.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

from rt.deep import run_files, runs
from rt.deep.config import TrainConfig
from rt.deep.presets import BUDGETS, PRESETS, SIZES

#: Options of ``rt deep train`` that a ``--config`` file may not set, and why.
NOT_IN_FILE = {"config": "a config file does not name another one",
               "preset": "give --preset NAME on the command line"}


@dataclass(frozen=True)
class Config(TrainConfig):
    """``rt deep train``'s options: :class:`rt.deep.config.TrainConfig`, ``--preset``,
    ``--config`` and ``--seeds``."""

    #: What ``--help`` and the usage line show first (:func:`rt.config.add_dataclass_args`).
    MAIN_OPTIONS: ClassVar[tuple[str, ...]] = (
        "env", "gamma", "total_steps", "seed", "preset", "tweak", "run_dir", "config")

    preset: str = field(default="", metadata={"help": (
        "apply a named method or size where this option stands (options after it override "
        "it; it may be given more than once, e.g. --preset quick --preset rt): the methods "
        f"{', '.join(PRESETS)}; the size quick (the continuous puddle testbed's settings, 10k "
        "steps; the defaults are the paper's 1M-step ones); the tweaker budgets "
        f"{', '.join(BUDGETS)} (tweak_every and tweak_subsample: the tweaker's FLOPs per "
        "step as a fraction of the paper's, docs/results.md 'Tweaker budget'); see "
        "rt.deep.presets"),
        "choices": (*PRESETS, *SIZES), "metavar": "NAME"})
    config: str = field(default="", metadata={"help": (
        "a TOML file of options: flat names as on this command line, e.g. total_steps = "
        "20000, tweak_lr = 1e-5 (the [train] tables of studies/*.toml), or config.json's "
        "sections [td3], [tweaker], [run] with their own field names; options on the command "
        "line override the file"), "metavar": "FILE"})
    seeds: str = field(default="", metadata={"help": (
        "train these seeds (e.g. 0-9 or 0,3,5) in ONE process, their TD3 networks stacked "
        "(rt.deep.multiseed: about 3x the throughput of single runs for 10 seeds of 64-64 "
        "networks, 1.2x for 256-256, docs/benchmarks.md; not bit-identical to them). Each "
        "seed's folder is --run-dir with {seed} replaced, or its default folder; --seed is "
        "then not used")})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.preset:  # the command line's --preset never reaches the config
            raise ValueError(f"preset={self.preset!r}: a preset is applied to the command line "
                             "(expand_argv); from Python pass its options, "
                             "rt.deep.presets.preset_options(name)")

    def train_config(self, **changes) -> TrainConfig:
        """This config without ``preset``, ``config`` and ``seeds``, as :class:`TrainConfig`
        (what ``config.json`` records), with ``changes`` applied by flat names."""
        cfg = TrainConfig(**{f.name: getattr(self, f.name)
                             for f in dataclasses.fields(TrainConfig)})
        return cfg.replace(**changes) if changes else cfg


__all__ = ["Config", "expand_argv", "file_defaults", "run"]


def expand_argv(argv: list[str]) -> list[str]:
    """``--preset NAME`` (or ``--preset=NAME``) replaced in place by the options of the method
    or size preset ``NAME`` (:data:`rt.deep.presets.PRESETS`, :data:`rt.deep.presets.SIZES`):
    options typed after it override it. ``ValueError`` naming an unknown preset (and its
    closest match) or a missing name."""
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


def file_defaults(argv: list[str]) -> dict[str, Any]:
    """The options of the TOML file of the last ``--config FILE`` in ``argv``, by flat name
    (``{}`` without one): :mod:`rt.cli` makes them the parser's defaults, so every option on
    the command line overrides them. Keys and values as :func:`rt.config.options_from_mapping`
    reads them; ``ValueError`` naming the file and an unknown key (with its closest match),
    a value of the wrong type, or a key of :data:`NOT_IN_FILE`."""
    from rt.config import read_toml_options

    path = None
    for i, tok in enumerate(argv):
        if tok == "--config":
            if i + 1 >= len(argv):
                raise ValueError("--config needs a file, e.g. --config train.toml")
            path = argv[i + 1]
        elif tok.startswith("--config="):
            path = tok.split("=", 1)[1]
    if not path:
        return {}
    return read_toml_options(path, Config, refused=NOT_IN_FILE)


def run(cfg: Config) -> int:
    """Train, then print the run folder(s) and the final re-evaluation.

    Returns 0 also when a signal stopped the run after a checkpoint (the resume command was
    printed): the job did what it was asked, nothing is lost.
    """
    from rt.deep.train import finished, train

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
        final = run_files.read_final(run_dir / runs.FINAL)
        for name in ("best", "last"):
            f = final[name]
            print(f"{name:>4} policy: {f['mean']:.2f} +- {f.get('std', float('nan')):.2f} "
                  f"over {f.get('episodes', 0)} episodes")
    return 0
