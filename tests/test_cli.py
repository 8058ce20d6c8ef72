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
