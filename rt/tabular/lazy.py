"""Modules imported on first use, so that ``rt tabular <command> --help`` and a config check
do not pay for them (cvxpy alone takes about 0.7 s to import here)."""

from __future__ import annotations

import importlib.util
import sys
from types import ModuleType

__all__ = ["lazy_import"]


def lazy_import(name: str) -> ModuleType:
    """``name``'s module, executed on its first attribute access (the standard library's
    :class:`importlib.util.LazyLoader`); the module itself when it is imported already.
    ``ModuleNotFoundError`` naming it at once when it is not installed."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)
    loader = importlib.util.LazyLoader(spec.loader)
    spec.loader = loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    loader.exec_module(module)
    return module
