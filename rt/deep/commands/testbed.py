"""``rt deep testbed``: TD3 with a small gamma on the continuous puddle, with and without r~.

gamma = 0.5 is below the testbed's gamma_crit = 1/sqrt(2) (see :mod:`rt.deep.envs`): the
gamma-optimal policy enters the puddle and stays there (total -50); the optimal total is -4.5.
For each seed it trains plain finite-horizon TD3 and TD3 with reward tweaking, and prints the
final re-evaluation of the last policy and of the best checkpoint (the env is deterministic,
so the episodes of a deterministic policy are identical) and the wall time. Small networks
(64-64 TD3, 64-64 tweaker, 64 segments of up to 50 states): one run takes 1-3 minutes on one
core. Results for seeds 0-4 are in ``docs/results.md``.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

#: The testbed settings shared by every run (see the module docstring).
SETTINGS = dict(total_steps=20_000, start_steps=2000, eval_every=2000, eval_episodes=1,
                final_episodes=5, hidden=(64, 64), batch_size=128, tweak_hidden=(64, 64),
                tweak_segments=64, tweak_max_len=50, tweak_pairs=1024, tweak_warmup=4000,
                checkpoint_every=100_000)


@dataclass
class Config:
    seeds: tuple[int, ...] = field(default=(0,), metadata={"help": "seeds to run"})
    gamma: float = field(default=0.5, metadata={"help": "discount of the agent"})
    total_steps: int = field(default=20_000, metadata={"help": "environment steps per run"})
    out: str = field(default="runs/puddle-testbed", metadata={"help": "folder for the run folders"})
    progress: bool = field(default=False, metadata={"help": "show a progress bar per run"})


def run(cfg: Config) -> int:
    """Train both agents per seed and print their totals; returns 0."""
    import torch

    from rt.deep import runs
    from rt.deep.envs import PUDDLE_ID
    from rt.deep.train import TrainConfig, finished, train

    torch.set_num_threads(1)
    print(f"continuous puddle, gamma = {cfg.gamma}: optimal total -4.5, puddle-staying -50")
    print(f"{'seed':>4} {'agent':<16} {'last':>8} {'best':>8} {'wall (s)':>9}")
    for seed in cfg.seeds:
        for tweak in (False, True):
            run_dir = Path(cfg.out) / runs.run_name(cfg.gamma, tweak, seed)
            t0 = time.perf_counter()
            if not finished(run_dir):  # a finished run is reported, an unfinished one redone
                shutil.rmtree(run_dir, ignore_errors=True)
                tc = TrainConfig.flat(**{**SETTINGS, "total_steps": cfg.total_steps},
                                      env=PUDDLE_ID, gamma=cfg.gamma, seed=seed, tweak=tweak,
                                      run_dir=str(run_dir), progress=cfg.progress)
                train(tc)
                if not finished(run_dir):  # stopped by a signal: checkpointed, say so
                    return 0
            wall = time.perf_counter() - t0
            final = runs.read_json(run_dir / runs.FINAL)
            label = "TD3 + tweaking" if tweak else "TD3"
            print(f"{seed:>4} {label:<16} {final['last']['mean']:>8.2f} "
                  f"{final['best']['mean']:>8.2f} {wall:>9.0f}", flush=True)
    return 0
