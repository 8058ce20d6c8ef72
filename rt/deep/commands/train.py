"""``rt deep train``: finite-horizon TD3, optionally with reward tweaking (paper Sec. 5.2).

``--preset NAME`` applies a named method (:mod:`rt.deep.presets`, e.g. ``td3``, ``rt``) where it
stands on the command line; options after it override it.
"""

from __future__ import annotations

from rt.deep import runs
from rt.deep.train import TrainConfig as Config
from rt.deep.train import finished, train

__all__ = ["Config", "expand_argv", "run"]


def expand_argv(argv: list[str]) -> list[str]:
    """``--preset NAME`` (or ``--preset=NAME``) replaced in place by the options of the method
    preset ``NAME`` (:data:`rt.deep.presets.PRESETS`): options typed after it override it.
    ``ValueError`` naming an unknown preset or a missing name."""
    from rt.deep.presets import preset_argv

    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--preset" or tok.startswith("--preset="):
            if tok == "--preset":
                if i + 1 >= len(argv) or argv[i + 1].startswith("-"):
                    raise ValueError("--preset needs a name, e.g. --preset rt")
                name, i = argv[i + 1], i + 2
            else:
                name, i = tok.split("=", 1)[1], i + 1
            out += preset_argv(name)
        else:
            out.append(tok)
            i += 1
    return out


def run(cfg: Config) -> int:
    """Train, then print the run folder and the final re-evaluation.

    Returns 0 also when a signal stopped the run after a checkpoint (the resume command was
    printed): the job did what it was asked, nothing is lost.
    """
    run_dir = train(cfg)
    print(f"run folder: {run_dir}")
    if not finished(run_dir):
        print("stopped before the end (checkpoint written); see the resume command above")
        return 0
    final = runs.read_final(run_dir / runs.FINAL)
    for name in ("best", "last"):
        f = final[name]
        print(f"{name:>4} policy: {f['mean']:.2f} +- {f.get('std', float('nan')):.2f} "
              f"over {f.get('episodes', 0)} episodes")
    return 0
