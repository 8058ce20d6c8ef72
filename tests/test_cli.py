"""The ``rt`` command: every sub-command has --help; the tabular half never imports torch."""

import subprocess
import sys

import pytest

from rt.cli import COMMANDS, main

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
