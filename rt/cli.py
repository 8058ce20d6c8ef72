"""The ``rt`` command: ``rt tabular ...``, ``rt deep ...``, ``rt demo``.

Every sub-command is a module with a ``Config`` dataclass and a ``run(cfg)`` function,
registered in :data:`COMMANDS` as ``group -> name -> (module, one-line help)``. Modules are
imported only when their command runs, so ``rt tabular`` never imports torch; a deep
command's module imports torch only in ``run`` (``--help`` stays fast). Optional hooks of a
module: ``expand_argv(argv)`` rewrites the arguments first (``rt deep train --preset``),
``file_defaults(argv)`` gives option defaults read from a file (``rt deep train --config``).
An unknown command, option or choice is a usage error that names the closest known one
("did you mean ...?").

:func:`main` is the Python entry (errors propagate as exceptions); :func:`console_main` is
the ``rt`` program: a ``ValueError`` (bad input) becomes one line ``rt: error: ...`` and exit
status 2, an ``OSError`` (a full disk, say) one line and status 1, a closed pipe
(``rt ... | head``) a quiet exit with status 141 (as a process killed by SIGPIPE). Set
``RT_TRACEBACK=1`` to see the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

from rt.config import add_dataclass_args, did_you_mean, from_namespace, plain_text

COMMANDS: dict[str, dict[str, tuple[str, str]]] = {
    "tabular": {
        "solve": ("rt.tabular.commands.solve", "solve a world exactly and print v_1^{pi_gamma}"),
        "figures": ("rt.tabular.commands.figures",
                    "write the paper's tabular figures (PNG, PDF or SVG)"),
        "critical": ("rt.tabular.commands.critical", "exact gamma_crit and the good discounts"),
        "theory": ("rt.tabular.commands.theory", "check Sec. 3's theorems on the paper's examples"),
        "tweak": ("rt.tabular.commands.tweak", "Algorithm 1: learn r~ from ranked trajectories"),
        "existence": ("rt.tabular.commands.existence", "exact LP: does a stationary r~ exist?"),
        "tweak-study": ("rt.tabular.commands.tweak_study",
                        "Algorithm 1 over gammas x parametrizations x losses x seeds"),
        "tweak-random": ("rt.tabular.commands.tweak_random",
                         "Algorithm 1 on seeded random MDPs below their gamma_crit"),
    },
    "deep": {
        "train": ("rt.deep.commands.train", "finite-horizon TD3 with optional reward tweaking"),
        "sweep": ("rt.deep.commands.sweep",
                  "rt deep train over a grid of any options x seeds, locally or on Ray"),
        "report": ("rt.deep.commands.report",
                   "the paper's table and figure of a study: IQM, 95% CIs, return vs gamma"),
        "compare": ("rt.deep.commands.compare", "learning curves and a table of run folders"),
        "eval": ("rt.deep.commands.eval", "roll out a run's best or last policy; --video"),
        "migrate": ("rt.deep.commands.migrate",
                    "rewrite run folders of earlier versions in place into the current layout"),
    },
    "": {
        "demo": ("rt.demo", "run the main job: tabular report and figures under results/"),
    },
}


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose "invalid choice" errors (a command, ``--mode``'s values)
    name the closest choice."""

    def error(self, message: str):  # type: ignore[override]
        m = re.search(r"invalid choice: '([^']*)'", message)
        if m:
            choices = {str(c) for a in self._actions if a.choices for c in a.choices}
            message = message.replace(m[0], m[0] + did_you_mean(m[1], sorted(choices)), 1)
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rt", description=plain_text(__doc__.splitlines()[0]),
                     allow_abbrev=False)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    top = parser.add_subparsers(dest="group", required=True, metavar="COMMAND")
    for group, cmds in COMMANDS.items():
        if group == "":
            sub = top
        else:
            gp = top.add_parser(group, help=f"{group} sub-commands", allow_abbrev=False)
            sub = gp.add_subparsers(dest="command", required=True, metavar="COMMAND")
        for name, (module, help_) in cmds.items():
            text = help_.replace("%", "%%")  # argparse %-formats help and descriptions
            p = sub.add_parser(name, help=text, description=text, allow_abbrev=False)
            p.set_defaults(_module=module)
    return parser


def _version() -> str:
    """The installed distribution's version (``reward-tweaking``), or ``unknown``."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("reward-tweaking")
    except PackageNotFoundError:  # pragma: no cover - run from a checkout without install
        return "unknown (not installed)"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    # Two-phase parse: find the command's module, add its dataclass options, then parse.
    module_name = _find_module(argv)
    if module_name is None:
        parser.parse_args(argv)  # prints usage / help and exits
        return 2
    module = importlib.import_module(module_name)
    if hasattr(module, "expand_argv"):  # e.g. rt deep train --preset NAME
        argv = list(module.expand_argv(argv))
    sub = _subparser_for(parser, argv)
    add_dataclass_args(sub, module.Config)
    if hasattr(module, "file_defaults") and "-h" not in argv and "--help" not in argv:
        sub.set_defaults(**module.file_defaults(argv))  # e.g. rt deep train --config FILE
    argv = _glue_string_values(sub, argv)
    ns, extra = parser.parse_known_args(argv)
    if extra:
        sub.error(_unrecognized(sub, extra))
    cfg = from_namespace(module.Config, ns)
    result = module.run(cfg)
    return int(result) if isinstance(result, int) else 0


def _glue_string_values(sub: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``--opt VALUE`` -> ``--opt=VALUE`` for single-valued string options, so that a value
    that starts with a dash but is none of this command's options
    (``--train-args "--td3-compile"``) is not read as an option."""
    takes_string = {opt for a in sub._actions if a.type is str and a.nargs is None
                    for opt in a.option_strings}
    known = {opt.split("=")[0] for a in sub._actions for opt in a.option_strings}
    out: list[str] = []
    i = 0
    while i < len(argv):
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if (argv[i] in takes_string and nxt.startswith("-")
                and nxt.split("=")[0].split()[0] not in known):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _unrecognized(sub: argparse.ArgumentParser, extra: list[str]) -> str:
    """argparse's "unrecognized arguments" message, with the option closest to the first
    unknown one (``--totl-steps`` -> ``--total-steps``)."""
    known = [opt for a in sub._actions for opt in a.option_strings if opt.startswith("--")]
    hint = next((did_you_mean(tok.split("=")[0], known) for tok in extra
                 if tok.startswith("--")), "")
    return f"unrecognized arguments: {' '.join(extra)}{hint}"


def _find_module(argv: list[str]) -> str | None:
    if not argv:
        return None
    if argv[0] in COMMANDS[""]:
        return COMMANDS[""][argv[0]][0]
    if argv[0] in COMMANDS and len(argv) > 1 and argv[1] in COMMANDS[argv[0]]:
        return COMMANDS[argv[0]][argv[1]][0]
    return None


def _subparser_for(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.ArgumentParser:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    p = action.choices[argv[0]]
    if argv[0] in COMMANDS[""]:
        return p
    action = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[argv[1]]


def console_main(argv: list[str] | None = None) -> int:
    """The ``rt`` program: :func:`main` with one-line errors (see the module docstring)."""
    if os.environ.get("RT_TRACEBACK"):
        return main(argv)
    try:
        return main(argv)
    except BrokenPipeError:
        # the reader of our stdout went away: point stdout at /dev/null so that the
        # interpreter's final flush does not raise again, and exit as SIGPIPE would
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except ValueError as e:
        print(f"rt: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except MemoryError as e:
        print(f"rt: error: out of memory ({_one_line(e)}): lower the sizes asked for",
              file=sys.stderr)
        return 1
    except OSError as e:
        # our own OSErrors carry the whole message in strerror ("[Errno 28]" left out)
        text = e.strerror if e.strerror and e.filename is None else str(e)
        print(f"rt: error: {' '.join(text.split())}", file=sys.stderr)
        return 1
    except RuntimeError as e:
        if not type(e).__module__.startswith("rt."):
            raise  # not ours (a bug, or a library's): the traceback
        # rt's own (rt.tabular.maxmargin.MaxMarginError: a solver gave no solution)
        print(f"rt: error: {type(e).__name__}: {_one_line(e)}", file=sys.stderr)
        return 1


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text or type(e).__name__


if __name__ == "__main__":
    raise SystemExit(console_main())
