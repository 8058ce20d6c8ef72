"""Evaluating a policy: the env checks, the action map, evaluation episodes and their reset
seeds, and a run's final re-evaluation (paper: "we re-evaluate (over 100 episodes) the
policy believed to be best").

* :func:`check_env`, :func:`check_spaces`: a gymnasium id that exists, and the Box spaces TD3
  needs (``ValueError`` naming the env before any folder is made);
* :class:`ActionScale`: the agent's [-1, 1]^k -> the env's action box;
* :func:`evaluate_episodes` (:func:`evaluate`: its returns only): deterministic episodes of an
  actor, one per reset seed, with lengths and forward distances (:class:`EpisodeStats`);
* :func:`eval_seeds`: the reset seeds of a run's evaluations (fixed per run; fresh ones for
  the final re-evaluation);
* :func:`final_evaluation`: the best checkpoint and the last policy over ``final_episodes``
  episodes, the numbers of ``final.json``.

Used by the training loop (:mod:`rt.deep.train`, :mod:`rt.deep.multiseed`), by
:func:`rt.deep.load.load_run` and by ``rt deep eval``. Importing this module imports neither
torch nor gymnasium (the functions that need them import them).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rt.deep import checkpoints, run_files, runs
from rt.deep.stats import pearson

if TYPE_CHECKING:
    from rt.deep.nets import Actor

__all__ = ["EVAL_SLOTS", "ActionScale", "EpisodeStats", "check_env", "check_spaces", "eval_seeds",
           "evaluate", "evaluate_episodes", "final_evaluation"]


def check_env(env_id: str) -> None:
    """``ValueError`` naming ``env_id`` if gymnasium does not know it (before any folder is
    made)."""
    import gymnasium as gym

    import rt.deep.envs  # noqa: F401 - registers the continuous puddle testbed

    try:
        gym.spec(env_id)
    except gym.error.Error as e:
        raise ValueError(f"env={env_id!r} is not a registered gymnasium environment: {e}") \
            from None


class ActionScale:
    """The affine map ``a -> mid + half a`` from the agent's [-1, 1]^k to the env's action
    box ``[low, high] = [mid - half, mid + half]``.

    :meth:`from_space` builds it from a gymnasium ``Box`` (training,
    :func:`rt.deep.load.load_run`), :meth:`rt.deep.load.Policy.load` from the stored ``mid``
    and ``half``; ``ValueError`` naming the field for bad input.

    Parameters
    ----------
    mid : (k,) centre of the box (the action space's shape), finite.
    half : (k,) half-widths of the box, the same shape as ``mid``, finite and > 0.
    """

    def __init__(self, mid: np.ndarray, half: np.ndarray) -> None:
        mid, half = np.asarray(mid, np.float64), np.asarray(half, np.float64)
        if mid.shape != half.shape:
            raise ValueError(f"ActionScale: mid and half must have the same shape, got "
                             f"mid {mid.shape} and half {half.shape}")
        if not np.all(np.isfinite(mid)):
            raise ValueError(f"ActionScale: mid must be finite, got {mid}")
        if not (np.all(np.isfinite(half)) and np.all(half > 0)):
            raise ValueError(f"ActionScale: half must be finite and > 0, got {half}")
        self.mid, self.half = mid, half

    @classmethod
    def from_space(cls, space) -> ActionScale:
        """The map onto the gymnasium ``Box`` ``space`` (``mid = (high + low) / 2``,
        ``half = (high - low) / 2``); ``ValueError`` naming the space unless its bounds are
        finite with ``high > low``."""
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"action space {space} must be bounded")
        if not np.all(high > low):
            raise ValueError(f"action space {space} must have high > low in every dimension")
        return cls((high + low) / 2, (high - low) / 2)

    def __call__(self, a: np.ndarray) -> np.ndarray:
        return (self.mid + self.half * a).astype(np.float32)


def check_spaces(env_id: str, env) -> None:
    """``ValueError`` naming the space unless observations and actions are bounded-or-not
    ``Box`` spaces with finite action bounds (what TD3 needs)."""
    from gymnasium import spaces

    if not isinstance(env.action_space, spaces.Box):
        raise ValueError(f"env={env_id!r} has action space {env.action_space}: rt deep train "
                         "needs a continuous Box action space (TD3)")
    if not isinstance(env.observation_space, spaces.Box):
        raise ValueError(f"env={env_id!r} has observation space {env.observation_space}: "
                         "rt deep train needs a Box observation space")


@dataclass(frozen=True)
class EpisodeStats:
    """Per-episode results of :func:`evaluate_episodes`, each ``(n_episodes,)``.

    ``distances``: final minus initial ``info["x_position"]`` (MuJoCo locomotion envs),
    NaN where the env reports no position; ``speeds``: distance / (length * ``env.dt``).
    ``velocity_correlation``: with a ``reward`` given to :func:`evaluate_episodes`, the
    Pearson correlation of ``r~(s_t)`` with the forward velocity ``info["x_velocity"]`` of
    the step from ``s_t``, pooled over every step of the episodes (a scalar; NaN without a
    reward, where the env reports no velocity, or where either is constant).
    """

    returns: np.ndarray
    lengths: np.ndarray
    distances: np.ndarray
    speeds: np.ndarray
    velocity_correlation: float = math.nan


class _Stopped(Exception):
    """A signal arrived during an evaluation (see :func:`rt.deep.train.train`)."""


def evaluate(actor: Actor, env, scale: ActionScale, seeds: list[int],
             stop: list[int] | None = None) -> np.ndarray:
    """True total reward of the deterministic policy ``actor``, one episode per reset seed.

    Returns (len(seeds),) episode returns (undiscounted sums of the env's rewards). If
    ``stop`` (the signal flag of :func:`rt.deep.train.train`) becomes non-empty, it stops
    between episodes by raising ``_Stopped``.
    """
    return evaluate_episodes(actor, env, scale, seeds, stop).returns


def evaluate_episodes(actor: Actor, env, scale: ActionScale, seeds: list[int],
                      stop: list[int] | None = None, *,
                      reward: Callable[[np.ndarray], np.ndarray] | None = None
                      ) -> EpisodeStats:
    """:func:`evaluate` with episode lengths and forward distances (:class:`EpisodeStats`).

    ``reward``: r~ of a batch of observations ``(n, d) -> (n,)`` (the run's tweaker); given,
    the states and the forward velocities of the steps are kept and
    ``velocity_correlation`` is computed. It draws no random numbers, so it changes no
    episode.
    """
    from rt.deep.nets import policy_action

    n = len(seeds)
    out = EpisodeStats(np.empty(n), np.empty(n), np.full(n, np.nan), np.full(n, np.nan))
    dt = float(getattr(env.unwrapped, "dt", math.nan))
    device = next(actor.parameters()).device
    device = None if device.type == "cpu" else device  # None: policy_action's CPU path
    states: list[np.ndarray] = []
    velocities: list[float] = []
    for i, s in enumerate(seeds):
        if stop:
            raise _Stopped
        obs, info = env.reset(seed=int(s))
        x0 = info.get("x_position")
        total, done, length = 0.0, False, 0
        while not done:
            a = policy_action(actor, obs, device)
            before = obs
            obs, r, terminated, truncated, info = env.step(scale(a))
            if reward is not None and "x_velocity" in info:
                states.append(np.asarray(before, np.float32))
                velocities.append(float(info["x_velocity"]))
            total += float(r)
            length += 1
            done = terminated or truncated
        out.returns[i], out.lengths[i] = total, length
        x1 = info.get("x_position")
        if x0 is not None and x1 is not None:
            out.distances[i] = float(x1) - float(x0)
            out.speeds[i] = out.distances[i] / (length * dt)
    if states:
        corr = pearson(np.asarray(reward(np.stack(states))), np.asarray(velocities))
        out = dataclasses.replace(out, velocity_correlation=corr)
    return out


#: Episodes per evaluation purpose that seeding scheme 2 of :func:`eval_seeds` can number
#: (2**20 > rt.config.MAX_EPISODES).
EVAL_SLOTS = 2**20


def eval_seeds(seed: int, n: int, final: bool = False,
               scheme: int = run_files.EVAL_SEEDING) -> list[int]:
    """Reset seeds of the evaluation episodes: fixed per run; the final re-evaluation uses
    fresh ones (the best checkpoint was chosen on the training-time ones).

    ``scheme`` 2 (runs from 2026-12-22 on): episode ``i`` of run seed ``seed`` resets with
    ``(2 * seed + final) * 2**20 + i``, injective in (seed, purpose, episode) for
    ``i < 2**20``, so no two runs or purposes ever share an episode (gymnasium passes the
    integer through numpy's ``SeedSequence``, which decorrelates neighbouring integers).
    ``scheme`` 1, that of the runs written before (``config.json`` without
    ``eval_seeding``), is ``seed * 1_000_003 + (20_000_000 if final else 10_000_000) + i``:
    the training evaluations of seed ``s + 10`` reuse reset seeds of seed ``s``'s final
    one; it is kept so that old runs resume and re-evaluate as they ran.
    """
    if scheme == 1:
        base = seed * 1_000_003 + (20_000_000 if final else 10_000_000)
        return [base + i for i in range(n)]
    if scheme != 2:
        raise ValueError(f"eval_seeding={scheme!r}, expected 1 or 2")
    if seed < 0 or not 0 <= n <= EVAL_SLOTS:
        raise ValueError(f"eval_seeds: seed={seed}, n={n}: expected seed >= 0 and "
                         f"0 <= n <= {EVAL_SLOTS}")
    base = (2 * int(seed) + int(bool(final))) * EVAL_SLOTS
    return [base + i for i in range(n)]


def final_evaluation(trainer: Any, stop: list[int] | None = None) -> dict:
    """Re-evaluate the best checkpoint and the last policy over ``final_episodes`` fresh
    episodes (paper: "we re-evaluate (over 100 episodes) the policy believed to be best").

    Each of ``"best"`` and ``"last"`` holds the mean, std, min, max of the true returns, the
    number of episodes, ``length`` (mean episode length) and ``distance`` (mean forward
    distance of :func:`evaluate_episodes`; None where the env reports no ``x_position``).
    ``trainer``: a :class:`rt.deep.train.Trainer` (what is read of it: ``cfg``, ``run_dir``,
    whose ``best_actor.pt`` is re-evaluated, ``agent.actor``, ``eval_env``, ``scale`` and
    ``eval_seeding``).
    """
    cfg = trainer.cfg
    out: dict = {}
    seeds = eval_seeds(cfg.seed, cfg.run.final_episodes, final=True,
                       scheme=trainer.eval_seeding)
    if cfg.run.final_episodes == 0:
        return {"best": {"mean": math.nan}, "last": {"mean": math.nan}}
    best_state = checkpoints.load(trainer.run_dir / runs.BEST)
    best_actor = copy.deepcopy(trainer.agent.actor)
    best_actor.load_state_dict(best_state["actor"])
    for name, actor in (("best", best_actor), ("last", trainer.agent.actor)):
        ep = evaluate_episodes(actor, trainer.eval_env, trainer.scale, seeds, stop)
        ret, dist = ep.returns, float(ep.distances.mean())
        out[name] = {"mean": float(ret.mean()), "std": float(ret.std()),
                     "min": float(ret.min()), "max": float(ret.max()), "episodes": len(seeds),
                     "length": float(ep.lengths.mean()),
                     "distance": None if math.isnan(dist) else dist}
    out["best"]["step"] = int(best_state["step"])
    out["best"]["train_eval_mean"] = float(best_state["return_mean"])
    return out
