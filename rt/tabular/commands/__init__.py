"""``rt tabular`` sub-commands: one module each, with a ``Config`` dataclass and ``run``.

The commands that take a world share :class:`WorldOptions` (``--world NAME`` and
``--world-param KEY=VALUE ...``), nested into their ``Config`` by :func:`world_field`: the names
and the defaults are those of the registry :data:`rt.tabular.worlds.WORLDS`, so a world added
there is available to every command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any

from rt.tabular.mdp import MDP
from rt.tabular.worlds import WORLDS, GridSpec, World, get_world


@dataclass(frozen=True)
class WorldOptions:
    """Which world a command builds: ``name`` of :data:`~rt.tabular.worlds.WORLDS` and
    ``params``, ``KEY=VALUE`` overrides of its factory's keyword defaults (e.g. ``N=12 T=16``
    for the chain, ``T=30 slip=0.1`` for the puddle world)."""

    name: str = field(
        default="puddle",
        metadata={"help": "which world: " + "; ".join(f"{n}: {w.summary}"
                                                      for n, w in WORLDS.items()),
                  "choices": tuple(WORLDS)},
    )
    params: tuple[str, ...] = field(
        default=(),
        metadata={"help": "KEY=VALUE overrides of the world's defaults, e.g. N=12 T=16 "
                          "(the keyword arguments of its factory in rt.tabular.worlds)"},
    )

    def build(self) -> tuple[World, MDP, GridSpec | None]:
        """``(world, mdp, grid)``; ValueError for an unknown name, parameter or value."""
        world = get_world(self.name)
        mdp, grid = world.build(**world.parse_params(self.params))
        return world, mdp, grid


def world_field(default: str) -> Any:
    """A ``Config`` field holding :class:`WorldOptions` (flags ``--world``, ``--world-param``)
    whose world is ``default``."""
    return field(
        default_factory=partial(WorldOptions, default),
        metadata={"prefix": "", "flags": {"name": "world", "params": "world_param"}},
    )
