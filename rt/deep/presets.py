"""Named methods: bundles of ``rt deep train`` options, so that a study reads like a table.

A preset is a dict of flat option names (those of :meth:`rt.deep.train.TrainConfig.flat`,
e.g. ``tweak_lr``) to values. ``rt deep train --preset NAME`` applies one before the options
typed after it (which therefore override it); ``rt deep sweep --grid method=td3,rt`` makes
presets an axis of a grid.

* ``td3``: finite-horizon TD3 on the true reward r (the paper's baseline).
* ``rt``: reward tweaking as in the paper (Sec. 4, Algorithm 1, appendix): r~ learned from
  all-offset ranking pairs replaces r in the critic target after the warm-up.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "get_preset", "preset_argv", "method_of"]

#: name -> flat ``rt deep train`` options (see the module docstring).
PRESETS: dict[str, dict[str, Any]] = {
    "td3": {"tweak": False},
    "rt": {"tweak": True},
}


def get_preset(name: str) -> dict[str, Any]:
    """The options of preset ``name``; ``ValueError`` naming it and the known ones."""
    try:
        return dict(PRESETS[name])
    except KeyError:
        raise ValueError(f"preset={name!r} is not a method preset; known: "
                         f"{', '.join(PRESETS)}") from None


def preset_argv(name: str) -> list[str]:
    """The ``rt deep train`` arguments of preset ``name`` (``["--tweak", ...]``)."""
    from rt.deep.train import TrainConfig

    opts = get_preset(name)
    TrainConfig.flat(**opts)  # a preset that is not a valid config fails here, naming it
    argv: list[str] = []
    for flat, v in opts.items():
        flag = "--" + flat.replace("_", "-")
        if isinstance(v, bool):
            argv.append(flag if v else "--no-" + flag[2:])
        elif isinstance(v, (tuple, list)):
            argv += [flag, *map(str, v)]
        else:
            argv += [flag, repr(v) if isinstance(v, float) else str(v)]
    return argv


def method_of(flat: dict[str, Any]) -> str:
    """The name of the preset whose options all hold in the flat config ``flat`` and that
    sets the most options (the most specific match); ``"custom"`` if none does. Options
    that no preset sets (gamma, seed, sizes) do not matter."""
    from rt.config import flatten
    from rt.deep.train import TrainConfig

    default = flatten(TrainConfig())
    best, n_best = "custom", -1
    for name, opts in PRESETS.items():
        full = {**{k: default[k] for k in _all_preset_keys()}, **opts}
        if all(flat.get(k, default.get(k)) == v for k, v in full.items()) and len(opts) > n_best:
            best, n_best = name, len(opts)
    return best


def _all_preset_keys() -> set[str]:
    return {k for opts in PRESETS.values() for k in opts}
