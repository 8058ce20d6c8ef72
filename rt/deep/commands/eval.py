"""``rt deep eval``: roll out a run's best or last policy and print its returns.

Deterministic episodes (the actor without noise), the true reward of the env. Episode ``i``
resets with seed ``rt.deep.train.eval_seeds(S, N, final=True, scheme)[i]``: with ``S`` the
run's own seed (the default), ``N`` its ``final_episodes`` and the run's own seeding scheme
(``config.json``'s ``eval_seeding``) these are the episodes of ``final.json``.
``--video FOLDER`` records every episode (:class:`rt.deep.video.RecordEpisodes`), one
``<run>-<which>-episode-<i>.mp4`` per episode (the reset frame and one frame per step). It
needs the ``video`` extra (``pip install -e ".[video]"``: ``imageio-ffmpeg``) and an env
with an ``rgb_array`` render mode: the continuous puddles draw their own frames;
a MuJoCo env needs an OpenGL context, and without a display and without ``MUJOCO_GL``
:func:`rt.deep.video.choose_mujoco_gl` picks a headless backend that renders (``egl``, else
``osmesa``) before the run is loaded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rt.config import MAX_EPISODES, MAX_SEED, check_int
from rt.deep import run_files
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

    Raises ``ValueError`` naming what is missing: the env's rgb_array rendering, the video
    writer (``imageio-ffmpeg``) or an offscreen OpenGL context for MuJoCo (``MUJOCO_GL``;
    chosen here by :func:`rt.deep.video.choose_mujoco_gl` where unset and needed).
    """
    import os

    import gymnasium as gym

    from rt.deep.envs import make_env
    from rt.deep.video import choose_mujoco_gl, needs_opengl, writer_missing

    gl = choose_mujoco_gl() if needs_opengl(env_id) else None
    probe = gym.make(env_id)
    render_modes = probe.unwrapped.metadata.get("render_modes", [])
    probe.close()
    if "rgb_array" not in render_modes:
        raise ValueError(f"--video: env {env_id!r} has no rgb_array render mode")
    missing = writer_missing()
    if missing:
        raise ValueError(f"--video: {missing}")
    env = make_env(env_id, mode, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
    except Exception as e:  # noqa: BLE001 - MuJoCo raises its own FatalError types
        env.close()
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else ""
        now = os.environ.get("MUJOCO_GL", "unset")
        fix = (gl.reason() if gl is not None and gl.how == "none" else
               "set MUJOCO_GL=egl (libegl1 libegl-mesa0, or a GPU driver) or MUJOCO_GL=osmesa "
               "(libosmesa6) and retry")
        raise ValueError(f"--video: no offscreen renderer (MUJOCO_GL={now}; "
                         f"{type(e).__name__}: {first}): {fix}") from None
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
    from rt.deep.evaluate import evaluate_episodes

    cfg = run.config
    if video:
        from rt.deep.video import RecordEpisodes

        env = RecordEpisodes(check_video(cfg.env, cfg.mode), video,
                             prefix=f"{run.path.name}-{run.which}")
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


def _prepare_video(run_dir: str) -> None:
    """Choose ``MUJOCO_GL`` (:func:`rt.deep.video.choose_mujoco_gl`) before :func:`load_run`
    makes the env, and so imports mujoco; a folder whose config cannot be read is left to
    :func:`load_run` to report."""
    from pathlib import Path

    from rt.deep.load import saved_config
    from rt.deep.video import choose_mujoco_gl, needs_opengl

    try:
        env_id = saved_config(Path(run_dir)).env
    except Exception:  # noqa: BLE001 - load_run names what is wrong with the folder
        return
    if needs_opengl(env_id):
        choose_mujoco_gl()


def run(cfg: Config) -> int:
    """Load the run, roll out ``--episodes`` episodes, print the numbers."""
    from rt.deep.evaluate import eval_seeds

    check(cfg)
    if cfg.video:
        _prepare_video(cfg.run)
    loaded = load_run(cfg.run, cfg.which)
    seed = loaded.config.seed if cfg.seed == -1 else cfg.seed
    scheme = run_files.read_eval_seeding(loaded.path)  # the run's own (1 for older runs)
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
