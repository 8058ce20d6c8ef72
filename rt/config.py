"""One dataclass per command, exposed on the command line with its defaults.

Each field becomes ``--field-name``; its help text comes from ``field(metadata={"help": ...})``.
Booleans become ``--flag / --no-flag``; tuples and lists take several values.

A field whose type is itself a dataclass is a *nested config* (``TrainConfig.td3`` is a
:class:`rt.deep.td3.TD3Config`): its fields are flattened onto the same command line with a
prefix, ``metadata={"prefix": "tweak"}`` giving ``--tweak-lr`` for ``tweaker.lr`` (default
prefix: the field's name; ``""``: no prefix). ``metadata={"flags": {"precision":
"td3-precision"}}`` names single flags of the nested config explicitly. The *flat name* of a
leaf is its flag without the dashes (``tweak_lr``): :func:`flatten` and :func:`from_flat`
convert between a nested config and its flat names, so that the Python API takes the same
words as the command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import types
import typing
from collections.abc import Iterator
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


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type) -> None:
    """Add one ``--option`` per leaf of the dataclass ``cls`` (defaults shown in --help)."""
    seen: dict[str, tuple[str, ...]] = {}
    groups: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for leaf in leaves(cls):
        if leaf.flat in seen:
            raise TypeError(f"{cls.__name__}: flag {leaf.flag} names both "
                            f"{'.'.join(seen[leaf.flat])} and {'.'.join(leaf.path)}")
        seen[leaf.flat] = leaf.path
        target: Any = parser
        if len(leaf.path) > 1:  # a nested config: its own section of --help
            name = leaf.path[0]
            if name not in groups:
                doc = (hints[name].__doc__ or "").strip().splitlines()
                groups[name] = parser.add_argument_group(
                    f"{name} ({hints[name].__name__})", doc[0] if doc else None)
            target = groups[name]
        help_ = leaf.field.metadata.get("help", "").replace("%", "%%")  # argparse formats it
        if leaf.type is bool:
            target.add_argument(leaf.flag, dest=leaf.flat, action=argparse.BooleanOptionalAction,
                                default=leaf.default,
                                help=f"{help_} (default: {'on' if leaf.default else 'off'})")
        elif leaf.is_seq:
            target.add_argument(leaf.flag, dest=leaf.flat, type=leaf.type, nargs="+",
                                default=leaf.default,
                                help=f"{help_} (default: {_help_text(leaf.default)})")
        else:
            target.add_argument(leaf.flag, dest=leaf.flat, type=leaf.type, default=leaf.default,
                                choices=leaf.field.metadata.get("choices"),
                                help=f"{help_} (default: {_help_text(leaf.default)})")


def _help_text(default: Any) -> str:
    """A default as --help shows it (a sequence space-separated; ``%`` escaped)."""
    text = " ".join(map(str, default)) if isinstance(default, (tuple, list)) else str(default)
    return text.replace("%", "%%")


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
