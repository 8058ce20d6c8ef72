"""One dataclass per command, exposed on the command line with its defaults.

Each field becomes ``--field-name``; its help text comes from ``field(metadata={"help": ...})``.
Booleans become ``--flag / --no-flag``; tuples and lists take several values.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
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


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type) -> None:
    """Add one ``--option`` per field of the dataclass ``cls`` (defaults shown in --help)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        name = "--" + f.name.replace("_", "-")
        help_ = f.metadata.get("help", "")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        tp, is_seq = _base_type(hints[f.name])
        if tp is bool:
            parser.add_argument(name, dest=f.name, action=argparse.BooleanOptionalAction,
                                default=default, help=help_)
        elif is_seq:
            parser.add_argument(name, dest=f.name, type=tp, nargs="+", default=default,
                                help=f"{help_} (default: {' '.join(map(str, default))})")
        else:
            choices = f.metadata.get("choices")
            parser.add_argument(name, dest=f.name, type=tp, default=default, choices=choices,
                                help=f"{help_} (default: {default})")


def from_namespace(cls: type[C], ns: argparse.Namespace) -> C:
    """Build the dataclass ``cls`` from the parsed namespace (sequences become tuples)."""
    kw = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        v = getattr(ns, f.name)
        kw[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**kw)


def write_config(cfg: Any, path: str | Path, **extra: Any) -> Path:
    """Write ``cfg`` (a dataclass) and ``extra`` as JSON to ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"config": dataclasses.asdict(cfg), **extra}
    path.write_text(json.dumps(payload, indent=2, default=str) + "\n")
    return path
