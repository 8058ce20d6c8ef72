"""One dataclass per command, exposed on the command line with its defaults.

Each field becomes ``--field-name``; its help text comes from ``field(metadata={"help": ...})``,
followed by its default (``metadata={"default_text": ...}`` words it where the value does not
say it; an empty one reads ``none``); ``metadata={"metavar": ...}`` names the value.
Booleans become ``--flag / --no-flag`` (default ``on`` / ``off``); tuples and lists take
several values. Help texts and the sections' descriptions (the first paragraph of a nested
config's docstring) are shown as plain text, without the docstring markup that
:func:`plain_text` removes. A class attribute ``MAIN_OPTIONS`` (flat names) lists the
options that ``--help`` and the usage line show first, the other top-level options following
under "other options".

A field whose type is itself a dataclass is a *nested config* (``TrainConfig.td3`` is a
:class:`rt.deep.config.TD3Config`): its fields are flattened onto the same command line with a
prefix, ``metadata={"prefix": "tweak"}`` giving ``--tweak-lr`` for ``tweaker.lr`` (default
prefix: the field's name; ``""``: no prefix). ``metadata={"flags": {"precision":
"td3-precision"}}`` names single flags of the nested config explicitly. The *flat name* of a
leaf is its flag without the dashes (``tweak_lr``): :func:`flatten` and :func:`from_flat`
convert between a nested config and its flat names, so that the Python API takes the same
words as the command line; :func:`read_toml_options` reads them from a TOML file.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import functools
import math
import re
import types
import typing
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

C = TypeVar("C")


def _base_type(tp: Any) -> tuple[Any, bool]:
    """(element type, is_sequence) for a field annotation; Optional[X] -> X."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _base_type(args[0])
    if origin in (tuple, list):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return (args[0] if args else str), True
    return tp, False


@dataclasses.dataclass(frozen=True)
class Leaf:
    """One command-line option of a (possibly nested) config dataclass."""

    path: tuple[str, ...]  # attribute path from the top config, e.g. ("td3", "lr")
    flat: str  # flat name = flag without dashes, e.g. "lr", "tweak_lr"
    field: dataclasses.Field
    type: Any  # element type
    is_seq: bool
    default: Any

    @property
    def flag(self) -> str:
        return "--" + self.flat.replace("_", "-")


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """``typing.get_type_hints(cls)``, once per class (it evaluates the annotations' strings:
    most of the time of planning a large sweep, otherwise)."""
    return typing.get_type_hints(cls)


def leaves(cls: type, *, prefix: str = "", path: tuple[str, ...] = (),
           flags: dict[str, str] | None = None, default_obj: Any = None) -> Iterator[Leaf]:
    """The options of ``cls``, nested configs flattened (see the module docstring)."""
    hints = _type_hints(cls)
    flags = flags or {}
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        default = getattr(default_obj, f.name) if default_obj is not None else _default(f)
        if dataclasses.is_dataclass(tp):
            sub_prefix = f.metadata.get("prefix", f.name)
            yield from leaves(tp, prefix=sub_prefix, path=(*path, f.name),
                              flags=f.metadata.get("flags", {}), default_obj=default)
            continue
        flat = flags.get(f.name, f"{prefix}_{f.name}" if prefix else f.name).replace("-", "_")
        base, is_seq = _base_type(tp)
        yield Leaf((*path, f.name), flat, f, base, is_seq, default)


#: Sphinx roles in docstrings (``:func:`name```, ``:data:`~a.b.NAME```).
_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`(~?)([^`]+)`")


def plain_text(text: str) -> str:
    """``text`` without docstring markup, for ``--help``: ``:role:`a.b``` -> ``a.b``,
    ``:role:`~a.b``` -> ``b``, double backquotes dropped; whitespace runs become one space."""
    text = _ROLE.sub(lambda m: m[2].rsplit(".", 1)[-1] if m[1] else m[2], text)
    return " ".join(text.replace("``", "").split())


def _description(cls: type) -> str | None:
    """The first paragraph of ``cls``'s docstring, as plain text (None without one)."""
    doc = (cls.__doc__ or "").strip()
    return plain_text(doc.split("\n\n")[0]) if doc else None


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type) -> None:
    """Add one ``--option`` per leaf of the dataclass ``cls``, its default shown in ``--help``
    (see the module docstring for the help texts, ``MAIN_OPTIONS`` and the sections)."""
    seen: dict[str, tuple[str, ...]] = {}
    groups: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    all_leaves = list(leaves(cls))
    main = tuple(getattr(cls, "MAIN_OPTIONS", ()))
    unknown = sorted(set(main) - {leaf.flat for leaf in all_leaves})
    if unknown:
        raise TypeError(f"{cls.__name__}.MAIN_OPTIONS: no option {unknown[0]!r}")
    ordered = sorted((leaf for leaf in all_leaves if leaf.flat in main),
                     key=lambda leaf: main.index(leaf.flat))
    ordered += [leaf for leaf in all_leaves if leaf.flat not in main]
    for leaf in ordered:
        if leaf.flat in seen:
            raise TypeError(f"{cls.__name__}: flag {leaf.flag} names both "
                            f"{'.'.join(seen[leaf.flat])} and {'.'.join(leaf.path)}")
        seen[leaf.flat] = leaf.path
        section = "" if leaf.flat in main else leaf.path[0] if len(leaf.path) > 1 else \
            "other options" if main else ""
        if section and section not in groups:  # a nested config: its own section of --help
            tp = hints.get(section)
            groups[section] = (parser.add_argument_group(f"{section} ({tp.__name__})",
                                                          _description(tp))
                               if tp is not None else parser.add_argument_group(section))
        _add_leaf(groups[section] if section else parser, leaf)
    if main:  # the usage line: the main options, then the others in one word
        fmt = parser._get_formatter()
        fmt.add_usage(None, [a for a in parser._actions
                             if not a.option_strings or a.dest in (*main, "help")], [])
        usage = fmt.format_help().strip().removeprefix("usage: ")
        parser.usage = usage.replace("%", "%%") + " [OPTION ...]"


def _add_leaf(target: Any, leaf: Leaf) -> None:
    """One option of ``leaf`` on ``target`` (a parser or one of its argument groups)."""
    help_ = plain_text(leaf.field.metadata.get("help", "")).replace("%", "%%")  # argparse %s
    shown = leaf.field.metadata.get("default_text")
    if leaf.type is bool:
        target.add_argument(leaf.flag, dest=leaf.flat, action=argparse.BooleanOptionalAction,
                            default=leaf.default,
                            help=f"{help_} (default: {'on' if leaf.default else 'off'})")
        return
    text = _help_text(leaf.default) if shown is None else shown.replace("%", "%%")
    kw: dict[str, Any] = ({"nargs": "+"} if leaf.is_seq else
                          {"choices": leaf.field.metadata.get("choices")})
    if "metavar" in leaf.field.metadata:
        kw["metavar"] = leaf.field.metadata["metavar"]
    target.add_argument(leaf.flag, dest=leaf.flat, type=leaf.type, default=leaf.default,
                        help=f"{help_} (default: {text})", **kw)


def _help_text(default: Any) -> str:
    """A default as --help shows it (a sequence space-separated, an empty one or an empty
    string ``none``; ``%`` escaped)."""
    text = " ".join(map(str, default)) if isinstance(default, (tuple, list)) else str(default)
    return (text or "none").replace("%", "%%")


def from_flat(cls: type[C], values: dict[str, Any] | None = None, **kw: Any) -> C:
    """Build ``cls`` from flat names (``{"lr": 1e-3, "tweak_lr": 1e-5}``); others default.

    Sequences become tuples. An unknown name raises ``ValueError`` naming it.
    """
    given = {**(values or {}), **kw}
    known = {leaf.flat: leaf for leaf in leaves(cls)}
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise ValueError(f"{cls.__name__} has no option {unknown[0]!r} "
                         f"(options: {', '.join(sorted(known))})")
    nested: dict = {}
    for flat, leaf in known.items():
        if flat not in given:
            continue
        v = given[flat]
        v = tuple(v) if isinstance(v, list) else v
        d = nested
        for name in leaf.path[:-1]:
            d = d.setdefault(name, {})
        d[leaf.path[-1]] = v
    return _build(cls, nested)


def _build(cls: type[C], nested: dict) -> C:
    hints = typing.get_type_hints(cls)
    kw = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if dataclasses.is_dataclass(hints[f.name]):
            kw[f.name] = _build(hints[f.name], nested.get(f.name, {}))
        elif f.name in nested:
            kw[f.name] = nested[f.name]
    return cls(**kw)


def from_namespace(cls: type[C], ns: argparse.Namespace) -> C:
    """Build the dataclass ``cls`` from the parsed namespace (sequences become tuples)."""
    return from_flat(cls, {leaf.flat: getattr(ns, leaf.flat) for leaf in leaves(cls)})


def flatten(cfg: Any) -> dict[str, Any]:
    """``{flat name: value}`` of a config instance (the inverse of :func:`from_flat`)."""
    out = {}
    for leaf in leaves(type(cfg)):
        v = cfg
        for name in leaf.path:
            v = getattr(v, name)
        out[leaf.flat] = v
    return out


def did_you_mean(word: str, candidates: Iterable[str]) -> str:
    """``" (did you mean X?)"`` for the candidate closest to ``word``
    (:func:`difflib.get_close_matches`), or ``""`` if none is close."""
    close = difflib.get_close_matches(word, list(candidates), n=1)
    return f" (did you mean {close[0]}?)" if close else ""


def read_toml(path: str | Path, *, what: str = "config") -> dict[str, Any]:
    """The TOML file ``path`` as a dict; ``ValueError`` naming it (``what=path``) if it is
    missing or not valid TOML (``tomllib``; on Python 3.10 the ``tomli`` package)."""
    try:
        import tomllib
    except ImportError:  # pragma: no cover - Python 3.10
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ImportError:
            raise ValueError(f"{what}={str(path)!r}: reading TOML needs Python >= 3.11 or "
                             "`pip install tomli`") from None
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{what}={str(path)!r} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, IsADirectoryError) as e:
        raise ValueError(f"{what}={str(path)!r} is not a TOML file (not valid TOML): {e}"
                         ) from None
    except (ValueError, RecursionError) as e:  # valid TOML past the reader's limits
        why = "nested too deeply" if isinstance(e, RecursionError) else str(e)
        raise ValueError(f"{what}={str(path)!r} cannot be read: {why}") from None


def read_toml_options(path: str | Path, cls: type, *, what: str = "config",
                      refused: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The options of the config dataclass ``cls`` that the TOML file ``path`` sets, by flat
    name (:func:`options_from_mapping`); ``ValueError`` naming the file and the key."""
    return options_from_mapping(cls, read_toml(path, what=what), f"{what} {path}",
                                refused=refused)


def options_from_mapping(cls: type, data: Mapping[str, Any], where: str, *,
                         refused: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The options of ``cls`` that ``data`` sets, by flat name, typed as the option.

    A key is a flat name (``tweak_lr``, as the command line and the ``[train]`` tables of
    study files spell it; dashes allowed), or a nested config's field name inside a table
    named after that config (``[tweaker]`` ``lr = ...``, as ``config.json`` nests them).
    ``refused`` maps flat names that a file may not set to the reason. ``ValueError``
    naming the key and its closest match for an unknown key, the key and value for a value
    of the wrong type or outside the option's choices, and a key given twice.
    """
    refused = dict(refused or {})
    flat = {leaf.flat: leaf for leaf in leaves(cls)}
    nested: dict[str, dict[str, Leaf]] = {}
    for leaf in flat.values():
        if len(leaf.path) == 2:
            nested.setdefault(leaf.path[0], {})[leaf.path[1]] = leaf
    out: dict[str, Any] = {}

    def put(leaf: Leaf, value: Any, key: str) -> None:
        if leaf.flat in refused:
            raise ValueError(f"{where}: {key} cannot be set here: {refused[leaf.flat]}")
        if leaf.flat in out:
            raise ValueError(f"{where}: {key} sets option {leaf.flat} a second time")
        out[leaf.flat] = _typed(leaf, value, f"{where}: {key}")

    for key, value in data.items():
        if key in nested and isinstance(value, Mapping):
            for sub, v in value.items():
                if sub not in nested[key]:
                    raise ValueError(f"{where}: [{key}] has no option {sub!r}"
                                     f"{did_you_mean(sub, tuple(nested[key]))}")
                put(nested[key][sub], v, f"[{key}] {sub}")
            continue
        name = str(key).replace("-", "_")
        if name in refused:
            raise ValueError(f"{where}: {key} cannot be set here: {refused[name]}")
        if name not in flat:
            raise ValueError(f"{where}: unknown option {key!r}"
                             f"{did_you_mean(name, (*flat, *nested))}")
        put(flat[name], value, key)
    return out


def _typed(leaf: Leaf, value: Any, where: str) -> Any:
    """``value`` (a TOML value) as option ``leaf`` takes it; ``ValueError`` naming ``where``."""
    if leaf.is_seq:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}={value!r}: expected a list, e.g. [64, 64]")
        return tuple(_typed_scalar(leaf, v, where) for v in value)
    return _typed_scalar(leaf, value, where)


def _typed_scalar(leaf: Leaf, value: Any, where: str) -> Any:
    tp, is_bool = leaf.type, isinstance(value, bool)
    if tp is bool and not is_bool:
        raise ValueError(f"{where}={value!r}: expected true or false")
    if tp is int and (is_bool or not isinstance(value, int)):
        raise ValueError(f"{where}={value!r}: expected an integer")
    if tp is float:
        if is_bool or not isinstance(value, (int, float)):
            raise ValueError(f"{where}={value!r}: expected a number")
        return float(value)
    if tp is str and not isinstance(value, str):
        raise ValueError(f"{where}={value!r}: expected a string")
    choices = leaf.field.metadata.get("choices")
    if choices and value not in choices:
        raise ValueError(f"{where}={value!r}: expected one of {', '.join(map(str, choices))}")
    return value


def to_argv(cfg: Any, *, skip: tuple[str, ...] = ()) -> list[str]:
    """The command-line arguments that rebuild ``cfg`` (options at their default left out)."""
    default = flatten(type(cfg)())
    argv: list[str] = []
    for flat, v in flatten(cfg).items():
        if flat in skip or v == default[flat]:
            continue
        argv += option_argv(flat, v)
    return argv


def option_argv(flat: str, value: Any) -> list[str]:
    """The command-line arguments that set option ``flat`` to ``value`` (``["--lr", "0.001"]``,
    ``["--no-tweak"]``, ``["--hidden", "64", "64"]``)."""
    flag = "--" + flat.replace("_", "-")
    if isinstance(value, bool):
        return [flag if value else "--no-" + flag[2:]]
    if isinstance(value, (tuple, list)):
        return [flag, *map(str, value)]
    return [flag, repr(value) if isinstance(value, float) else str(value)]


def check_finite(name: str, value: float) -> float:
    """``value`` as a float, or ``ValueError`` naming ``name`` if it is NaN or infinite."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}={value!r}, expected a number")
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r}, expected a finite number")
    return float(value)


def check_range(name: str, value: float, low: float | None = None, high: float | None = None,
                *, low_open: bool = False, high_open: bool = False) -> float:
    """``value`` if finite and within the interval, else ``ValueError`` naming ``name``."""
    v = check_finite(name, value)
    bad_low = low is not None and (v <= low if low_open else v < low)
    bad_high = high is not None and (v >= high if high_open else v > high)
    if bad_low or bad_high:
        lo = "" if low is None else f"{low} {'<' if low_open else '<='} "
        hi = "" if high is None else f" {'<' if high_open else '<='} {high}"
        raise ValueError(f"{name}={value!r}, expected {lo}{name}{hi}")
    return v


#: Upper bounds past which an integer option cannot run on any machine (a network width,
#: a batch, a count of steps or episodes); they turn an overflow or an out-of-memory crash
#: deep inside torch or numpy into a ``ValueError`` naming the option.
MAX_STEPS = 10**12
MAX_WIDTH = 2**16
MAX_BATCH = 2**24
MAX_EPISODES = 10**6
MAX_SEED = 2**32 - 1


def check_int(name: str, value: int, low: int, high: int | None = None) -> int:
    """``value`` if an int in ``[low, high]``, else ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name}={value!r}, expected an integer >= {low}")
    if value < low:
        raise ValueError(f"{name}={value}, expected >= {low}")
    if high is not None and value > high:
        raise ValueError(f"{name}={value}, expected <= {high}")
    return value
