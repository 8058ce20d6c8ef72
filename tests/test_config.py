"""rt.config: nested config dataclasses flattened onto one command line, and back."""

import argparse
from dataclasses import dataclass, field

import pytest

from rt.config import add_dataclass_args, flatten, from_flat, from_namespace, to_argv


@dataclass(frozen=True)
class Inner:
    """An inner config."""

    lr: float = 0.1
    widths: tuple[int, ...] = (4, 4)
    on: bool = False


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    inner: Inner = field(default_factory=Inner, metadata={"prefix": "in"})
    plain: Inner = field(default_factory=Inner, metadata={
        "prefix": "", "flags": {"lr": "plain_lr", "widths": "plain_widths", "on": "plain_on"}})


def parse(argv):
    p = argparse.ArgumentParser(allow_abbrev=False)
    add_dataclass_args(p, Outer)
    return from_namespace(Outer, p.parse_args(argv))


def test_nested_fields_get_prefixed_flags_and_land_in_the_nested_config():
    cfg = parse(["--in-lr", "0.5", "--in-widths", "1", "2", "3", "--plain-on", "--name", "y"])
    assert cfg == Outer(name="y", inner=Inner(lr=0.5, widths=(1, 2, 3)), plain=Inner(on=True))
    assert parse([]) == Outer()


def test_flatten_from_flat_and_to_argv_round_trip():
    cfg = Outer(name="z", inner=Inner(lr=0.25, on=True), plain=Inner(widths=(7,)))
    flat = flatten(cfg)
    assert flat == {"name": "z", "in_lr": 0.25, "in_widths": (4, 4), "in_on": True,
                    "plain_lr": 0.1, "plain_widths": (7,), "plain_on": False}
    assert from_flat(Outer, flat) == cfg
    argv = to_argv(cfg)
    assert argv == ["--name", "z", "--in-lr", "0.25", "--in-on", "--plain-widths", "7"]
    assert parse(argv) == cfg


def test_unknown_flat_names_are_named():
    with pytest.raises(ValueError, match="Outer has no option 'in_lrr'"):
        from_flat(Outer, in_lrr=1.0)


def test_two_fields_with_one_flag_are_refused():
    @dataclass
    class Clash:
        a: Inner = field(default_factory=Inner, metadata={"prefix": ""})
        b: Inner = field(default_factory=Inner, metadata={"prefix": ""})

    with pytest.raises(TypeError, match="flag --lr names both a.lr and b.lr"):
        add_dataclass_args(argparse.ArgumentParser(), Clash)


def test_train_flags_of_earlier_versions_still_parse_into_the_nested_config():
    """Today's flags kept their names; only --compile and --td3-impl were renamed / dropped."""
    pytest.importorskip("torch")
    from rt.deep.train import TrainConfig

    p = argparse.ArgumentParser(allow_abbrev=False)
    add_dataclass_args(p, TrainConfig)
    cfg = from_namespace(TrainConfig, p.parse_args(
        ["--hidden", "8", "8", "--lr", "1e-3", "--td3-precision", "bf16", "--tweak",
         "--tweak-lr", "1e-5", "--tweak-hidden", "4", "--eval-every", "7", "--run-dir", "d"]))
    assert cfg.td3.hidden == (8, 8) and cfg.td3.lr == 1e-3 and cfg.td3.precision == "bf16"
    assert cfg.tweak and cfg.tweaker.lr == 1e-5 and cfg.tweaker.hidden == (4,)
    assert cfg.run.eval_every == 7 and cfg.run.run_dir == "d"
    assert TrainConfig.flat(**flatten(cfg)) == cfg
