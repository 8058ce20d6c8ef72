"""Studies: grids of ``rt deep train`` options x seeds, their run folders, and the engines
that train them (``rt deep sweep``).

A *study* is a set of axes (each any option of ``rt deep train``, or ``method``: the named
presets of :mod:`rt.deep.presets`), a list of seeds and fixed options for every run. It is
given on the command line (``--grid gamma=0.95,0.97 --grid method=td3,rt --seeds 0-4``) or
in a TOML file (``--study studies/paper-hopper.toml``)::

    description = "the paper's Hopper study"
    out = "runs/paper-hopper"          # default --out
    seeds = "0-4"                      # or [0, 1, 2, 3, 4]

    [grid]                             # the axes, in this order in the run names
    method = ["td3", "rt"]
    gamma = [0.9, 0.95, 0.99]

    [train]                            # fixed options of every run (flat names)
    env = "Hopper-v5"
    total_steps = 1_000_000

The command line wins over the file: a ``--grid`` axis replaces the file's axis of that name,
``--seeds`` its seeds, and an option of ``--train-args`` its ``[train]`` value.

:func:`plan` turns a :class:`Study` into :class:`PlannedRun` s (folder, parsed config, status,
``rt deep train`` arguments); every value is checked by the same parser and the same
``TrainConfig`` checks as ``rt deep train`` before anything runs. :func:`write_study` writes
``<out>/study.json``, the contract with ``rt deep report`` (see :func:`study_json`).
:func:`run_local` (a process pool) and :func:`run_ray` (one Ray task per run) train them;
both start ``rt deep train`` as a child process per run, so the run's own lock
(:class:`rt.deep.runs.RunLock`) and checkpoints protect it whichever engine runs it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import difflib
import functools
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rt.config import Leaf, add_dataclass_args, flatten, from_namespace, leaves
from rt.deep import run_files, runs
from rt.deep.config import RUN_ONLY, TrainConfig

__all__ = ["METHOD", "PlannedRun", "Study", "check_ray_address", "load_study_file", "make_study",
           "option_argv", "parse_grid", "parse_seeds", "parse_train_args", "parse_value", "plan",
           "ray_connect", "read_study_json", "run_local", "run_ray", "start_flags",
           "study_json", "write_study"]

#: The axis of method presets (:func:`rt.deep.presets.get_preset`).
METHOD = "method"
#: The name of ``<out>/study.json`` (read by ``rt deep report``).
STUDY_FILE = "study.json"
#: The sweep's own lock in a run folder (held while the sweep trains the run).
SWEEP_LOCK = ".sweep.lock"
#: The lock of ``<out>/study.json``'s update (held while a sweep reads, merges and writes it).
STUDY_LOCK = ".study.lock"
#: Options the sweep sets per run itself: never an axis nor a fixed option.
SWEEP_SET = ("seed", *RUN_ONLY)
#: Keys of a TOML study file.
FILE_KEYS = ("description", "out", "seeds", "grid", "train", "reward_from_study")
#: The axis of a frozen-r~ study's source seeds (with ``reward_from_study``): not an option
#: of ``rt deep train``; by default a run's source has the run's own seed.
SOURCE_SEED = "reward_from_seed"
#: The most runs a study may plan (checked from the axis lengths, before any run is built:
#: the paper's Hopper grid is 80 runs, the testbed study 450).
MAX_RUNS = 10_000
#: The most seeds of a study (checked before a range is expanded).
MAX_SEEDS = 10_000


@dataclass(frozen=True)
class Study:
    """A grid of ``rt deep train`` options x seeds.

    Attributes
    ----------
    axes : axis name (flat option name, or :data:`METHOD`) -> its values, in grid order.
    seeds : the seeds of every cell.
    train : flat options of every run from the study file's ``[train]`` table.
    train_args : the ``--train-args`` tokens, passed on verbatim after the other options
        (so they win over ``train``).
    description : free text (from the study file).
    """

    axes: dict[str, tuple[Any, ...]]
    seeds: tuple[int, ...]
    train: dict[str, Any] = field(default_factory=dict)
    train_args: tuple[str, ...] = ()
    description: str = ""
    #: a study folder whose finished runs pay the frozen r~: the ``reward_from`` axis then
    #: holds method names of that study, resolved per run (:func:`frozen_source`)
    reward_from_study: str = ""

    @property
    def fixed(self) -> dict[str, Any]:
        """The fixed options of every run: ``train``, then those of ``train_args``."""
        return {**self.train, **parse_train_args(self.train_args)}


@dataclass(frozen=True)
class PlannedRun:
    """One cell x seed of a study: its folder, training config, status and command."""

    name: str
    run_dir: Path
    config: TrainConfig
    status: str  # "new", "resume" or "done"
    argv: tuple[str, ...]  # the rt deep train arguments (with --resume / --overwrite)
    method: str = ""
    seed: int = 0
    values: dict[str, Any] = field(default_factory=dict)  # axis -> value
    #: options of the method preset that an axis or a fixed option replaced:
    #: option -> (the preset's value, the run's value)
    overrides: dict[str, tuple[Any, Any]] = field(default_factory=dict)
    #: the fixed options of its study (:attr:`Study.fixed`): which study it belongs to
    fixed: dict[str, Any] = field(default_factory=dict)

    @property
    def gamma(self) -> float:
        return float(self.config.gamma)

    @property
    def base_argv(self) -> tuple[str, ...]:
        """The arguments without ``--resume`` / ``--overwrite`` (decided when it starts)."""
        return tuple(a for a in self.argv if a not in ("--resume", "--overwrite"))


# ----------------------------------------------------------------------------- values
@functools.lru_cache(maxsize=1)
def _leaves() -> dict[str, Leaf]:
    return {leaf.flat: leaf for leaf in leaves(TrainConfig)}


def _option_name(name: str, what: str, *, axis: bool = False) -> str:
    """``tweak-lr`` / ``--tweak-lr`` -> ``tweak_lr``; ``ValueError`` for an unknown name
    (``method`` is a name only for an ``axis``)."""
    flat = str(name).strip().lstrip("-").replace("-", "_")
    known = _leaves()
    if flat == METHOD and axis:
        return flat
    if flat in ("seed", SOURCE_SEED) and axis:
        return flat
    if flat in SWEEP_SET:
        hint = "use --seeds (or seeds = ... in the study file)" if flat == "seed" else \
            "the sweep sets it for every run"
        raise ValueError(f"{what} {name!r}: {hint}")
    if flat not in known:
        close = difflib.get_close_matches(flat, [*known, METHOD], n=3)
        extra = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ValueError(f"{what} {name!r} is not an option of rt deep train{extra}; see "
                         "rt deep train --help (or 'method' for the method presets)")
    return flat


_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def _scalar(leaf: Leaf, raw: Any, where: str) -> Any:
    tp = leaf.type
    if tp is bool:
        if isinstance(raw, bool):
            return raw
        if isinstance(raw, str) and raw.strip().lower() in (*_TRUE, *_FALSE):
            return raw.strip().lower() in _TRUE
        raise ValueError(f"{where}={raw!r}: expected true or false")
    if tp is int:
        if isinstance(raw, bool):
            raise ValueError(f"{where}={raw!r}: expected an integer")
        if isinstance(raw, int):
            return raw
        if isinstance(raw, str):
            try:
                return int(raw.strip().replace("_", ""))
            except ValueError:
                pass
        raise ValueError(f"{where}={raw!r}: expected an integer")
    if tp is float:
        if isinstance(raw, bool):
            raise ValueError(f"{where}={raw!r}: expected a number")
        if isinstance(raw, (int, float)):
            try:
                return float(raw)
            except OverflowError:  # an integer past a float (10**400 in a TOML file)
                raise ValueError(f"{where}={raw!r}: too large for a number") from None
        if isinstance(raw, str):
            try:
                return float(raw.strip())
            except ValueError:
                pass
        raise ValueError(f"{where}={raw!r}: expected a number")
    if not isinstance(raw, str):
        raise ValueError(f"{where}={raw!r}: expected a string")
    bad = [c for c in raw if ord(c) < 32 or ord(c) == 127]
    if bad:
        raise ValueError(f"{where}={raw!r}: holds the control character {bad[0]!r} (a path, "
                         "an env id or a name cannot)")
    value = raw.strip()
    choices = leaf.field.metadata.get("choices")
    if choices and value not in choices:
        raise ValueError(f"{where}={raw!r}: expected one of {', '.join(map(str, choices))}")
    return value


def parse_value(name: str, raw: Any, *, what: str = "grid") -> Any:
    """One value of option ``name`` (flat name), typed as ``rt deep train`` types it.

    ``raw`` is a command-line string (``"0.97"``, ``"true"``, ``"64 64"`` for a list option)
    or a TOML value (a number, a bool, a list). ``ValueError`` naming the option and value.
    """
    leaf = _leaves()[name]
    where = f"{what} {name}"
    if not leaf.is_seq:
        return _scalar(leaf, raw, where)
    items = raw.replace("x", " ").split() if isinstance(raw, str) else raw
    if not isinstance(items, (list, tuple)) or not items:
        raise ValueError(f"{where}={raw!r}: expected a list of values, e.g. '64 64'")
    return tuple(_scalar(leaf, x, where) for x in items)


def _axis_values(axis: str, raws: Iterable[Any]) -> tuple[Any, ...]:
    if isinstance(raws, dict):
        raise ValueError(f"grid axis {axis!r} is a table ({raws!r}): give a list of values, "
                         f"e.g. {axis} = [A, B]")
    raws = list(raws)
    if not raws:
        raise ValueError(f"grid axis {axis!r} has no values (e.g. --grid {axis}=A,B)")
    if axis == METHOD:
        from rt.deep.presets import get_preset, preset_argv

        values = []
        for raw in raws:
            name = str(raw).strip()
            get_preset(name)  # ValueError naming an unknown preset and the known ones
            try:
                preset_argv(name)
            except ValueError as e:
                raise ValueError(f"grid method={name!r}: the preset is not a valid rt deep "
                                 f"train config ({e})") from None
            values.append(name)
    else:
        values = [parse_value(axis, raw) for raw in raws]
    dup = [v for i, v in enumerate(values) if v in values[:i]]
    if dup:
        raise ValueError(f"grid axis {axis!r} holds {dup[0]!r} twice")
    return tuple(values)


def parse_grid(specs: Sequence[str]) -> dict[str, tuple[Any, ...]]:
    """``["gamma=0.95,0.97", "method=td3,rt"]`` -> ``{"gamma": (0.95, 0.97), ...}``.

    ``ValueError`` naming a malformed spec, an unknown axis, an axis given twice, a value that
    is not a valid value of the option, or an axis without values.
    """
    axes: dict[str, tuple[Any, ...]] = {}
    for spec in specs:
        if "=" not in spec:
            raise ValueError(f"grid {spec!r}: expected AXIS=VALUE[,VALUE...], e.g. "
                             "gamma=0.95,0.99")
        name, _, values = spec.partition("=")
        axis = _option_name(name, "grid axis", axis=True)
        if axis in axes:
            raise ValueError(f"grid axis {axis!r} is given twice")
        raws = [v for v in values.split(",") if v.strip()]
        axes[axis] = parse_seeds(values) if axis in ("seed", SOURCE_SEED) else \
            _axis_values(axis, raws)
    return axes


def parse_seeds(spec: str | int | Sequence[str | int]) -> tuple[int, ...]:
    """``"0-4"``, ``"0,1,2"``, ``"0-2,7"``, ``["0", "1"]`` or ``[0, 1]`` -> a tuple of seeds.

    ``ValueError`` naming ``seeds`` for an empty list, a value that is not a seed (a float,
    a bool, a table), a malformed or negative seed, a reversed range, a seed given twice, or
    more than :data:`MAX_SEEDS` seeds in all (checked before any range is expanded). Linear
    in the number of seeds.
    """
    if isinstance(spec, (str, int)) and not isinstance(spec, bool):
        items: list[Any] = [spec]
    elif isinstance(spec, (list, tuple)):
        items = list(spec)
    else:
        raise ValueError(f"seeds={spec!r}: expected seeds such as \"0-4\", \"0,1,2\" or "
                         "[0, 1, 2]")
    ranges: list[tuple[int, int]] = []
    total = 0
    for item in items:
        if isinstance(item, bool) or not isinstance(item, (int, str)):
            raise ValueError(f"seeds={spec!r}: {item!r} is not a seed (an integer >= 0 or a "
                             "range A-B)")
        parts = [str(item)] if isinstance(item, int) else \
            [p.strip() for p in item.split(",") if p.strip()]
        for part in parts:
            m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
            if not m:
                raise ValueError(f"seeds={spec!r}: {part!r} is neither a seed (>= 0) nor a "
                                 "range A-B")
            lo = int(m.group(1))
            hi = int(m.group(2)) if m.group(2) is not None else lo
            if hi < lo:
                raise ValueError(f"seeds={spec!r}: range {part!r} is reversed")
            total += hi - lo + 1
            if total > MAX_SEEDS:
                raise ValueError(f"seeds={spec!r}: more than {MAX_SEEDS} seeds")
            ranges.append((lo, hi))
    out = [s for lo, hi in ranges for s in range(lo, hi + 1)]
    if not out:
        raise ValueError(f"seeds={spec!r} is empty: give e.g. 0-4 or 0,1,2")
    seen: set[int] = set()
    for s in out:
        if s in seen:
            raise ValueError(f"seeds={spec!r} holds seed {s} twice")
        seen.add(s)
    return tuple(out)


def parse_train_args(tokens: Sequence[str]) -> dict[str, Any]:
    """The options that ``tokens`` (``rt deep train`` arguments) set explicitly, by flat
    name, parsed exactly as ``rt deep train`` parses them (no abbreviations).

    ``ValueError`` naming an unknown (or abbreviated) option or a bad value.
    """
    parser = _train_parser(given_only=True)
    tokens = list(tokens)
    try:
        ns, unknown = parser.parse_known_args(tokens)
    except argparse.ArgumentError as e:
        raise ValueError(f"train_args: rt deep train rejects it: {e}") from None
    if unknown:
        raise ValueError(f"train_args: rt deep train has no option {unknown[0]!r} "
                         f"(see rt deep train --help); arguments {shlex.join(tokens)!r}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in vars(ns).items()}


@functools.lru_cache(maxsize=2)
def _train_parser(given_only: bool = False) -> argparse.ArgumentParser:
    """``rt deep train``'s parser (no abbreviations); ``given_only``: an option not given is
    left out of the namespace."""
    parser = argparse.ArgumentParser(prog="rt deep train", exit_on_error=False,
                                     allow_abbrev=False, add_help=False)
    add_dataclass_args(parser, TrainConfig)
    if given_only:
        for action in parser._actions:
            action.default = argparse.SUPPRESS
    return parser


def _train_config(argv: Sequence[str]) -> TrainConfig:
    """``argv`` parsed as ``rt deep train`` parses it; ``ValueError`` if it rejects it."""
    parser = _train_parser()
    try:
        ns, unknown = parser.parse_known_args(list(argv))
    except argparse.ArgumentError as e:
        raise ValueError(f"train_args: rt deep train rejects it: {e}") from None
    if unknown:
        raise ValueError(f"train_args: rt deep train has no option {unknown[0]!r} "
                         f"(see rt deep train --help); arguments {shlex.join(argv)!r}")
    return from_namespace(TrainConfig, ns)


def option_argv(name: str, value: Any) -> list[str]:
    """The ``rt deep train`` arguments that set flat option ``name`` to ``value``."""
    flag = "--" + name.replace("_", "-")
    if isinstance(value, bool):
        return [flag if value else "--no-" + flag[2:]]
    if isinstance(value, (tuple, list)):
        return [flag, *map(_arg, value)]
    text = _arg(value)
    # glued: argparse reads "-1e-05" or "-inf" (not its pattern of a negative number) and a
    # string that starts with a dash as an option
    return [f"{flag}={text}"] if text.startswith("-") else [flag, text]


def _arg(v: Any) -> str:
    return repr(float(v)) if isinstance(v, float) else str(v)


# ------------------------------------------------------------------------- study files
def load_study_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML study file: ``{"description", "out", "seeds", "grid", "train"}`` (raw).

    ``ValueError`` naming the file for a missing file, invalid TOML or an unknown key.
    """
    from rt.config import read_toml

    data = read_toml(path, what="study")
    unknown = [k for k in data if k not in FILE_KEYS]
    if unknown:
        raise ValueError(f"study={str(path)!r}: unknown key {unknown[0]!r} (keys: "
                         f"{', '.join(FILE_KEYS)})")
    for key in ("grid", "train"):
        if not isinstance(data.get(key, {}), dict):
            raise ValueError(f"study={str(path)!r}: {key} must be a table ([{key}])")
    for key in ("description", "out"):
        if not isinstance(data.get(key, ""), str):
            raise ValueError(f"study={str(path)!r}: {key} must be a string")
    if any(ord(c) < 32 and c not in "\t\n" or ord(c) == 127 for c in data.get("out", "")):
        raise ValueError(f"study={str(path)!r}: out={data['out']!r} holds a control "
                         "character")
    return data


def make_study(*, study_file: str = "", grid: Sequence[str] = (), seeds: Sequence[str] = (),
               train_args: str = "", reward_from_study: str = ""
               ) -> tuple[Study, dict[str, Any]]:
    """The :class:`Study` of a study file and / or the command line (which wins).

    Parameters
    ----------
    study_file : a TOML study file (``""``: none).
    grid : ``AXIS=V1,V2`` specs (replace the file's axis of the same name).
    seeds : seed specs (``"0-4"``, ``"0,1"``; replace the file's seeds).
    train_args : ``rt deep train`` options for every run, one string (win over ``[train]``).
    reward_from_study : a study folder of finished r~ runs (wins over the file's
        ``reward_from_study``): the study trains fresh agents on their frozen r~; its
        ``reward_from`` axis names the source methods, an optional ``reward_from_seed`` axis
        the source seeds (see :func:`frozen_source`).

    Returns
    -------
    (study, data) : the study and the raw file contents (``{}`` without a file).

    Raises
    ------
    ValueError
        Naming the first bad axis, value, seed or option, or an empty grid.
    """
    data = load_study_file(study_file) if study_file else {}
    where = f"study={study_file!r}: " if study_file else ""
    axes: dict[str, tuple[Any, ...]] = {}
    file_seeds: Any = None
    for name, raws in data.get("grid", {}).items():
        axis = _option_name(name, f"{where}grid axis", axis=True)
        if axis in axes:
            raise ValueError(f"{where}grid axis {axis!r} is given twice")
        if isinstance(raws, (str, int, float, bool)) and axis != "seed":
            raws = [raws]
        try:
            axes[axis] = parse_seeds(raws) if axis in ("seed", SOURCE_SEED) else \
                _axis_values(axis, raws)
        except ValueError as e:
            raise ValueError(f"{where}{e}") from None
    if "seeds" in data:
        file_seeds = data["seeds"]
    if "seed" in axes:  # the seed axis is another way to write the seeds
        if file_seeds is not None:
            raise ValueError(f"{where}seeds and a seed axis of [grid]: give one")
        file_seeds = list(axes.pop("seed"))
    for axis, values in parse_grid(grid).items():  # the command line replaces an axis
        if axis == "seed":
            if seeds:
                raise ValueError("--seeds and --grid seed=...: give one")
            seeds = [",".join(map(str, values))]
            continue
        axes.pop(axis, None)
        axes[axis] = values
    source = reward_from_study or data.get("reward_from_study", "")
    if not isinstance(source, str):
        raise ValueError(f"{where}reward_from_study={source!r}, expected a folder name")
    _check_sources(axes, source, where)
    if not axes:
        raise ValueError("the grid is empty: give at least one axis, e.g. --grid "
                         "method=td3,rt or --grid gamma=0.95,0.99, or --study FILE")
    if seeds:
        seed_list = parse_seeds(seeds)
    elif file_seeds is not None:
        try:
            seed_list = parse_seeds(file_seeds)
        except ValueError as e:
            raise ValueError(f"{where}{e}") from None
    else:
        seed_list = (0,)
    fixed: dict[str, Any] = {}
    for name, raw in data.get("train", {}).items():
        flat = _option_name(name, f"{where}[train] option")
        fixed[flat] = parse_value(flat, raw, what=f"{where}[train]")
    tokens = shlex.split(train_args)
    given = parse_train_args(tokens)
    for flat in given:
        if flat in SWEEP_SET:
            raise ValueError(f"train_args contains {option_argv(flat, given[flat])[0]!r}: the "
                             f"sweep sets {flat} itself (use --seeds, --out)")
    if source and "reward_from" in {**fixed, **given}:
        raise ValueError(f"{where}reward_from_study={source!r} and a fixed reward_from: with "
                         "a source study, reward_from is an axis of its methods "
                         "([grid] reward_from = [\"rt\"])")
    study = Study(axes=axes, seeds=seed_list, train=fixed, train_args=tuple(tokens),
                  description=str(data.get("description", "")), reward_from_study=source)
    _check_overlap(study)
    return study, data


def _check_sources(axes: dict[str, tuple[Any, ...]], source: str, where: str) -> None:
    """The axes of a frozen-r~ study: with ``source``, a ``reward_from`` axis of method
    names; a ``reward_from_seed`` axis only with a source (``ValueError`` naming them)."""
    if SOURCE_SEED in axes and not source:
        raise ValueError(f"{where}grid axis {SOURCE_SEED!r} needs reward_from_study (the "
                         "study whose runs' r~ the fresh agents are paid)")
    if not source:
        return
    if not Path(source).is_dir():
        raise ValueError(f"{where}reward_from_study={source!r} is not a folder")
    if "reward_from" not in axes:
        raise ValueError(f"{where}reward_from_study={source!r} needs a reward_from axis: the "
                         "methods of its runs whose r~ is paid, e.g. reward_from = [\"rt\"]")
    from rt.deep.presets import PRESETS

    for v in axes["reward_from"]:
        if v not in PRESETS and v not in ("td3", "rt"):
            close = difflib.get_close_matches(str(v), list(PRESETS), n=3)
            extra = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ValueError(f"{where}reward_from={v!r} with reward_from_study: expected a "
                             f"method of {source}'s runs, one of {', '.join(PRESETS)}{extra}")


def _source_index(source: Path) -> list[tuple[Path, dict[str, Any]]]:
    """``(run folder, flat config)`` of every run folder of ``source`` (with a config)."""
    out = []
    for d in sorted(p for p in source.iterdir() if (p / runs.CONFIG).is_file()):
        out.append((d, flatten(TrainConfig.from_saved(run_files.read_config(d)))))
    return out


def frozen_source(index: list[tuple[Path, dict[str, Any]]], source: str, method: str,
                  env: str, gamma: float, seed: int) -> Path:
    """The run of a source study whose frozen r~ a fresh agent is paid.

    The one run of ``index`` (:func:`_source_index` of ``source``) of ``method``
    (:func:`rt.deep.presets.method_of` of its config), ``env``, ``gamma`` and ``seed``; it
    must have finished (``final.json``: its last r~ and best checkpoint are written).
    ``ValueError`` naming what was looked for when none or several match, or when it has not
    finished.
    """
    from rt.deep.presets import method_of

    found = [d for d, flat in index if flat["env"] == env and flat["gamma"] == gamma
             and flat["seed"] == seed and method_of(flat) == method]
    what = f"{method} run of env={env!r}, gamma={gamma!r}, seed={seed}"
    if not found:
        raise ValueError(f"reward_from_study={source!r} holds no {what}")
    if len(found) > 1:
        raise ValueError(f"reward_from_study={source!r} holds {len(found)} {what}s ("
                         f"{', '.join(d.name for d in found)}): one source per run is needed")
    if not (found[0] / runs.FINAL).exists():
        raise ValueError(f"the source run {found[0]} has not finished: finish its study "
                         "first (its r~ files are written at the end)")
    return found[0]


def _check_overlap(study: Study) -> None:
    """A fixed option that is also an axis is an error: one of the two would silently win.

    (A fixed option or an axis may override an option of a method preset, as options typed
    after ``rt deep train --preset NAME`` do; :func:`plan` names each such override and
    refuses two runs that would train the same config.)"""
    given = parse_train_args(study.train_args)
    for k in {**study.train, **given}:
        if k in study.axes:
            where = "train_args" if k in given else "[train]"
            raise ValueError(f"{where} sets {k}: the sweep sets {k} itself per run (its grid "
                             f"axis); remove it from {where}")


# ------------------------------------------------------------------------------- plan
def _status(run_dir: Path, cfg: TrainConfig) -> str:
    """``done`` / ``resume`` / ``new``; ``ValueError`` if the folder holds a run of another
    config (it names the folder and the differing options)."""
    if (run_dir / runs.CONFIG).exists():
        try:
            run_files.check_resumable(run_dir, cfg, ignore=RUN_ONLY)
        except ValueError as e:
            detail = str(e).split("config differs ", 1)[-1]
            what = "finished" if (run_dir / runs.FINAL).exists() else "started"
            raise ValueError(f"{run_dir} holds a {what} run with another config {detail}: "
                             "choose another --out, or remove the folder to run it "
                             "again") from None
    if (run_dir / runs.FINAL).exists():
        return "done"
    if (run_dir / runs.CHECKPOINT).exists():
        return "resume"
    if (run_dir / runs.PREVIOUS).exists():  # --overwrite would delete the way back
        raise ValueError(f"{run_dir} holds {runs.PREVIOUS} but no {runs.CHECKPOINT} (deleted "
                         f"after a 'damaged' error?): `mv {run_dir / runs.PREVIOUS} "
                         f"{run_dir / runs.CHECKPOINT}` to resume from it (one checkpoint "
                         "interval older), or delete it to train the run again from the "
                         "start")
    if (run_dir / runs.CARRIED).exists():  # starting it anew would throw the carried steps away
        raise ValueError(f"{run_dir} holds a checkpoint carried in parts ({runs.CARRIED}, "
                         "carry.checkpoint.part-*) and no checkpoint.pt: join it with `bash "
                         "studies/carry_unfinished.sh restore`, or delete the parts to train "
                         "the run again from the start")
    return "new"


def start_flags(run_dir: Path) -> list[str]:
    """What a run's ``rt deep train`` needs besides its config when it starts now:
    ``--resume`` after a checkpoint, ``--overwrite`` if it stopped before its first
    checkpoint (its files hold nothing to continue), else nothing."""
    if (run_dir / runs.CHECKPOINT).exists():
        return ["--resume"]
    if runs.existing_run_files(run_dir):
        return ["--overwrite"]
    return []


def _check_env(env: str) -> None:
    from rt.deep.evaluate import check_env

    check_env(env)


def plan(study: Study, out: str | Path) -> list[PlannedRun]:
    """The study's runs in grid order (axes in order, the last fastest, then the seeds).

    Every run's arguments are parsed as ``rt deep train`` parses them and must give a config
    that holds the run's grid values (an option of ``train_args`` that reached a grid option
    some other way would silently merge two cells); no two runs may train the same config.

    Parameters
    ----------
    study : the grid, seeds and fixed options.
    out : the study folder (its run folders are ``out / PlannedRun.name``).

    Returns
    -------
    list of PlannedRun : with status ``new`` / ``resume`` / ``done`` read from the folders.

    Raises
    ------
    ValueError
        Nothing written: a bad option or value, an unknown env, two runs of one config, a
        folder holding a run of another config, or a stored ``study.json`` whose run of the
        same folder has other grid values or fixed options (each names the run folder).
    """
    import itertools

    from rt.deep.presets import get_preset, method_of, preset_argv

    out = Path(out)
    axes = list(study.axes)
    fixed = study.fixed
    fixed_argv: list[str] = []
    for k, v in study.train.items():
        fixed_argv += option_argv(k, v)
    n_runs = math.prod(len(study.axes[a]) for a in axes) * len(study.seeds)
    if n_runs > MAX_RUNS:
        sizes = " x ".join(f"{len(study.axes[a])} {a}" for a in axes)
        raise ValueError(f"the grid has {n_runs} runs ({sizes} x {len(study.seeds)} seeds): "
                         f"more than {MAX_RUNS}; split it into several studies")
    cells = []
    source = study.reward_from_study
    index = _source_index(Path(source)) if source else []
    default = flatten(TrainConfig())
    for combo in itertools.product(*(study.axes[a] for a in axes)):
        values = dict(zip(axes, combo, strict=True))
        for seed in study.seeds:
            preset = get_preset(values[METHOD]) if METHOD in values else {}
            argv = preset_argv(values[METHOD]) if METHOD in values else []
            want = dict(preset)
            for axis, v in values.items():
                if axis not in (METHOD, SOURCE_SEED):
                    want[axis] = v
            if source:  # the frozen r~ of the source study's run of this env, gamma, seed
                at = {**default, **want, **fixed}
                want["reward_from"] = str(frozen_source(
                    index, source, values["reward_from"], at["env"], at["gamma"],
                    values.get(SOURCE_SEED, seed)))
            for axis in values:
                if axis not in (METHOD, SOURCE_SEED):
                    argv += option_argv(axis, want[axis])
            want.update(fixed)
            want["seed"] = seed
            argv += ["--seed", str(seed), *fixed_argv, "--no-progress"]
            overrides = {k: (preset[k], want[k]) for k in preset if want[k] != preset[k]}
            cells.append((values, seed, want, argv, overrides))
    # names: from the parsed configs (gamma and method also when they are not axes)
    parsed = []
    for values, seed, want, argv, overrides in cells:
        tc = _train_config([*argv, *study.train_args])  # (train_args hold no --run-dir)
        got = flatten(tc)
        want = {**want, "progress": False}
        bad = {k: (got[k], v) for k, v in want.items() if got[k] != v}
        if bad:
            detail = ", ".join(f"{k}={a!r} instead of {b!r}" for k, (a, b) in bad.items())
            raise ValueError(f"train_args overrides the grid ({detail}): remove it from "
                             "train_args")
        method = values.get(METHOD) or method_of(got)
        name = runs.run_name(method, tc.gamma, seed, values)
        parsed.append((name, values, seed, tc, got, argv, method, overrides))
    names = runs.unique_names([(p[0], p[1], p[2]) for p in parsed])
    stored = _stored_runs(out)
    checked_envs: set[str] = set()
    configs: dict[str, str] = {}
    result = []
    for name, (_, values, seed, tc, got, argv, method, overrides) in zip(names, parsed,
                                                                          strict=True):
        run_dir = out / name
        argv = [*argv, "--run-dir", str(run_dir), *study.train_args]
        tc = dataclasses.replace(tc, run=dataclasses.replace(tc.run, run_dir=str(run_dir)))
        key = json.dumps({k: runs.name_value(v) for k, v in got.items() if k not in RUN_ONLY},
                         sort_keys=True)
        if key in configs:
            raise ValueError(f"runs {configs[key]} and {name} would train the same config: an "
                             "option of train_args / [train] (or an axis) overrides what tells "
                             "their methods apart; remove it")
        configs[key] = name
        if tc.env not in checked_envs:
            _check_env(tc.env)
            checked_envs.add(tc.env)
        _check_stored(stored, name, run_dir, method, values, seed, fixed)
        status = _status(run_dir, tc)
        if status != "done":
            argv += start_flags(run_dir)
        result.append(PlannedRun(name, run_dir, tc, status, tuple(argv), method=method, seed=seed,
                          values=dict(values), overrides=overrides, fixed=dict(fixed)))
    return result


def _jsonable(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_finite_num(v: Any) -> bool:
    """A JSON number that is a finite float (not an integer past a float's range)."""
    try:
        return _is_num(v) and math.isfinite(float(v))
    except OverflowError:
        return False


def _check_study_entry(entry: Any, where: str) -> dict[str, Any]:
    """One study of a ``study.json``, its types checked (``ValueError`` naming the key)."""
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected an object, got {type(entry).__name__}")
    for key, tp, what in (("runs", list, "a list"), ("fixed", dict, "an object"),
                          ("axes", dict, "an object"), ("seeds", list, "a list"),
                          ("description", str, "a string"), ("command", str, "a string")):
        if key in entry and not isinstance(entry[key], tp):
            raise ValueError(f"{where}: {key!r} is {entry[key]!r}, expected {what}")
    if "runs" not in entry:
        raise ValueError(f"{where}: no 'runs' list")
    for i, r in enumerate(entry["runs"]):
        at = f"{where}: runs[{i}]"
        if not isinstance(r, dict):
            raise ValueError(f"{at} is {r!r}, expected an object")
        for key in ("name", "run_dir", "method"):
            if not isinstance(r.get(key), str) or not r[key]:
                raise ValueError(f"{at}: {key!r} is {r.get(key)!r}, expected a string")
        if Path(r["run_dir"]).is_absolute() or ".." in Path(r["run_dir"]).parts:
            raise ValueError(f"{at}: run_dir={r['run_dir']!r} must be a folder inside the "
                             "study folder")
        if not _is_finite_num(r.get("gamma")):
            raise ValueError(f"{at}: 'gamma' is {r.get('gamma')!r}, expected a number")
        if not isinstance(r.get("seed"), int) or isinstance(r["seed"], bool) or r["seed"] < 0:
            raise ValueError(f"{at}: 'seed' is {r.get('seed')!r}, expected an integer >= 0")
        for key in ("values", "overrides"):
            if not isinstance(r.get(key, {}), dict):
                raise ValueError(f"{at}: {key!r} is {r[key]!r}, expected an object")
        if not isinstance(r.get("env", ""), str):
            raise ValueError(f"{at}: 'env' is {r['env']!r}, expected a string")
        _check_option_types(r.get("values", {}), f"{at}: values")
    for i, seed in enumerate(entry.get("seeds", [])):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"{where}: seeds[{i}] is {seed!r}, expected an integer >= 0")
    for axis, values in entry.get("axes", {}).items():
        if not isinstance(values, list):
            raise ValueError(f"{where}: axes[{axis!r}] is {values!r}, expected a list")
        for i, v in enumerate(values):
            _check_option_types({axis: v}, f"{where}: axes", index=i)
    _check_option_types(entry.get("fixed", {}), f"{where}: fixed")
    return entry


def _check_option_types(values: dict[str, Any], where: str, index: int | None = None
                        ) -> None:
    """Each value of ``values`` (option or axis name -> value, from a ``study.json``) must
    have the JSON type of its option (``method``: a string; names this rt does not know are
    not checked): ``ValueError`` naming it (a damaged record would otherwise be carried on
    by the next sweep, or label the report's runs)."""
    def ok(tp: type, v: Any) -> bool:
        if tp is bool:
            return isinstance(v, bool)
        if tp is int:
            return isinstance(v, int) and not isinstance(v, bool)
        if tp is float:
            return _is_finite_num(v)
        return isinstance(v, str)

    for name, v in values.items():
        leaf = _leaves().get(name)
        if name == METHOD:
            good = isinstance(v, str)
        elif leaf is None:
            continue
        elif leaf.is_seq:
            good = isinstance(v, list) and all(ok(leaf.type, x) for x in v)
        else:
            good = ok(leaf.type, v)
        if not good:
            at = f"[{name!r}][{index}]" if index is not None else f"[{name!r}]"
            words = {bool: "true or false", int: "an integer", float: "a number"}
            want = "a string" if name == METHOD else words.get(leaf.type, "a string")
            if leaf is not None and leaf.is_seq:
                want = f"a list, each {want}"
            raise ValueError(f"{where}{at} is {json.dumps(v)[:80]}, expected {want}")


def read_study_json(path: str | Path) -> list[dict[str, Any]]:
    """The studies recorded in a ``study.json`` (see :func:`study_json`), types checked.

    Version 1 holds one study (the payload itself); version 2 holds several
    (``{"version": 2, "studies": [payload, ...]}``), one per set of fixed options that
    was swept into the same folder. ``ValueError`` naming the file and the bad key for
    anything else (``[]``, ``null``, a run without a name, a gamma that is not a number...).
    """
    path = Path(path)
    data = run_files.read_json(path)  # RunFolderError (a ValueError) for a file that is not JSON
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object (a study), got "
                         f"{type(data).__name__} {str(data)[:60]}")
    version = data.get("version", 1)
    if version == 1:
        return [_check_study_entry(data, str(path))]
    if version != 2:
        raise ValueError(f"{path}: version {version!r}, this rt reads versions 1 and 2")
    if not isinstance(data.get("studies"), list) or not data["studies"]:
        raise ValueError(f"{path}: 'studies' is {data.get('studies')!r}, expected a "
                         "non-empty list")
    return [_check_study_entry(e, f"{path}: studies[{i}]")
            for i, e in enumerate(data["studies"])]


def _stored_runs(out: Path) -> dict[str, Any]:
    """Run name -> ``(its entry, the fixed options of its study)`` of ``out/study.json``."""
    path = out / STUDY_FILE
    if not path.exists():
        return {}
    return {r["name"]: (r, entry.get("fixed", {}))
            for entry in read_study_json(path) for r in entry["runs"]}


def _check_stored(stored: dict[str, Any], name: str, run_dir: Path, method: str,
                  values: dict[str, Any], seed: int, fixed: dict[str, Any]) -> None:
    """A run folder that exists and that the stored ``study.json`` lists must have the same
    grid values and fixed options now (else the sweep would mix two studies in one folder)."""
    if name not in stored or not runs.existing_run_files(run_dir):
        return
    old, old_fixed = stored[name]
    now = {"method": method, "seed": seed, **{f"grid {k}": _jsonable(v)
                                              for k, v in values.items()}}
    before = {"method": old.get("method"), "seed": old.get("seed"),
              **{f"grid {k}": v for k, v in old.get("values", {}).items()}}
    new_fixed = {k: _jsonable(v) for k, v in fixed.items()}
    default = {k: _jsonable(v) for k, v in flatten(TrainConfig()).items()}
    for k in sorted(set(old_fixed) | set(new_fixed)):  # an option not set is its default
        before[f"fixed {k}"] = old_fixed.get(k, default.get(k, "(not set)"))
        now[f"fixed {k}"] = new_fixed.get(k, default.get(k, "(not set)"))
    diff = [k for k in now if before.get(k) != now[k]]
    diff += [k for k in before if k not in now]
    if diff:
        detail = ", ".join(f"{k}: stored {before.get(k, '(none)')!r} vs now "
                           f"{now.get(k, '(none)')!r}" for k in diff)
        raise ValueError(f"{run_dir} belongs to the study in {run_dir.parent / STUDY_FILE} "
                         f"with other options ({detail}): run the stored study's command "
                         "again, choose another --out, or remove the folder")


def study_json(study: Study, planned: list[PlannedRun], out: str | Path, command: str) -> dict:
    """The ``study.json`` payload (version 1), the contract with ``rt deep report``::

        {"version": 1, "env": str (or [str, ...] when env is an axis),
         "description": str, "axes": {axis: [values]}, "seeds": [int],
         "fixed": {flat option: value},
         "runs": [{"name", "run_dir" (relative to the study folder), "method", "env",
                   "gamma", "seed", "values": {axis: value},
                   "overrides": {option of the method preset replaced: value}}],
         "command": "rt deep sweep ..."}
    """
    out = Path(out)
    envs = list(dict.fromkeys(r.config.env for r in planned))
    return {
        "version": 1,
        "env": envs[0] if len(envs) == 1 else envs,
        "description": study.description,
        "axes": {k: [_jsonable(v) for v in vs] for k, vs in study.axes.items()},
        "seeds": list(study.seeds),
        "fixed": {k: _jsonable(v) for k, v in study.fixed.items()},
        **({"reward_from_study": study.reward_from_study} if study.reward_from_study else {}),
        "runs": [{"name": r.name, "run_dir": str(r.run_dir.relative_to(out)),
                  "method": r.method, "env": r.config.env, "gamma": r.gamma, "seed": r.seed,
                  "values": {k: _jsonable(v) for k, v in r.values.items()},
                  "overrides": {k: _jsonable(v[1]) for k, v in r.overrides.items()}}
                 for r in planned],
        "command": command,
    }


def write_study(study: Study, planned: list[PlannedRun], out: str | Path, command: str) -> Path:
    """Write ``<out>/study.json`` atomically (see :func:`study_json`); every study swept
    into ``out`` stays recorded.

    A study run part by part (``--grid gamma=0.5``, then ``--grid gamma=0.3``) with the same
    fixed options is one study: the stored one's runs that this plan does not list stay
    listed (after this plan's), and the axes and seeds are the union of both. A study with
    other fixed options is another study: it is added beside the stored ones (version 2,
    ``{"version": 2, "studies": [...]}``), so that ``rt deep report <out>`` shows the runs of
    all of them. A run this plan lists is dropped from the other studies' lists (the folder
    is this study's now; :func:`plan` has refused the folder if it held another study's run)
    unless another sweep holds the folder (it is training that study's run there, which has
    written nothing yet): then the run stays the other study's and this one's list leaves it
    out (its sweep skips it, see :func:`_claim`).

    Two sweeps of one folder update it in turn (a lock on ``<out>/.study.lock``), so that
    neither loses the other's study.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _study_lock(out):
        return _write_study(study, planned, out, command)


@contextlib.contextmanager
def _study_lock(out: Path):
    """Hold ``out/.study.lock`` (blocking: the other sweep's update takes milliseconds)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with (out / STUDY_LOCK).open("a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield  # closing the file releases the lock


def _held_by_a_sweep(run_dir: Path) -> bool:
    """Whether a sweep holds ``run_dir``'s :data:`SWEEP_LOCK` (it is training the run)."""
    if not (run_dir / SWEEP_LOCK).exists():
        return False
    try:
        runs.RunLock(run_dir, SWEEP_LOCK).acquire().release()
    except runs.RunFolderError:
        return True
    return False


def _write_study(study: Study, planned: list[PlannedRun], out: Path, command: str) -> Path:
    payload = study_json(study, planned, out, command)
    path = out / STUDY_FILE
    studies = read_study_json(path) if path.exists() else []
    names = {r["name"] for r in payload["runs"]}
    merged = False
    kept_studies: list[dict[str, Any]] = []
    for old in studies:
        old = {k: v for k, v in old.items() if k != "version"}
        if not merged and old.get("fixed", {}) == payload["fixed"]:
            merged = True
            payload["runs"] += [r for r in old["runs"] if r["name"] not in names]
            for axis, values in old.get("axes", {}).items():
                now = payload["axes"].setdefault(axis, [])
                now += [v for v in values if v not in now]
            payload["seeds"] = sorted({*payload["seeds"], *old.get("seeds", [])})
            envs = list(dict.fromkeys(r.get("env", "") for r in payload["runs"]))
            payload["env"] = envs[0] if len(envs) == 1 else envs
            kept_studies.append(payload)
            continue
        held = {r["name"] for r in old["runs"]
                if r["name"] in names and _held_by_a_sweep(out / r["run_dir"])}
        old["runs"] = [r for r in old["runs"] if r["name"] not in names or r["name"] in held]
        payload["runs"][:] = [r for r in payload["runs"] if r["name"] not in held]
        if old["runs"]:
            kept_studies.append(old)
    if not merged and payload["runs"]:
        kept_studies.append(payload)
    if len(kept_studies) == 1:
        return run_files.write_json(path, kept_studies[0])  # version 1: one study
    for entry in kept_studies:
        entry.pop("version", None)
    return run_files.write_json(path, {"version": 2, "studies": kept_studies})


# ---------------------------------------------------------------------------- engines
def _claim(r: PlannedRun, bar, skipped: list[str]) -> runs.RunLock | None:
    """The lock of run ``r`` for this sweep, or None (said, counted on ``bar`` and added to
    ``skipped``) when another process is training it, or when, since the plan, another
    sweep took it over (:func:`_taken`); None too (said and counted, not skipped) when
    another sweep of this study finished it meanwhile."""
    lock = _lock(r.run_dir)
    why = "another process is training it (its lock is held)" if lock is None else _taken(r)
    if lock is not None and not why and (r.run_dir / runs.FINAL).exists():
        lock.release()
        print(f"done   {r.name}: finished by another sweep meanwhile", flush=True)
        bar.update(1)
        return None
    if why:
        if lock is not None:
            lock.release()
        again = "; run the sweep again when it has stopped" if lock is None else ""
        print(f"skip   {r.name}: {why}{again}")
        bar.update(1)
        skipped.append(r.name)
        return None
    return lock


def _taken(r: PlannedRun) -> str:
    """Why this sweep must not train ``r`` although it holds its lock now ("" if it may):
    since the plan, the folder got a run of another config, or ``study.json`` lists the
    run under another study (with other fixed options: a sweep of that study took the
    folder over)."""
    out = r.run_dir.parent
    try:
        _status(r.run_dir, r.config)
        entry = _stored_runs(out).get(r.name)
    except ValueError as e:
        return str(e)
    if entry is None:
        return ""
    default = {k: _jsonable(v) for k, v in flatten(TrainConfig()).items()}
    mine = {k: _jsonable(v) for k, v in r.fixed.items()}
    theirs = entry[1]
    differ = sorted(k for k in {*theirs, *mine}
                    if theirs.get(k, default.get(k)) != mine.get(k, default.get(k)))
    if not differ:
        return ""
    detail = ", ".join(f"{k}: {theirs.get(k, default.get(k))!r} there vs "
                       f"{mine.get(k, default.get(k))!r} here" for k in differ)
    return (f"{out / STUDY_FILE} lists it under another study (fixed {detail}), whose sweep "
            "took the folder over")


def _lock(run_dir: Path) -> runs.RunLock | None:
    """The sweep's lock ``run_dir/.sweep.lock`` while it trains the run (None if another
    sweep holds it, or if a trainer -- an orphan of a killed sweep, say -- holds the run's
    own lock :class:`rt.deep.runs.RunLock`)."""
    try:
        runs.RunLock(run_dir).acquire().release()  # is a trainer already in there?
        return runs.RunLock(run_dir, SWEEP_LOCK).acquire()
    except runs.RunFolderError:
        return None


def _die_with_parent(parent: int | None = None) -> None:
    """``preexec_fn`` of a training child: SIGTERM it when its parent dies (Linux
    ``PR_SET_PDEATHSIG``; a SIGTERM-ed run checkpoints and exits), so that a ``kill -9`` of
    the sweep (or of a Ray worker) leaves no orphans training on. A parent that died between
    the ``fork`` and the ``prctl`` sends no signal: the child then sees another parent pid
    than ``parent`` and exits before it starts training. Elsewhere: nothing."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if parent is not None and os.getppid() != parent:
        os._exit(1)


def _start(argv: Sequence[str], log_path: Path) -> subprocess.Popen:
    """``rt deep train argv`` as a child (dies with this process), output appended to
    ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "rt.cli", "deep", "train", *argv]
    with log_path.open("a") as log:
        log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(cmd)}\n")
        log.flush()
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                preexec_fn=functools.partial(_die_with_parent, os.getpid()))


def final_line(run_dir: Path) -> str:
    """``last ..., best ...`` of a finished run, or why there is none."""
    try:
        final = run_files.read_json(run_dir / runs.FINAL)
        return f"last {final['last']['mean']:.1f}, best {final['best']['mean']:.1f}"
    except (OSError, KeyError, ValueError, TypeError):
        return f"stopped before the end (no {runs.FINAL}; run the sweep again to continue)"


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


@contextlib.contextmanager
def _sigterm_as_interrupt():
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if main_thread else None
    try:
        yield
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _progress(total: int, initial: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="run", dynamic_ncols=True,
                disable=not sys.stderr.isatty())


def _report(name: str, rc: int, wall: float, run_dir: Path, log: Path,
            failed: list[str]) -> None:
    if rc == 0:
        print(f"done   {name} in {wall:.0f} s: {final_line(run_dir)}", flush=True)
    else:
        failed.append(name)
        print(f"FAILED {name} (exit {rc}): see {log}", flush=True)


def _without(argv: Sequence[str], *flags: str) -> tuple[str, ...]:
    """``argv`` without the given options and their values (``--seed 3``)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in flags:
            skip = True
            continue
        out.append(a)
    return tuple(out)


def seed_groups(todo: Sequence[PlannedRun], stack: bool) -> list[list[PlannedRun]]:
    """The runs to train, in groups of one process each: one run per group, or with
    ``stack`` the runs that differ only in their seed (same options, same start flags,
    folders ``<name>-s<seed>`` side by side), in plan order, for ``rt deep train --seeds``
    (:mod:`rt.deep.multiseed`)."""
    if not stack:
        return [[r] for r in todo]
    groups: dict[Any, list[PlannedRun]] = {}
    for r in todo:
        suffix = f"-s{r.seed}"
        if not r.name.endswith(suffix):  # a name made unique otherwise: alone
            groups[("alone", r.name)] = [r]
            continue
        key = (_without(r.base_argv, "--seed", "--run-dir"), tuple(start_flags(r.run_dir)),
               r.run_dir.parent, r.name[:-len(suffix)])
        groups.setdefault(key, []).append(r)
    return list(groups.values())


def _group_argv(group: Sequence[PlannedRun]) -> list[str]:
    """``rt deep train``'s arguments for a group of :func:`seed_groups`."""
    r = group[0]
    if len(group) == 1:
        return [*r.base_argv, *start_flags(r.run_dir)]
    stem = r.name[:-len(f"-s{r.seed}")]
    pattern = str(r.run_dir.parent / f"{stem}-s{{seed}}")
    return [*_without(r.base_argv, "--seed", "--run-dir"), "--seeds",
            ",".join(str(g.seed) for g in group), "--run-dir", pattern,
            *start_flags(r.run_dir)]


def _group_name(group: Sequence[PlannedRun]) -> str:
    r = group[0]
    if len(group) == 1:
        return r.name
    return f"{r.name[:-len(f'-s{r.seed}')]}-s{','.join(str(g.seed) for g in group)}"


def run_local(planned: list[PlannedRun], out: Path, jobs: int, *, stack_seeds: bool = False
              ) -> tuple[list[str], bool, list[str]]:
    """Train the runs that are not done, ``jobs`` child processes at a time.

    Parameters
    ----------
    planned : the runs of :func:`plan`.
    out : the study folder (logs in ``out/logs``).
    jobs : trainings (processes) at a time.
    stack_seeds : train the seeds of each cell in one process, their networks stacked
        (``rt deep train --seeds``, :mod:`rt.deep.multiseed`; :func:`seed_groups`).

    Returns
    -------
    (failed, interrupted, skipped) : names of the runs that failed; whether Ctrl-C /
        SIGTERM stopped the sweep (it passed SIGTERM on to the running trainings, which
        checkpoint and exit); names of the runs skipped because another process held them.
    """
    todo = [r for r in planned if r.status != "done"]
    failed: list[str] = []
    skipped: list[str] = []
    running: dict[str, tuple[subprocess.Popen, list[runs.RunLock], float, list[PlannedRun]]] = {}
    queue = seed_groups(todo, stack_seeds)
    bar = _progress(len(planned), len(planned) - len(todo))
    with _sigterm_as_interrupt():
        try:
            while queue or running:
                while queue and len(running) < jobs:
                    group = queue.pop(0)
                    claimed = [(r, _claim(r, bar, skipped)) for r in group]
                    group = [r for r, lock in claimed if lock is not None]
                    locks = [lock for _, lock in claimed if lock is not None]
                    if not group:
                        continue
                    name = _group_name(group)
                    proc = _start(_group_argv(group), out / "logs" / f"{name}.log")
                    running[name] = (proc, locks, time.perf_counter(), group)
                    print(f"start  {name} ({', '.join(dict.fromkeys(r.status for r in group))}"
                          f"{f'; {len(group)} seeds in one process' if len(group) > 1 else ''})",
                          flush=True)
                time.sleep(0.2)
                for name, (proc, locks, t0, group) in list(running.items()):
                    if proc.poll() is None:
                        continue
                    for lock in locks:
                        lock.release()
                    del running[name]
                    bar.update(len(group))
                    for r in group:
                        _report(r.name, proc.returncode, time.perf_counter() - t0, r.run_dir,
                                out / "logs" / f"{name}.log", failed)
        except KeyboardInterrupt:
            for proc, *_ in running.values():
                proc.send_signal(signal.SIGTERM)  # each run checkpoints, then exits
            for proc, locks, *_ in running.values():
                proc.wait()
                for lock in locks:
                    lock.release()
            return failed, True, skipped
        finally:
            bar.close()
    return failed, False, skipped


# ------------------------------------------------------------------------------- ray
def check_ray_address(address: str, timeout: float = 3.0) -> None:
    """``ValueError`` naming ``address`` if nothing answers there within ``timeout`` s
    (``HOST:PORT``, or ``ray://HOST:PORT`` for Ray Client; ``auto`` is left to Ray)."""
    import socket

    if address in ("", "auto"):
        return
    text = address
    default_port = 6379
    if text.startswith("ray://"):
        text, default_port = text[len("ray://"):], 10001
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = text, str(default_port)
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"ray_address={address!r}: expected HOST:PORT, e.g. "
                         "10.0.0.1:6379") from None
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=timeout):
            pass
    except OSError as e:
        raise ValueError(f"ray_address={address!r} does not answer ({e.strerror or e}): start "
                         "the head with `ray start --head --port=6379` (see docs/cluster.md), "
                         "or leave --ray-address out for a local Ray instance") from None


def _ray_task(base_argv: list[str], run_dir: str, log: str, lock_wait: float = 120.0
              ) -> tuple[str, int]:
    """One run on a Ray worker: ``rt deep train`` as a child (``--resume`` after a
    checkpoint, so a retried task continues a preempted run). Returns (status, exit code):
    ``done`` (finished before), ``busy`` (another trainer held the run's lock for
    ``lock_wait`` s) or ``ran``."""
    with contextlib.suppress(ValueError):  # (not the main thread: nothing to do)
        # ray.cancel raises KeyboardInterrupt through SIGINT's handler: restore it where the
        # worker inherited SIGINT ignored (a sweep started in the background by a script)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    path = Path(run_dir)
    if (path / runs.FINAL).exists():
        return "done", 0
    deadline = time.monotonic() + lock_wait
    while True:  # a preempted attempt's child may still be writing its checkpoint
        try:
            runs.RunLock(path).acquire().release()
            break
        except runs.RunFolderError:
            if time.monotonic() > deadline:
                return "busy", 0
            time.sleep(0.5)
    if (path / runs.FINAL).exists():
        return "done", 0
    proc = _start([*base_argv, *start_flags(path)], Path(log))
    try:
        while proc.poll() is None:  # (not proc.wait(): ray.cancel's KeyboardInterrupt is
            time.sleep(0.2)          # raised only while Python bytecode runs)
        return "ran", proc.returncode
    except KeyboardInterrupt:  # ray.cancel: the training checkpoints, then stops
        proc.send_signal(signal.SIGTERM)
        while proc.poll() is None:
            with contextlib.suppress(KeyboardInterrupt):
                time.sleep(0.2)
        raise


def ray_connect(address: str = "", num_cpus: int | None = None) -> bool:
    """Connect to Ray (``address``: a cluster's head; ``""``: start a local instance of
    ``num_cpus`` CPUs) unless this process is connected already; returns whether it
    connected now. ``ValueError`` naming the address when ``ray.init`` fails (``rt deep
    sweep`` calls it before it writes anything)."""
    import ray

    if ray.is_initialized():
        return False
    try:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ValueError(f"ray_address={address!r}: ray.init failed ({e})") from None
    return True


def run_ray(planned: list[PlannedRun], out: Path, *, address: str = "", max_retries: int = 3,
            num_cpus: int | None = None, num_gpus: float = 0.0
            ) -> tuple[list[str], bool, list[str]]:
    """Train the runs that are not done as Ray tasks (see :func:`_ray_task`).

    Parameters
    ----------
    planned : the runs of :func:`plan`; their folders must be on storage every worker reads
        and writes at the same (absolute) path.
    out : the study folder (logs in ``out/logs``).
    address : the cluster's head (``HOST:6379``); ``""``: a local instance of ``num_cpus``
        CPUs (an instance this process already started is used as it is).
    max_retries : retries of a task whose worker died (the retry resumes the run).
    num_cpus, num_gpus : CPUs of a local instance; GPUs reserved per run.

    Returns
    -------
    (failed, interrupted, skipped) : as :func:`run_local` (Ctrl-C / SIGTERM cancel the
        tasks, whose trainings checkpoint and exit).
    """
    import ray

    todo = [r for r in planned if r.status != "done"]
    started = ray_connect(address, num_cpus)
    skipped: list[str] = []
    task = ray.remote(num_cpus=1, num_gpus=num_gpus, max_retries=max_retries)(_ray_task)
    failed: list[str] = []
    bar = _progress(len(planned), len(planned) - len(todo))
    pending: dict[Any, tuple[PlannedRun, runs.RunLock, float]] = {}
    try:
        with _sigterm_as_interrupt():
            try:
                for r in todo:
                    lock = _claim(r, bar, skipped)
                    if lock is None:
                        continue
                    ref = task.remote(list(r.base_argv), str(r.run_dir),
                                      str(out / "logs" / f"{r.name}.log"))
                    pending[ref] = (r, lock, time.perf_counter())
                    print(f"submit {r.name} ({r.status})", flush=True)
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                    for ref in ready:
                        r, lock, t0 = pending.pop(ref)
                        lock.release()
                        bar.update(1)
                        try:
                            status, rc = ray.get(ref)
                        except Exception as e:  # noqa: BLE001 - a task that failed for good
                            print(f"FAILED {r.name}: {type(e).__name__}: "
                                  f"{str(e).strip().splitlines()[-1][:300]}", flush=True)
                            failed.append(r.name)
                            continue
                        if status == "busy":
                            print(f"skip   {r.name}: another process is training it (its lock "
                                  "is held); run the sweep again when it has stopped")
                            skipped.append(r.name)
                            continue
                        _report(r.name, rc, time.perf_counter() - t0, r.run_dir,
                                out / "logs" / f"{r.name}.log", failed)
            except KeyboardInterrupt:
                for ref in pending:
                    ray.cancel(ref)  # the task SIGTERMs its training: it checkpoints
                with contextlib.suppress(Exception):
                    ray.wait(list(pending), num_returns=len(pending), timeout=120)
                for _r, lock, _t0 in pending.values():
                    lock.release()
                return failed, True, skipped
    finally:
        bar.close()
        if started:
            ray.shutdown()
    return failed, False, skipped
