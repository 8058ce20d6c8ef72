"""The ``rt`` command: every sub-command has --help (plain text, every default shown, main
options first, no torch imported); unknown commands and options name the closest known one;
the tabular half never imports torch."""

import argparse
import re
import subprocess
import sys

import pytest

from rt.cli import COMMANDS, build_parser, main

ALL = [(g, n) for g, cmds in COMMANDS.items() for n in cmds]


@pytest.mark.parametrize("group,name", ALL, ids=[f"{g or 'rt'}-{n}" for g, n in ALL])
def test_every_command_has_help_with_its_options(group, name, capsys):
    argv = ([group] if group else []) + [name, "--help"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "usage: rt" in out and "--" in out.split("options:")[1]


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["tabular", "no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_tabular_core_never_imports_torch():
    mods = ["rt.tabular", "rt.tabular.mdp", "rt.tabular.solve", "rt.tabular.critical",
            "rt.tabular.surrogate", "rt.tabular.counterexample", "rt.tabular.bounds",
            "rt.tabular.worlds", "rt.tabular.envs", "rt.tabular.trajectories",
            "rt.tabular.maxmargin", "rt.tabular.modelbased", "rt.tabular.tweak",
            "rt.tabular.tweak_study", "rt.tabular.existence",
            "rt.tabular.plot", "rt.tabular.figures", "rt.cli"]
    code = ";".join(f"import {m}" for m in mods)
    code += ";import sys;assert 'torch' not in sys.modules, 'torch was imported'"
    subprocess.run([sys.executable, "-c", code], check=True)



@pytest.mark.parametrize("argv", [[], *([g] for g in COMMANDS if g)],
                         ids=lambda a: " ".join(a) or "rt")
def test_every_group_help_page_prints(argv, capsys):
    """``rt deep --help`` crashed (`unsupported format character 'C'`: a bare % in "95%
    CIs"); the top page and every group's page must print and exit 0."""
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: rt")
    if argv == ["deep"]:
        assert "95% CIs" in out


def test_on_off_flags_show_their_default(capsys):
    with pytest.raises(SystemExit):
        main(["deep", "train", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "learn r~ and use it in the critic target (default: off)" in out
    assert "show a tqdm progress bar (default: on)" in out


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.startswith("rt 0.")


#: Docstring markup that --help must not show.
MARKUP = re.compile(r"``|:(data|func|class|meth|mod|attr):")


def _help(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("group,name", ALL, ids=[f"{g or 'rt'}-{n}" for g, n in ALL])
def test_help_is_plain_text_with_every_default(group, name, capsys):
    """No docstring markup (``name``, :data:`x`) in any help page, and every option's help
    ends with its default (on / off for a flag)."""
    argv = ([group] if group else []) + [name]
    out = _help(argv, capsys)
    assert not MARKUP.search(out), MARKUP.search(out)[0]
    import importlib

    from rt.config import add_dataclass_args

    parser = argparse.ArgumentParser()
    add_dataclass_args(parser, importlib.import_module(COMMANDS[group][name][0]).Config)
    for action in parser._actions:
        if action.dest != "help":
            assert re.search(r"\(default: [^)]+\)$", action.help), (action.dest, action.help)


@pytest.mark.parametrize("argv", [[], *([g] for g in COMMANDS if g)],
                         ids=lambda a: " ".join(a) or "rt")
def test_group_pages_are_plain_text(argv, capsys):
    assert not MARKUP.search(_help(argv, capsys))


def test_train_help_shows_the_main_options_first(capsys):
    out = _help(["deep", "train"], capsys)
    usage, options = out.split("\n\n", 1)[0], out.split("options:", 1)[1]
    flags = re.findall(r"^  (--[a-z-]+)", options, re.M)
    assert flags[:8] == ["--env", "--gamma", "--total-steps", "--seed", "--preset", "--tweak",
                         "--run-dir", "--config"]
    assert usage.rstrip().endswith("[OPTION ...]") and "--tweak-lr" not in usage
    assert "other options:" in out and "--td3-precision" in out  # the rest, in sections
    assert "(default: runs/<env>-<td3|rt>-g<gamma>" in " ".join(out.split())
    assert "5%%" not in out  # a %% of a help text was shown doubled


@pytest.mark.parametrize("group,name", [("deep", n) for n in COMMANDS["deep"]])
def test_deep_help_does_not_import_torch(group, name):
    """``rt deep train --help`` took 3.3 s, most of it importing torch to read a config."""
    code = ("import sys\nfrom rt.cli import main\n"
            f"try:\n    main([{group!r}, {name!r}, '--help'])\nexcept SystemExit:\n    pass\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_an_unknown_option_names_the_closest_one(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["deep", "train", "--totl-steps", "5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments: --totl-steps 5 (did you mean --total-steps?)" in err
    assert err.startswith("usage: rt deep train")
    with pytest.raises(SystemExit):
        main(["tabular", "solve", "--gama=0.5"])
    assert "(did you mean --gamma?)" in capsys.readouterr().err


def test_an_unknown_command_or_choice_names_the_closest_one(capsys):
    for argv, hint in ((["deep", "trian"], "did you mean train?"),
                       (["tabular", "critcal"], "did you mean critical?"),
                       (["deeep"], "did you mean deep?"),
                       (["deep", "train", "--mode", "finit"], "did you mean finite?")):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "invalid choice" in err and hint in err, (argv, err)
    with pytest.raises(SystemExit):
        main(["deep", "zzzz"])
    assert "did you mean" not in capsys.readouterr().err  # nothing close: no guess


def test_the_parser_of_every_group_suggests(capsys):
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["tabular", "tweek"])
    assert "did you mean tweak?" in capsys.readouterr().err


def test_the_readme_quickstart_parses(monkeypatch):
    """Each ``rt`` line of the README's quickstart is a valid command line (run replaced)."""
    import importlib
    import shlex
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    if "**Quickstart" not in readme:
        pytest.skip("no quickstart in the README")
    block = re.search(r"\*\*Quickstart.*?```bash\n(.*?)```", readme, re.S).group(1)
    lines = [line.split("#")[0].strip() for line in block.splitlines()]
    commands = [shlex.split(line)[1:] for line in lines if line.startswith("rt ")]
    assert len(commands) >= 3
    for argv in commands:
        module = importlib.import_module(COMMANDS[argv[0]][argv[1]][0])
        seen = []
        monkeypatch.setattr(module, "run", lambda cfg, seen=seen: seen.append(cfg) or 0)
        assert main(argv) == 0 and seen, argv
