"""Stable-Baselines3's TD3 on Hopper-v5 with the TD3 paper's settings, as a learning peer.

Writes ``<out>/evals.csv`` (step, return_mean, return_std: 10 deterministic episodes every
5k steps, as ``rt deep train``) so that ``rt deep compare`` can put it next to our runs.
SB3 bootstraps at the time limit (our ``--mode infinite``). One torch thread.

    python benchmarks/sb3_td3_hopper.py --seed 0 --steps 100000 \
        --out runs/sb3-check/sb3-td3-infinite-s0
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import torch

MISSING = ('Stable-Baselines3 is not installed: pip install -e ".[bench]" '
           "(from the repository root)")


def make_td3(env, *, buffer_size: int, learning_starts: int, seed: int):
    """Stable-Baselines3's TD3 with the TD3 paper's settings (those of ``rt deep train``):
    lr 3e-4, batch 256, tau 0.005, gamma 0.99, one update per step, policy delay 2, target
    noise 0.2 clipped at 0.5, exploration noise 0.1, 256-256 networks, CPU."""
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    k = env.action_space.shape[0]
    return TD3("MlpPolicy", env, learning_rate=3e-4, buffer_size=buffer_size,
               learning_starts=learning_starts, batch_size=256, tau=0.005, gamma=0.99,
               train_freq=1, gradient_steps=1, policy_delay=2, target_policy_noise=0.2,
               target_noise_clip=0.5,
               action_noise=NormalActionNoise(np.zeros(k), 0.1 * np.ones(k)),
               policy_kwargs={"net_arch": [256, 256]}, device="cpu", seed=seed, verbose=0)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--eval-every", type=int, default=5000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--out", default="runs/sb3-check/sb3-td3-infinite-s0")
    args = p.parse_args()
    try:
        from stable_baselines3.common.callbacks import BaseCallback
    except ModuleNotFoundError:
        print(MISSING, file=sys.stderr)
        return 2
    import gymnasium as gym

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env, eval_env = gym.make("Hopper-v5"), gym.make("Hopper-v5")
    model = make_td3(env, buffer_size=1_000_000, learning_starts=25_000, seed=args.seed)
    rows: list[tuple[int, float, float]] = []

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % args.eval_every == 0:
                rets = []
                for i in range(args.eval_episodes):
                    obs, _ = eval_env.reset(seed=10_000 + i)
                    done, total = False, 0.0
                    while not done:
                        action, _ = model.predict(obs, deterministic=True)
                        obs, r, terminated, truncated, _ = eval_env.step(action)
                        total += float(r)
                        done = terminated or truncated
                    rets.append(total)
                rows.append((self.num_timesteps, float(np.mean(rets)), float(np.std(rets))))
                with (out / "evals.csv").open("w", newline="") as f:
                    w = csv.writer(f)
                    w.writerow(["step", "return_mean", "return_std"])
                    w.writerows(rows)
                print(f"step {self.num_timesteps}: return {rows[-1][1]:.1f}", flush=True)
            return True

    model.learn(args.steps, callback=Evaluate())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
