"""``rt deep train``: finite-horizon TD3, optionally with reward tweaking (paper Sec. 5.2)."""

from __future__ import annotations

import json

from rt.deep.train import TrainConfig as Config
from rt.deep.train import train

__all__ = ["Config", "run"]


def run(cfg: Config) -> int:
    """Train, then print the run folder and the final re-evaluation."""
    run_dir = train(cfg)
    final = json.loads((run_dir / "final.json").read_text())
    print(f"run folder: {run_dir}")
    for name in ("best", "last"):
        f = final[name]
        print(f"{name:>4} policy: {f['mean']:.2f} +- {f.get('std', float('nan')):.2f} "
              f"over {f.get('episodes', 0)} episodes")
    return 0
