"""Method presets: expansion on the command line and recognising a run's method."""

import pytest

from rt.deep.presets import PRESETS, describe, get_preset, method_of, preset_argv


def test_every_preset_is_a_valid_config_and_is_recognised_as_itself():
    from rt.config import flatten
    from rt.deep.config import TrainConfig

    for name in PRESETS:
        flat = flatten(TrainConfig.flat(**get_preset(name)))
        assert method_of(flat) == name
        preset_argv(name)  # builds, i.e. every option exists with a valid value


def test_scale_options_do_not_change_the_method_but_method_options_do():
    assert method_of({"tweak": True, "tweak_pairs": 1024, "tweak_warmup": 4000}) == "rt"
    assert method_of({"tweak": True, "tweak_standardize": True}) == "custom"
    assert method_of({"tweak": False, "alive_bonus": 0.5}) == "custom"
    assert method_of({"tweak": False, "alive_bonus": -1.0, "reward_scale": 0.0}) == \
        "constant-cost"
    assert method_of({"tweak": False, "alive_bonus": -1.0}) == "custom"  # r - 1: not constant
    assert method_of({"gamma": 0.5, "hidden": (64, 64)}) == "td3"
    assert method_of({"reward_from": "runs/a", "reward_from_which": "last"}) == "frozen-last"


def test_preset_on_the_command_line_is_overridden_by_later_options():
    from rt.cli import build_parser  # noqa: F401 - the CLI module imports
    from rt.deep.commands.train import expand_argv

    argv = expand_argv(["--preset", "rt-authors", "--tweak-lr", "0.001"])
    assert argv[:2] == ["--tweak", "--tweak-lr"] and argv[-2:] == ["--tweak-lr", "0.001"]
    assert expand_argv(["--preset=td3"]) == ["--no-tweak"]
    with pytest.raises(ValueError, match="preset='nope'"):
        expand_argv(["--preset", "nope"])
    with pytest.raises(ValueError, match="needs a name"):
        expand_argv(["--preset"])


def test_rt_deep_train_preset_reaches_the_config(monkeypatch):
    import rt.deep.commands.train as cmd
    from rt.cli import main

    seen = {}
    monkeypatch.setattr(cmd, "run", lambda cfg: seen.setdefault("cfg", cfg) and 0)
    main(["deep", "train", "--preset", "rt-calibrated", "--gamma", "0.5"])
    cfg = seen["cfg"]
    assert cfg.tweak and cfg.tweaker.standardize and cfg.gamma == 0.5
    assert method_of(__import__("rt.config", fromlist=["flatten"]).flatten(cfg)) == \
        "rt-calibrated"


def test_describe_names_an_ablation_by_its_nearest_preset():
    for name, opts in PRESETS.items():
        assert describe(opts) == name
    ablated = {**PRESETS["rt-calibrated"], "tweak_standardize": False, "tweak_pairs": 64}
    assert describe(ablated) == "rt-calibrated tweak_standardize=False"
    assert describe({"tweak": True, "tweak_combine": "add"}) == "rt tweak_combine=add"
    assert method_of({"tweak": True, "tweak_combine": "add"}) == "custom"  # not the paper's rt
    bounded = {**PRESETS["rt-calibrated"], "tweak_bound": 2.0, "tweak_beta": 0.5}
    assert describe(bounded) == "rt-calibrated tweak_beta=0.5 tweak_bound=2.0"
    # two options away from rt-calibrated and from rt, one from rt-calibrated-paper
    two = {**PRESETS["rt-calibrated"], "tweak_pairing": "paper", "tweak_weight_decay": 0.0}
    assert describe(two) == "rt-calibrated-paper tweak_weight_decay=0.0"
    # two options from rt-calibrated and two from rt-calibrated-paper: the earlier preset
    tie = {**PRESETS["rt-calibrated"], "tweak_pairing": "equal-length", "tweak_weight_decay": 0.0}
    assert describe(tie) == "rt-calibrated tweak_pairing=equal-length tweak_weight_decay=0.0"
    assert describe({"tweak": False, "alive_bonus": -1.0}) == "td3 alive_bonus=-1.0"  # a tie


def test_quick_is_the_testbed_settings_and_no_method():
    """``--preset quick`` is studies/testbed.toml's [train] (the testbed settings' home; the
    preset repeats them so that an installed rt has them) with half its steps, and says
    nothing of the method."""
    from pathlib import Path

    from rt.config import read_toml
    from rt.deep.presets import SIZES, preset_options

    study = Path(__file__).resolve().parents[1] / "studies" / "testbed.toml"
    if study.exists():
        train = {k: tuple(v) if isinstance(v, list) else v
                 for k, v in read_toml(study)["train"].items()}
        assert SIZES["quick"] == {**train, "total_steps": train["total_steps"] // 2}
    assert "quick" not in PRESETS and preset_options("quick") == SIZES["quick"]
    with pytest.raises(ValueError, match="not a method preset"):
        get_preset("quick")  # not a study's method
    assert method_of(SIZES["quick"]) == "td3"
    assert method_of({**SIZES["quick"], "tweak": True}) == "rt"


def test_a_size_and_a_method_preset_compose(monkeypatch):
    import rt.deep.commands.train as cmd
    from rt.cli import main

    seen = {}
    monkeypatch.setattr(cmd, "run", lambda cfg: seen.setdefault("cfg", cfg) and 0)
    main(["deep", "train", "--env", "rt/ContinuousPuddle-v0", "--preset", "quick",
          "--preset", "rt-calibrated", "--tweak-pairs", "64"])
    cfg = seen["cfg"]
    assert cfg.total_steps == 10_000 and cfg.td3.hidden == (64, 64) and cfg.tweak
    assert cfg.tweaker.standardize and cfg.tweaker.pairs == 64  # a later option wins
    assert cfg.preset == ""  # expanded before parsing: the config holds its options
    with pytest.raises(ValueError, match="preset='rt'"):
        cmd.Config(preset="rt")


def test_the_budget_presets_cost_the_fraction_they_are_named_by(monkeypatch):
    """``tweak-1/k``: the tweaker FLOPs per env step are 1/k of the paper budget's on
    segments of the full 100 states (rows per update / ``tweak_every``), the budgets are the
    budget study's points (studies/tweak_budget.sh), they compose with a method preset and
    are no method of their own."""
    from fractions import Fraction
    from pathlib import Path

    import rt.deep.commands.train as cmd
    from rt.cli import main
    from rt.deep.config import TrainConfig
    from rt.deep.presets import BUDGETS, SIZES

    def per_step(opts):
        tw = TrainConfig.flat(tweak=True, **opts).tweaker
        rows = tw.max_len if tw.subsample == 0 else min(tw.subsample, tw.max_len)
        return Fraction(tw.segments * rows, tw.every)

    paper = per_step(BUDGETS["tweak-paper"])
    assert paper == per_step({})  # the paper's budget is the default
    for name, opts in BUDGETS.items():
        assert SIZES[name] == opts and name not in PRESETS
        if name != "tweak-paper":
            assert per_step(opts) / paper == Fraction(1, int(name.split("/")[1])), name
        assert method_of({"tweak": True, **opts}) == "rt"
    script = Path(__file__).resolve().parents[1] / "studies" / "tweak_budget.sh"
    if script.exists():
        text = script.read_text()
        for opts in BUDGETS.values():
            assert f'"{opts["tweak_every"]} {opts["tweak_subsample"]}"' in text
    seen = {}
    monkeypatch.setattr(cmd, "run", lambda cfg: seen.setdefault("cfg", cfg) and 0)
    main(["deep", "train", "--preset", "rt-calibrated-paper", "--preset", "tweak-1/10"])
    tw = seen["cfg"].tweaker
    assert (tw.every, tw.subsample, tw.standardize) == (4, 10, True)


def test_budget_name_tells_the_budgets_of_one_method_apart():
    from rt.deep.presets import BUDGETS, budget_name

    assert budget_name({}) == budget_name({"tweak": True, "tweak_lr": 1e-5}) == ""
    assert budget_name(PRESETS["rt-authors"]) == ""  # its segments and pairs are no budget
    for name, opts in BUDGETS.items():
        assert budget_name({"tweak": True, **opts}) == ("" if name == "tweak-paper" else name)
    assert budget_name({"tweak_hidden": [64, 64]}) == "tweak_hidden=64x64"
    assert budget_name({"tweak_every": 8, "tweak_subsample": 10}) == \
        "tweak_every=8 tweak_subsample=10"


def test_an_unknown_preset_names_the_closest_one():
    from rt.deep.commands.train import expand_argv

    with pytest.raises(ValueError, match=r"preset='quik' is not a preset \(did you mean quick"):
        expand_argv(["--preset", "quik"])
    with pytest.raises(ValueError, match=r"did you mean rt-calibrated\?"):
        get_preset("rt-calibratd")


def test_every_tweak_option_is_classified():
    """A new ``tweak_*`` option must say whether it changes the method (a preset's option or
    TWEAK_OPTIONS: runs that change it are not their preset), is a study's scale
    (SCALE_OPTIONS) or only how the run computes (HOW_OPTIONS); unclassified, its runs
    would silently carry their preset's name."""
    from rt.config import flatten
    from rt.deep.config import TrainConfig
    from rt.deep.presets import HOW_OPTIONS, PRESETS, SCALE_OPTIONS, TWEAK_OPTIONS

    preset_keys = {k for opts in PRESETS.values() for k in opts}
    classes = [preset_keys | TWEAK_OPTIONS, SCALE_OPTIONS, HOW_OPTIONS]
    tweak = [k for k in flatten(TrainConfig()) if k.startswith("tweak_")]
    unclassified = [k for k in tweak if not any(k in c for c in classes)]
    assert unclassified == [], f"classify {unclassified} in rt/deep/presets.py"
    assert not (SCALE_OPTIONS & HOW_OPTIONS) and not (TWEAK_OPTIONS & HOW_OPTIONS)
    assert HOW_OPTIONS <= set(tweak) and SCALE_OPTIONS <= set(tweak)


def test_with_budget_labels_a_method_by_its_budget_only_when_it_tweaks():
    from rt.deep.presets import with_budget

    assert with_budget("rt", {"tweak": True, "tweak_every": 4, "tweak_subsample": 25}) == \
        "rt (tweak-1/4)"
    assert with_budget("rt", {"tweak": True}) == "rt"  # the paper's budget
    # a TD3 run's tweaker options mean nothing: no budget in its label
    assert with_budget("td3", {"tweak": False, "tweak_subsample": 25}) == "td3"
