"""Hand-written reference policies: what a score means without learning.

:func:`hopper_standing` holds Hopper's three joints at angle zero with a PD law,
``a = clip(-5 q - 0.5 qdot, -1, 1)``. On Hopper-v5 it stays healthy for all 1000 steps and
collects about 1000 (the healthy reward is 1 a step) while moving less than 0.02 m: a return
near 1000 is therefore consistent with standing still (``docs/results.md``, issue "Deep reward
tweaking, measured rather than assumed"). :func:`rollout` evaluates any such policy with the
diagnostics of ``evals.csv`` (return, length, forward distance).

Regenerate the numbers quoted in ``docs/results.md``::

    python -m rt.deep.baselines --episodes 10
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["hopper_standing", "rollout", "Rollouts"]


def hopper_standing(obs: np.ndarray, kp: float = 5.0, kd: float = 0.5) -> np.ndarray:
    """PD control of Hopper's joints to zero angle.

    Parameters
    ----------
    obs : (11,) Hopper-v5 observation: ``qpos[1:]`` (z, torso angle, thigh, leg, foot) then
        ``qvel`` (6); the joint angles are ``obs[2:5]``, their velocities ``obs[8:11]``.
    kp, kd : proportional and derivative gains.

    Returns
    -------
    (3,) torques in the action space ``[-1, 1]^3``.
    """
    obs = np.asarray(obs, dtype=np.float64)
    if obs.shape != (11,):
        raise ValueError(f"obs has shape {obs.shape}, expected (11,) (Hopper-v5)")
    return np.clip(-kp * obs[2:5] - kd * obs[8:11], -1.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class Rollouts:
    """Per-episode results, each ``(n_episodes,)``: true return, length, forward distance
    (final minus initial ``info["x_position"]``; NaN where the env reports none)."""

    returns: np.ndarray
    lengths: np.ndarray
    distances: np.ndarray


def rollout(env_id: str, policy: Callable[[np.ndarray], np.ndarray],
            seeds: list[int]) -> Rollouts:
    """Episodes of ``policy`` in ``gymnasium.make(env_id)``, one per reset seed."""
    import gymnasium as gym

    if not seeds:
        raise ValueError("seeds is empty: pass at least one reset seed")
    env = gym.make(env_id)
    n = len(seeds)
    out = Rollouts(np.empty(n), np.empty(n), np.full(n, np.nan))
    for i, s in enumerate(seeds):
        obs, info = env.reset(seed=int(s))
        x0, total, length, done = info.get("x_position"), 0.0, 0, False
        while not done:
            obs, r, terminated, truncated, info = env.step(policy(obs))
            total, length, done = total + float(r), length + 1, terminated or truncated
        out.returns[i], out.lengths[i] = total, length
        if x0 is not None and info.get("x_position") is not None:
            out.distances[i] = float(info["x_position"]) - float(x0)
    env.close()
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Hopper-v5 under the standing PD controller")
    p.add_argument("--episodes", type=int, default=10)
    args = p.parse_args(argv)
    ro = rollout("Hopper-v5", hopper_standing, list(range(args.episodes)))
    print(f"standing PD controller, Hopper-v5, {args.episodes} episodes (reset seeds 0..):")
    print(f"  return {ro.returns.mean():.1f} +- {ro.returns.std():.1f} "
          f"(min {ro.returns.min():.1f}, max {ro.returns.max():.1f}), length "
          f"{ro.lengths.mean():.0f}, forward distance {ro.distances.mean():+.4f} m "
          f"(max |.| {np.abs(ro.distances).max():.4f} m)")


if __name__ == "__main__":
    main()
