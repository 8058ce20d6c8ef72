"""``rt deep eval``: roll out a run's best or last policy and print its returns.

Deterministic episodes (the actor without noise), the true reward of the env. Episode ``i``
resets with seed ``rt.deep.train.eval_seeds(S, N, final=True)[i]``: with ``S`` the run's
own seed (the default) and ``N`` its ``final_episodes`` these are the episodes of
``final.json``. ``--video FOLDER`` records every episode with gymnasium's ``RecordVideo``
(needs ``moviepy`` and an offscreen renderer, e.g. ``MUJOCO_GL=egl`` or ``osmesa``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rt.deep.load import WHICH, Run, load_run

__all__ = ["Config", "evaluate_run", "run"]


@dataclass
class Config:
    run: str = field(default="", metadata={"help": "the run folder"})
    which: str = field(default="best", metadata={
        "help": "best (best_actor.pt) or last (last_actor.pt, else checkpoint.pt) policy",
        "choices": WHICH})
    episodes: int = field(default=10, metadata={"help": "episodes to roll out"})
    seed: int = field(default=-1, metadata={
        "help": "seed S of the reset seeds eval_seeds(S, N, final=True) (-1: the run's seed)"})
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


def run(cfg: Config) -> int:
    """Load the run, roll out ``--episodes`` episodes, print the numbers."""
    from rt.deep.train import eval_seeds

    if not cfg.run:
        raise ValueError("run is empty: pass a run folder, e.g. --run runs/<name>")
    if cfg.episodes < 1:
        raise ValueError(f"episodes={cfg.episodes}, expected >= 1")
    if cfg.seed < -1:
        raise ValueError(f"seed={cfg.seed}, expected >= 0 (or -1: the run's seed)")
    loaded = load_run(cfg.run, cfg.which)
    seed = loaded.config.seed if cfg.seed == -1 else cfg.seed
    seeds = eval_seeds(seed, cfg.episodes, final=True)
    out = evaluate_run(loaded, seeds, cfg.video)
    dist = "" if math.isnan(out["distance"]) else f"{out['distance']:.4f}"
    print(f"run: {loaded.path} ({cfg.which} policy, step {loaded.step}; {loaded.config.env})")
    print(f"episodes: {cfg.episodes} (reset seeds eval_seeds({seed}, {cfg.episodes}, "
          "final=True))")
    print(f"{'mean':>8} {'std':>10} {'min':>10} {'max':>10} {'length':>8} {'distance':>9}")
    print(f"{out['mean']:>8.4f} {out['std']:>10.4f} {out['min']:>10.4f} {out['max']:>10.4f} "
          f"{out['length']:>8.1f} {dist:>9}")
    if cfg.video:
        print(f"videos: {cfg.video}")
    return 0
