"""Study specifications: grids of ``rt deep train`` options x seeds (``rt deep sweep``).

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

:func:`make_study` reads both into a :class:`Study`; every value is typed and checked by the
same parser as ``rt deep train`` (:func:`parse_value`, :func:`parse_grid`,
:func:`parse_seeds`, :func:`parse_train_args`), and :func:`option_argv` writes a value back
as ``rt deep train`` arguments. :mod:`rt.deep.planning` turns a study into its runs and
``study.json``; :mod:`rt.deep.engines` trains them.
"""

from __future__ import annotations

import argparse
import difflib
import functools
import re
import shlex
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rt.config import Leaf, add_dataclass_args, from_namespace, leaves
from rt.deep.config import RUN_ONLY, TrainConfig

__all__ = ["METHOD", "Study", "load_study_file", "make_study", "option_argv", "parse_grid",
           "parse_seeds", "parse_train_args", "parse_value"]

#: The axis of method presets (:func:`rt.deep.presets.get_preset`).
METHOD = "method"
#: Options the sweep sets per run itself: never an axis nor a fixed option.
SWEEP_SET = ("seed", *RUN_ONLY)
#: Keys of a TOML study file.
FILE_KEYS = ("description", "out", "seeds", "grid", "train", "reward_from_study")
#: The axis of a frozen-r~ study's source seeds (with ``reward_from_study``): not an option
#: of ``rt deep train``; by default a run's source has the run's own seed.
SOURCE_SEED = "reward_from_seed"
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
    #: holds method names of that study, resolved per run
    #: (:func:`rt.deep.planning.frozen_source`)
    reward_from_study: str = ""

    @property
    def fixed(self) -> dict[str, Any]:
        """The fixed options of every run: ``train``, then those of ``train_args``."""
        return {**self.train, **parse_train_args(self.train_args)}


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
        the source seeds (see :func:`rt.deep.planning.frozen_source`).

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
    axes, file_seeds = _file_axes(data, where)
    seeds = _command_line_axes(axes, grid, seeds)
    source = reward_from_study or data.get("reward_from_study", "")
    if not isinstance(source, str):
        raise ValueError(f"{where}reward_from_study={source!r}, expected a folder name")
    _check_sources(axes, source, where)
    if not axes:
        raise ValueError("the grid is empty: give at least one axis, e.g. --grid "
                         "method=td3,rt or --grid gamma=0.95,0.99, or --study FILE")
    seed_list = _study_seeds(seeds, file_seeds, where)
    fixed, tokens = _fixed_options(data, train_args, source, where)
    study = Study(axes=axes, seeds=seed_list, train=fixed, train_args=tuple(tokens),
                  description=str(data.get("description", "")), reward_from_study=source)
    _check_overlap(study)
    return study, data


def _file_axes(data: dict[str, Any], where: str) -> tuple[dict[str, tuple[Any, ...]], Any]:
    """The axes of a study file's ``[grid]`` (without a ``seed`` axis) and the file's raw
    seeds: its ``seeds``, or its ``seed`` axis (another way to write them; both: an error),
    or None. ``ValueError`` (prefixed with ``where``) naming a bad axis or value."""
    axes: dict[str, tuple[Any, ...]] = {}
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
    file_seeds: Any = None
    if "seeds" in data:
        file_seeds = data["seeds"]
    if "seed" in axes:  # the seed axis is another way to write the seeds
        if file_seeds is not None:
            raise ValueError(f"{where}seeds and a seed axis of [grid]: give one")
        file_seeds = list(axes.pop("seed"))
    return axes, file_seeds


def _command_line_axes(axes: dict[str, tuple[Any, ...]], grid: Sequence[str],
                       seeds: Sequence[str]) -> Sequence[str]:
    """Put the ``--grid`` axes into ``axes`` (each replaces the file's axis of its name, at
    the end of the grid order); returns the seed specs, those of a ``--grid seed=...`` axis
    if there is one (``ValueError`` if ``seeds`` are given too)."""
    for axis, values in parse_grid(grid).items():
        if axis == "seed":
            if seeds:
                raise ValueError("--seeds and --grid seed=...: give one")
            seeds = [",".join(map(str, values))]
            continue
        axes.pop(axis, None)
        axes[axis] = values
    return seeds


def _study_seeds(seeds: Sequence[str], file_seeds: Any, where: str) -> tuple[int, ...]:
    """The study's seeds: the command line's, else the file's (an error prefixed with
    ``where``), else seed 0."""
    if seeds:
        return parse_seeds(seeds)
    if file_seeds is not None:
        try:
            return parse_seeds(file_seeds)
        except ValueError as e:
            raise ValueError(f"{where}{e}") from None
    return (0,)


def _fixed_options(data: dict[str, Any], train_args: str, source: str, where: str
                   ) -> tuple[dict[str, Any], list[str]]:
    """The study file's ``[train]`` options, parsed (flat name -> value), and the tokens of
    ``train_args``; ``ValueError`` naming a bad option or value, an option the sweep sets
    itself, or a fixed ``reward_from`` with a source study ``source``."""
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
    return fixed, tokens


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

def _check_overlap(study: Study) -> None:
    """A fixed option that is also an axis is an error: one of the two would silently win.

    (A fixed option or an axis may override an option of a method preset, as options typed
    after ``rt deep train --preset NAME`` do; :func:`rt.deep.planning.plan` names each such
    override and refuses two runs that would train the same config.)"""
    given = parse_train_args(study.train_args)
    for k in {**study.train, **given}:
        if k in study.axes:
            where = "train_args" if k in given else "[train]"
            raise ValueError(f"{where} sets {k}: the sweep sets {k} itself per run (its grid "
                             f"axis); remove it from {where}")
