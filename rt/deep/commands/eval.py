"""``rt deep eval``: roll out a run's best or last policy and print its returns.

Deterministic episodes (the actor without noise), the true reward of the env. Episode ``i``
resets with seed ``rt.deep.train.eval_seeds(S, N, final=True, scheme)[i]``: with ``S`` the
run's own seed (the default), ``N`` its ``final_episodes`` and the run's own seeding scheme
(``config.json``'s ``eval_seeding``) these are the episodes of ``final.json``.
``--video FOLDER`` records every episode with gymnasium's ``RecordVideo`` (needs
``moviepy`` and an offscreen renderer, e.g. ``MUJOCO_GL=egl`` or ``osmesa``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rt.config import MAX_EPISODES, MAX_SEED, check_int
from rt.deep import runs
from rt.deep.load import WHICH, Run, load_run

__all__ = ["Config", "evaluate_run", "run"]


@dataclass
class Config:
    run: str = field(default="", metadata={"help": "the run folder"})
    which: str = field(default="best", metadata={
        "help": "best (best_actor.pt) or last (last_actor.pt, else checkpoint.pt) policy",
        "choices": WHICH})
    episodes: int = field(default=10, metadata={
        "help": f"episodes to roll out (1 to {MAX_EPISODES:,})"})
    seed: int = field(default=-1, metadata={
        "help": "seed S of the reset seeds eval_seeds(S, N, final=True) (-1: the run's seed; "
                f"else 0 to {MAX_SEED}, the seeds a run can have)"})
    video: str = field(default="", metadata={
        "help": "folder to write one video per episode to ('' = none)"})


def check_video(env_id: str, mode: str):
    """The env of ``env_id`` with ``render_mode="rgb_array"``, checked to render a frame.

    Raises ``ValueError`` naming what is missing: the env's rgb_array rendering, ``moviepy``,
    or an offscreen OpenGL context for MuJoCo (``MUJOCO_GL``).
    """
    import importlib.util
    import os

    import gymnasium as gym

    from rt.deep.envs import make_env

    probe = gym.make(env_id)
    render_modes = probe.unwrapped.metadata.get("render_modes", [])
    probe.close()
    if "rgb_array" not in render_modes:
        raise ValueError(f"--video: env {env_id!r} has no rgb_array render mode")
    if importlib.util.find_spec("moviepy") is None:
        raise ValueError("--video needs moviepy for gymnasium's RecordVideo: pip install "
                         "moviepy")
    env = make_env(env_id, mode, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
    except Exception as e:  # noqa: BLE001 - MuJoCo raises its own FatalError types
        env.close()
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else ""
        gl = os.environ.get("MUJOCO_GL", "unset")
        raise ValueError(f"--video: no offscreen renderer (MUJOCO_GL={gl}; {type(e).__name__}: "
                         f"{first}): set MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (install "
                         "libosmesa6) and retry") from None
    if frame is None:
        env.close()
        raise ValueError(f"--video: env {env_id!r} rendered no frame")
    return env


def evaluate_run(run: Run, seeds: list[int], video: str = "") -> dict:
    """Roll out ``run.policy`` once per reset seed (:func:`rt.deep.train.evaluate_episodes`,
    the evaluation of training).

    Returns
    -------
    dict with ``returns``, ``lengths``, ``distances`` (``(N,)`` arrays; ``distances``: final
    minus initial ``info["x_position"]``, NaN where the env has none) and ``mean``, ``std``,
    ``min``, ``max`` of the returns, ``length`` and ``distance`` (their means).
    """
    from rt.deep.envs import make_env
    from rt.deep.train import evaluate_episodes

    cfg = run.config
    if video:
        from gymnasium.wrappers import RecordVideo

        env = RecordVideo(check_video(cfg.env, cfg.mode), video, episode_trigger=lambda e: True,
                          name_prefix=f"{run.path.name}-{run.which}", disable_logger=True)
    else:
        env = make_env(cfg.env, cfg.mode)
    try:
        ep = evaluate_episodes(run.policy.actor, env, run.policy.scale, seeds)
    finally:
        env.close()
    return {"returns": ep.returns, "lengths": ep.lengths, "distances": ep.distances,
            "mean": float(ep.returns.mean()), "std": float(ep.returns.std()),
            "min": float(ep.returns.min()), "max": float(ep.returns.max()),
            "length": float(ep.lengths.mean()), "distance": float(ep.distances.mean())}


def check(cfg: Config) -> None:
    """``ValueError`` naming the option and its value, before the run folder is read.

    ``episodes`` is at most :data:`rt.config.MAX_EPISODES` (10**6, the bound of ``rt deep
    train``'s ``eval_episodes`` / ``final_episodes``): its reset seeds and per-episode
    numbers take a few tens of MB, the roll-outs already days on a MuJoCo env, and up to
    10**6 < 2**20 (the slots per seed and purpose of :func:`rt.deep.train.eval_seeds`) the
    episodes of two different seeds S never share a reset seed; ``2**62`` episodes asked
    for a list of 2**62 reset seeds (out of memory). ``seed`` is -1 or a run seed (0 to
    :data:`rt.config.MAX_SEED`, the bound of ``rt deep train --seed``).
    """
    if not cfg.run:
        raise ValueError("run is empty: pass a run folder, e.g. --run runs/<name>")
    check_int("episodes", cfg.episodes, 1, MAX_EPISODES)
    check_int("seed", cfg.seed, -1, MAX_SEED)


def run(cfg: Config) -> int:
    """Load the run, roll out ``--episodes`` episodes, print the numbers."""
    from rt.deep.train import eval_seeds

    check(cfg)
    loaded = load_run(cfg.run, cfg.which)
    seed = loaded.config.seed if cfg.seed == -1 else cfg.seed
    scheme = runs.read_eval_seeding(loaded.path)  # the run's own (1 for older runs)
    seeds = eval_seeds(seed, cfg.episodes, final=True, scheme=scheme)
    out = evaluate_run(loaded, seeds, cfg.video)
    dist = "" if math.isnan(out["distance"]) else f"{out['distance']:.4f}"
    print(f"run: {loaded.path} ({cfg.which} policy, step {loaded.step}; {loaded.config.env})")
    print(f"episodes: {cfg.episodes} (reset seeds eval_seeds({seed}, {cfg.episodes}, "
          f"final=True, scheme={scheme}))")
    print(f"{'mean':>8} {'std':>10} {'min':>10} {'max':>10} {'length':>8} {'distance':>9}")
    print(f"{out['mean']:>8.4f} {out['std']:>10.4f} {out['min']:>10.4f} {out['max']:>10.4f} "
          f"{out['length']:>8.1f} {dist:>9}")
    if cfg.video:
        print(f"videos: {cfg.video}")
    return 0
