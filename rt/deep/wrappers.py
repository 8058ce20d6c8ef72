"""Gymnasium wrappers that use what a run learned.

:class:`LearnedReward` pays the learned ``r~(s_t)`` of a run, with the convention of
training (:mod:`rt.deep.tweaker`'s contract): the step from ``s_t`` with action ``a_t`` is
paid ``r~(s_t)``, the value of the state the action was *taken in*, where ``s_t`` carries
the remaining time ``(T - t) / T`` in mode ``"finite"`` (``t`` counted from the last reset).

By default (``mode="used"``) it pays what the critic of the run was paid
(:meth:`rt.deep.load.LearnedRewardFn.used`): r~ with the run's bound (inside the module),
``tweak_combine`` / ``tweak_beta`` and, with ``tweak_standardize``, the standardization of
the last TD3 batch before the checkpoint (stored as ``reward_affine``): a wrapper sees one
state at a time, so it cannot standardize over a batch as the critic did; it applies the
affine map of the critic's last batch instead.  For a paper run (replace, no bound, no
standardization) ``"used"`` equals ``"replace"``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rt.deep.envs import RemainingTime
from rt.deep.load import LearnedRewardFn, Run, load_run

__all__ = ["LearnedReward"]

MODES = ("used", "replace", "add")


def _reward_fn(source: Any, time_limit: int | None) -> LearnedRewardFn:
    import torch

    if isinstance(source, (str, Path)):
        source = load_run(source, "best")
    if isinstance(source, Run):
        if source.reward is None:
            raise ValueError(f"LearnedReward: run {source.path} has no learned r~: "
                             f"{source.reward_note}")
        return source.reward
    if isinstance(source, LearnedRewardFn):
        return source
    if isinstance(source, torch.nn.Module):  # a RewardTweaker; its convention is time_limit
        return LearnedRewardFn(source, time_limit)
    raise ValueError(f"LearnedReward: run_or_tweaker={type(source).__name__}, expected a run "
                     "folder, an rt.deep.load.Run, a LearnedRewardFn or a RewardTweaker")


class LearnedReward(gym.Wrapper):
    """Replace (``mode="replace"``) or add to (``mode="add"``) the env's reward with ``r~``.

    Parameters
    ----------
    env : an env with a 1-D ``Box`` observation space: the base env (``gym.make(id)``; the
        wrapper then appends the remaining time ``(T - t) / T`` to its observations itself,
        :class:`rt.deep.envs.RemainingTime`, so that the agent sees what r~ depends on; its
        time limit must be r~'s T) or one made by :func:`rt.deep.envs.make_env` (the time
        feature already present).
    run_or_tweaker : a run folder (its best checkpoint is loaded), a :class:`rt.deep.load.Run`,
        a :class:`rt.deep.load.LearnedRewardFn`, or a ``RewardTweaker`` with ``time_limit``.
    mode : ``"used"`` (default): the run's critic reward (module docstring);
        ``"replace"``: reward ``r~(s_t)``; ``"add"``: ``r_t + r~(s_t)`` (the raw bounded r~,
        whatever the run's combine / standardize options).
    time_limit : ``T`` of the tweaker's time feature (only with a bare ``RewardTweaker``;
        None: no time feature, mode ``"infinite"``).

    ``info["true_reward"]`` holds the env's reward, ``info["learned_reward"]`` ``r~(s_t)``.
    """

    def __init__(self, env: gym.Env, run_or_tweaker: Any, mode: str = "used", *,
                 time_limit: int | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r}, expected one of {MODES}")
        box = env.observation_space
        if not isinstance(box, spaces.Box) or len(box.shape) != 1:
            raise ValueError(f"LearnedReward: observation space {box} is not a 1-D Box: r~ is "
                             "a function of flat continuous observations")
        fn = _reward_fn(run_or_tweaker, time_limit)
        d = box.shape[0]
        if d != fn.obs_dim and not (fn.T is not None and d == fn.obs_dim - 1):
            raise ValueError(f"LearnedReward: observation size {d} does not fit r~'s input "
                             f"{fn.obs_dim}" + (" (incl. the time feature)" if fn.T else ""))
        if fn.T is not None and d == fn.obs_dim - 1:
            # a base env (gym.make(id)): the agent must see the remaining time that r~
            # depends on, or it cannot plan for a reward that changes with time (SB3's TD3
            # scored -100 on the testbed without it, -10 with it), so it is appended here
            limit = env.spec.max_episode_steps if env.spec is not None else None
            if limit is not None and int(limit) != fn.T:
                raise ValueError(f"LearnedReward: the env's time limit {limit} is not r~'s T = "
                                 f"{fn.T}: its remaining-time feature would mean another "
                                 "time; make the env with that limit (gym.make(id, "
                                 f"max_episode_steps={fn.T}))")
            env = RemainingTime(env, T=fn.T)
        super().__init__(env)
        self.fn = fn
        self.mode = mode
        self._obs: np.ndarray | None = None
        self._t = 0

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs, self._t = np.asarray(obs), 0
        return obs, info

    def step(self, action):
        if self._obs is None:
            raise gym.error.ResetNeeded("LearnedReward: call reset before step")
        s_t, t = self._obs, self._t  # r~(s_t): the state the action is taken in
        r_tilde = self.fn(s_t, t)
        obs, r, terminated, truncated, info = self.env.step(action)
        info = {**info, "true_reward": r, "learned_reward": r_tilde}
        self._obs, self._t = np.asarray(obs), self._t + 1
        if self.mode == "used":
            reward = self.fn.used(s_t, t, float(r))
        else:
            reward = r_tilde if self.mode == "replace" else float(r) + r_tilde
        return obs, reward, terminated, truncated, info
