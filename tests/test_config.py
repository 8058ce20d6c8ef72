"""rt.config: nested config dataclasses flattened onto one command line, and back."""

import argparse
from dataclasses import dataclass, field
from pathlib import Path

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
    from rt.deep.config import TrainConfig

    p = argparse.ArgumentParser(allow_abbrev=False)
    add_dataclass_args(p, TrainConfig)
    cfg = from_namespace(TrainConfig, p.parse_args(
        ["--hidden", "8", "8", "--lr", "1e-3", "--td3-precision", "bf16", "--tweak",
         "--tweak-lr", "1e-5", "--tweak-hidden", "4", "--eval-every", "7", "--run-dir", "d"]))
    assert cfg.td3.hidden == (8, 8) and cfg.td3.lr == 1e-3 and cfg.td3.precision == "bf16"
    assert cfg.tweak and cfg.tweaker.lr == 1e-5 and cfg.tweaker.hidden == (4,)
    assert cfg.run.eval_every == 7 and cfg.run.run_dir == "d"
    assert TrainConfig.flat(**flatten(cfg)) == cfg


def test_help_texts_lose_their_docstring_markup():
    from rt.config import plain_text

    assert plain_text("``name`` of :data:`~rt.tabular.worlds.WORLDS` and") == \
        "name of WORLDS and"
    assert plain_text("see :func:`rt.deep.pairs.draw_pairs` and :py:class:`X`") == \
        "see rt.deep.pairs.draw_pairs and X"
    assert plain_text("two\n    lines") == "two lines"


def test_sections_and_empty_defaults_in_help():
    p = argparse.ArgumentParser(allow_abbrev=False)
    add_dataclass_args(p, Outer)
    out = p.format_help()
    assert "inner (Inner):\n  An inner config." in out
    assert "(default: 4 4)" in out and "(default: off)" in out


# ------------------------------------------------------------------- rt deep train --config
@pytest.fixture
def train_cli(monkeypatch):
    """``rt deep train ARGS`` through rt.cli.main, returning the parsed config (not run)."""
    pytest.importorskip("gymnasium")
    import rt.deep.commands.train as cmd
    from rt.cli import main

    seen = {}
    monkeypatch.setattr(cmd, "run", lambda cfg: seen.setdefault("cfg", cfg) and 0)

    def parse(*argv):
        seen.clear()
        main(["deep", "train", *argv])
        return seen["cfg"]

    return parse


def test_config_file_sets_options_and_the_command_line_overrides_it(train_cli, tmp_path):
    f = tmp_path / "train.toml"
    f.write_text('env = "rt/ContinuousPuddle-v0"\ngamma = 0.5\ntotal-steps = 20_000\n'
                 "tweak = true\nhidden = [64, 64]\ntweak_lr = 1e-5\n"
                 "[tweaker]\nwarmup = 4000\n[run]\neval_every = 2000\n")
    cfg = train_cli("--config", str(f))
    assert (cfg.env, cfg.gamma, cfg.total_steps, cfg.tweak) == \
        ("rt/ContinuousPuddle-v0", 0.5, 20_000, True)
    assert cfg.td3.hidden == (64, 64) and cfg.tweaker.lr == 1e-5
    assert cfg.tweaker.warmup == 4000 and cfg.run.eval_every == 2000
    cfg = train_cli("--gamma", "0.7", f"--config={f}", "--no-tweak", "--hidden", "8")
    assert (cfg.gamma, cfg.tweak, cfg.td3.hidden) == (0.7, False, (8,))  # before or after
    assert cfg.total_steps == 20_000 and cfg.train_config().tweaker.warmup == 4000
    cfg = train_cli("--config", str(f), "--preset", "td3")  # a preset is the command line's
    assert not cfg.tweak and cfg.tweaker.lr == 1e-5


def test_a_study_files_train_table_is_a_config_file(train_cli, tmp_path):
    """The keys of a study file's [train] table are those of --config (flat names)."""
    from rt.config import read_toml

    study = Path(__file__).resolve().parents[1] / "studies" / "testbed.toml"
    if not study.exists():
        pytest.skip("no studies/testbed.toml")
    f = tmp_path / "t.toml"
    f.write_text("".join(f"{k} = {v!r}\n".replace("(", "[").replace(")", "]")
                         for k, v in read_toml(study)["train"].items()))
    cfg = train_cli("--config", str(f))
    assert cfg.total_steps == read_toml(study)["train"]["total_steps"]


@pytest.mark.parametrize("text,message", [
    ("totl_steps = 5\n", r"unknown option 'totl_steps' \(did you mean total_steps\?\)"),
    ("[tweaker]\nlrr = 1.0\n", r"\[tweaker\] has no option 'lrr' \(did you mean lr\?\)"),
    ("[tweakr]\nlr = 1.0\n", r"unknown option 'tweakr' \(did you mean tweaker\?\)"),
    ("total_steps = 2.5\n", r"total_steps=2\.5: expected an integer"),
    ("tweak = 1\n", r"tweak=1: expected true or false"),
    ("gamma = 'x'\n", r"gamma='x': expected a number"),
    ("hidden = 64\n", r"hidden=64: expected a list"),
    ("mode = 'finit'\n", r"mode='finit': expected one of finite, infinite"),
    ("tweak_lr = 1.0\n[tweaker]\nlr = 2.0\n", r"\[tweaker\] lr sets option tweak_lr a second"),
    ("preset = 'rt'\n", r"preset cannot be set here: give --preset NAME on the command line"),
    ("gamma = 0.5\ngamma = 0.6\n", r"is not a TOML file"),
])
def test_a_bad_config_file_is_refused_naming_the_key(train_cli, tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=message) as e:
        train_cli("--config", str(f))
    assert str(f) in str(e.value)


def test_a_missing_config_file_is_named(train_cli, tmp_path):
    with pytest.raises(ValueError, match=r"config='.*nowhere.toml' does not exist"):
        train_cli("--config", str(tmp_path / "nowhere.toml"))
    with pytest.raises(ValueError, match="--config needs a file"):
        train_cli("--config")


def test_a_value_a_config_check_refuses_names_the_field(train_cli, tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("gamma = 1.5\n")
    with pytest.raises(ValueError, match=r"gamma=1\.5, expected 0\.0 <= gamma <= 1\.0"):
        train_cli("--config", str(f))
