"""What importing the tabular core pulls in: never torch; gymnasium only through
``rt.tabular.envs``; the Proposition's LP independent of ``rt.tabular.maxmargin``.

Each check runs in a fresh interpreter (the test session itself has imported everything).
"""

from __future__ import annotations

import subprocess
import sys

CORE = ["rt.tabular", "rt.tabular.mdp", "rt.tabular.solve", "rt.tabular.critical",
        "rt.tabular.surrogate", "rt.tabular.counterexample", "rt.tabular.bounds",
        "rt.tabular.worlds", "rt.tabular.trajectories", "rt.tabular.maxmargin",
        "rt.tabular.modelbased", "rt.tabular.tweak", "rt.tabular.plot", "rt.tabular.figures",
        "rt.tabular.commands.solve", "rt.tabular.commands.critical",
        "rt.tabular.commands.tweak", "rt.tabular.commands.theory",
        "rt.tabular.commands.figures"]


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_importing_the_mdp_does_not_import_gymnasium():
    res = _python("import rt.tabular.mdp, sys; assert 'gymnasium' not in sys.modules")
    assert res.returncode == 0, res.stderr


def test_no_core_module_imports_gymnasium_or_torch():
    code = ";".join(f"import {m}" for m in CORE)
    code += (";import sys;bad = sorted({'gymnasium', 'torch'} & set(sys.modules));"
             "assert not bad, bad")
    res = _python(code)
    assert res.returncode == 0, res.stderr


def test_envs_registers_on_import_and_never_imports_torch():
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'rt/Chain-v0' not in gym.registry\n"
        "import rt.tabular\n"
        "assert 'rt/Chain-v0' not in gym.registry  # the package registers nothing\n"
        "env = gym.make('rt.tabular.envs:rt/Chain-v0', N=5)  # the module-prefixed id\n"
        "assert env.unwrapped.mdp.S == 5\n"
        "from rt.tabular.envs import ENV_IDS\n"
        "assert set(ENV_IDS) <= set(gym.registry)\n"
        "assert gym.make('rt/PuddleWorld-v0').unwrapped.grid.S == 64\n"
        "assert 'torch' not in sys.modules\n"
    )
    res = _python(code)
    assert res.returncode == 0, res.stderr


def test_the_proposition_lp_is_independent_of_maxmargin():
    res = _python("import rt.tabular.counterexample, sys; "
                  "assert 'rt.tabular.maxmargin' not in sys.modules")
    assert res.returncode == 0, res.stderr


def test_the_tabular_commands_help_does_not_import_cvxpy():
    """cvxpy (about 0.7 s to import) is loaded on first use (rt.tabular.lazy): `rt tabular
    CMD --help` and building the commands' configs never execute it; a solve does."""
    code = ("import sys, contextlib, io\n"
            "from rt.cli import main\n"
            "for cmd in ('tweak', 'existence', 'theory', 'tweak-study', 'tweak-random'):\n"
            "    with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
            "        main(['tabular', cmd, '--help'])\n"
            "import types\n"
            "m = sys.modules.get('cvxpy')  # type() does not execute a lazy module\n"
            "print('executed' if type(m) is types.ModuleType else 'not executed')\n"
            "import rt.tabular.maxmargin as mm\n"
            "mm.cp.Variable(2)\n"
            "print(type(sys.modules['cvxpy']) is types.ModuleType)\n")
    r = _python(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["not", "executed", "True"]
