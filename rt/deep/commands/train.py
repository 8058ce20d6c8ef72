"""``rt deep train``: finite-horizon TD3, optionally with reward tweaking (paper Sec. 5.2)."""

from __future__ import annotations

from rt.deep import runs
from rt.deep.train import TrainConfig as Config
from rt.deep.train import finished, train

__all__ = ["Config", "run"]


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
    final = runs.read_json(run_dir / runs.FINAL)
    for name in ("best", "last"):
        f = final[name]
        print(f"{name:>4} policy: {f['mean']:.2f} +- {f.get('std', float('nan')):.2f} "
              f"over {f.get('episodes', 0)} episodes")
    return 0
