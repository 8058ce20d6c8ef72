"""Named methods: bundles of ``rt deep train`` options, so that a study reads like a table.

A preset is a dict of flat option names (those of :meth:`rt.deep.config.TrainConfig.flat`,
e.g. ``tweak_lr``) to values. ``rt deep train --preset NAME`` applies one before the options
typed after it (which therefore override it); ``rt deep sweep --grid method=td3,rt`` makes
presets an axis of a grid. :data:`PRESETS` lists the methods:

* ``td3``: finite-horizon TD3 on the true reward r (the paper's baseline);
* ``rt``: reward tweaking as in the paper (Sec. 4, Algorithm 1, appendix);
* ``rt-authors``: reward tweaking with the settings of the authors' code;
* ``alive-bonus``: TD3 on ``r + 1`` per step, the survival-bonus control;
* ``constant-cost``: TD3 on a constant -1 per step in place of r, the time-cost control;
* ``rt-calibrated``: same-time pairs on the true time labels, standardized r~, weight decay;
* ``rt-calibrated-paper``: ``rt-calibrated`` with the paper's all-offset pairs.

A *size* preset (:data:`SIZES`) says how much work, not which method, so it is no method
of a study and :func:`method_of` does not see it; it composes with a method preset
(``--preset quick --preset rt``):

* ``quick``: the testbed's settings with half its steps;
* ``tweak-paper``, ``tweak-1/4``, ``tweak-1/10``, ``tweak-1/30``: the tweaker budgets of
  the budget study (:data:`BUDGETS`, ``docs/results.md`` "Tweaker budget"): an update
  every ``tweak_every`` steps on ``tweak_subsample`` states of each segment; the fraction is
  the tweaker FLOPs per env step against the paper's, on segments of the full 100 states.

Where each setting comes from, why the controls are what they are, and what the presets
gave: ``docs/methods.md``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["BUDGETS", "PRESETS", "SIZES", "budget_name", "describe", "get_preset", "method_of",
           "preset_argv", "preset_options", "with_budget"]

#: name -> flat ``rt deep train`` options (see the module docstring).
PRESETS: dict[str, dict[str, Any]] = {
    "td3": {"tweak": False},
    "rt": {"tweak": True},
    "rt-authors": {"tweak": True, "tweak_lr": 1e-5, "tweak_weight_decay": 1e-3,
                   "tweak_pairing": "start", "tweak_pairs": 256, "tweak_segments": 512,
                   "tweak_warmup": 26_000},
    "alive-bonus": {"tweak": False, "alive_bonus": 1.0},
    "constant-cost": {"tweak": False, "reward_scale": 0.0, "alive_bonus": -1.0},
    "rt-calibrated": {"tweak": True, "tweak_pairing": "same-time", "tweak_time_labels": "true",
                      "tweak_standardize": True, "tweak_weight_decay": 1e-3},
    # ``--preset rt-calibrated --tweak-pairing paper``
    "rt-calibrated-paper": {"tweak": True, "tweak_time_labels": "true",
                            "tweak_standardize": True, "tweak_weight_decay": 1e-3},
}


#: The tweaker budgets (``--preset tweak-1/10``; size presets): name -> ``tweak_every`` and
#: ``tweak_subsample``. The fraction is nominal: the tweaker FLOPs per env step against the
#: paper's budget (an update every 4 steps on every state) on segments of the full 100 states
#: (Hopper late in a run, docs/benchmarks.md: 1/3.95, 1/9.8, 1/30.1 measured). Where segments
#: share states (the testbeds) r~ is evaluated once per distinct state and the real ratios
#: are smaller (the paper's budget costs about 4x the 1/30 point there).
BUDGETS: dict[str, dict[str, Any]] = {
    "tweak-paper": {"tweak_every": 4, "tweak_subsample": 0},
    "tweak-1/4": {"tweak_every": 4, "tweak_subsample": 25},
    "tweak-1/10": {"tweak_every": 4, "tweak_subsample": 10},
    "tweak-1/30": {"tweak_every": 12, "tweak_subsample": 10},
}

#: name -> flat ``rt deep train`` options of a run's size, not of its method (see the module
#: docstring): ``--preset`` takes them, a study's ``method`` axis does not.
SIZES: dict[str, dict[str, Any]] = {
    "quick": {"total_steps": 10_000, "start_steps": 2000, "eval_every": 2000,
              "eval_episodes": 1, "final_episodes": 5, "hidden": (64, 64), "batch_size": 128,
              "tweak_hidden": (64, 64), "tweak_segments": 64, "tweak_max_len": 50,
              "tweak_pairs": 1024, "tweak_warmup": 4000, "checkpoint_every": 100_000},
    **BUDGETS,
}


def get_preset(name: str) -> dict[str, Any]:
    """The options of method preset ``name``; ``ValueError`` naming it and the known ones."""
    try:
        return dict(PRESETS[name])
    except KeyError:
        from rt.config import did_you_mean

        raise ValueError(f"preset={name!r} is not a method preset{did_you_mean(name, PRESETS)}; "
                         f"known: {', '.join(PRESETS)}") from None


def preset_options(name: str) -> dict[str, Any]:
    """The options of preset ``name``, a method (:data:`PRESETS`) or a size (:data:`SIZES`);
    ``ValueError`` naming it, its closest match and the known ones."""
    if name in SIZES:
        return dict(SIZES[name])
    if name in PRESETS:
        return dict(PRESETS[name])
    from rt.config import did_you_mean

    known = (*PRESETS, *SIZES)
    raise ValueError(f"preset={name!r} is not a preset{did_you_mean(name, known)}; known: "
                     f"{', '.join(PRESETS)} (methods), {', '.join(SIZES)} (sizes)")


def preset_argv(name: str) -> list[str]:
    """The ``rt deep train`` arguments of preset ``name``, a method or a size
    (``["--tweak", ...]``)."""
    from rt.config import option_argv
    from rt.deep.config import TrainConfig

    opts = preset_options(name)
    TrainConfig.flat(**opts)  # a preset that is not a valid config fails here, naming it
    return [arg for flat, v in opts.items() for arg in option_argv(flat, v)]


#: Options a preset may set that say how much work, not which method: a run that changes them
#: (the testbed's smaller ``tweak_pairs``, say) is still the method whose other options hold.
SCALE_OPTIONS = frozenset({"tweak_pairs", "tweak_segments", "tweak_warmup", "tweak_max_len",
                           "tweak_every", "tweak_hidden", "tweak_subsample"})


def method_of(flat: dict[str, Any]) -> str:
    """The preset that the flat config ``flat`` is an instance of; ``"custom"`` if none.

    Preset ``P`` matches when every option ``P`` sets holds in ``flat``, except the
    :data:`SCALE_OPTIONS` (how many pairs, segments, ... a study chose), and every other
    option that some preset sets is at its default (so a run with ``tweak_standardize`` on
    is not called ``rt``), and so is each of :data:`TWEAK_OPTIONS`. Other options that no
    preset sets (gamma, seed, network sizes) do not matter. A fresh agent on another run's
    frozen r~ (``reward_from``) is ``"frozen-best"`` or ``"frozen-last"``
    (``reward_from_which``).
    """
    from rt.config import flatten
    from rt.deep.config import TrainConfig

    if flat.get("reward_from"):  # TD3 on another run's frozen r~ (rt deep train --reward-from)
        return f"frozen-{flat.get('reward_from_which', 'best')}"
    default = flatten(TrainConfig())
    for name, opts in PRESETS.items():
        if not _differences(flat, opts, default):
            return name
    return "custom"


def describe(flat: dict[str, Any]) -> str:
    """A name for the method of flat config ``flat``: :func:`method_of`'s, or for a
    ``"custom"`` run the preset it differs from in the fewest method options, followed by
    those options (``"rt-calibrated tweak_standardize=False"``: an ablation), the order of
    :data:`PRESETS` breaking ties. Options no preset sets do not count, as in
    :func:`method_of`; so two runs with the same description differ only in those.
    """
    from rt.config import flatten
    from rt.deep.config import TrainConfig

    name = method_of(flat)
    if name != "custom":
        return name
    default = flatten(TrainConfig())
    diffs = {preset: _differences(flat, opts, default) for preset, opts in PRESETS.items()}
    nearest = min(diffs, key=lambda p: len(diffs[p]))  # the first of equals: PRESETS order
    return " ".join([nearest, *diffs[nearest]])


def budget_name(flat: dict[str, Any]) -> str:
    """The tweaker budget of flat config ``flat`` (``tweak_every``, ``tweak_subsample``,
    ``tweak_hidden``; absent keys at their defaults): ``""`` for the paper's (the defaults),
    the name of the :data:`BUDGETS` preset it is (``"tweak-1/10"``), else the options that
    differ (``"tweak_hidden=64x64"``, ``"tweak_every=8 tweak_subsample=10"``). Tables that
    pool runs by method (which a budget does not change, :data:`SCALE_OPTIONS`) append it
    so that two budgets of one method stay apart."""
    from rt.config import flatten
    from rt.deep.config import TrainConfig

    keys = ("tweak_every", "tweak_subsample", "tweak_hidden")
    default = flatten(TrainConfig())
    have = {k: flat.get(k, default[k]) for k in keys}
    have["tweak_hidden"] = tuple(have["tweak_hidden"])
    if have == {k: default[k] for k in keys}:
        return ""
    for name, opts in BUDGETS.items():
        if have == {k: opts.get(k, default[k]) for k in keys}:
            return name
    return " ".join(f"{k}={'x'.join(map(str, v)) if isinstance(v, tuple) else v}"
                    for k, v in have.items() if v != default[k])


def with_budget(method: str, flat: dict[str, Any]) -> str:
    """``method`` with its tweaker budget in parentheses, ``"rt (tweak-1/4)"``; ``method``
    alone at the paper's budget or without a tweaker (``flat["tweak"]`` false): the label of
    tables that pool runs by method (:func:`budget_name`)."""
    budget = budget_name(flat) if flat.get("tweak", False) else ""
    return f"{method} ({budget})" if budget else method


def _differences(flat: dict[str, Any], opts: dict[str, Any], default: dict[str, Any]
                 ) -> list[str]:
    """``"key=value"`` of ``flat`` for every method option (those some preset sets, and
    :data:`TWEAK_OPTIONS`; not the :data:`SCALE_OPTIONS`) where ``flat`` differs from preset
    ``opts`` (an option ``opts`` does not set: from its default), in key order."""
    out = []
    for k in sorted(_all_preset_keys() - SCALE_OPTIONS):
        v = flat.get(k, default.get(k))
        if v != opts.get(k, default[k]):
            out.append(f"{k}={v}")
    return out


#: Options that change how r~ is learned or used though no preset sets them: a run that
#: changes one is not its preset (``rt`` with ``tweak_combine="add"`` is an ablation).
TWEAK_OPTIONS = frozenset({"tweak_bound", "tweak_combine", "tweak_beta"})
#: ``tweak_*`` options that say how a run computes or measures, not which method it is (the
#: precision and compilation of the tweaker's MLP; the held-out split of the diagnostics).
#: Every ``tweak_*`` option is a preset's, or in :data:`TWEAK_OPTIONS`, :data:`SCALE_OPTIONS`
#: or here (``tests/test_presets.py`` checks it, so a new option is classified on purpose).
HOW_OPTIONS = frozenset({"tweak_precision", "tweak_compile", "tweak_holdout_every"})


def _all_preset_keys() -> set[str]:
    return {k for opts in PRESETS.values() for k in opts} | TWEAK_OPTIONS
