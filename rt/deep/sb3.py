"""Reward tweaking for Stable-Baselines3's off-policy algorithms (paper Sec. 4, Algorithm 1).

One line gives SB3's TD3, SAC or DDPG (any ``OffPolicyAlgorithm``) the paper's learned
reward r~, with SB3's own ``learn``, ``save`` and ``load``::

    env = make_env("rt/ContinuousPuddle-v0", "finite")   # rt.deep.envs: adds (T - t) / T
    model = tweaked(TD3, "MlpPolicy", env, tweak=TweakerConfig(warmup=4000), gamma=0.5)
    model.learn(20_000); model.save("td3-rt"); model = TweakedTD3.load("td3-rt", env=env)

(``tweaked_class(algo)`` is the class ``tweaked`` instantiates; ``TweakedTD3``,
``TweakedSAC`` and ``TweakedDDPG`` are its values for SB3's three continuous-action
algorithms, so ``TweakedSAC("MlpPolicy", env, tweak=...)`` is the same thing.)

What the plug-in changes, and nothing else
------------------------------------------
* **The critic's reward.** :class:`TweakedReplayBuffer` (a subclass of SB3's
  ``ReplayBuffer``) returns minibatches whose ``rewards`` are ``r~(s_t)`` of each sampled
  transition's state ``s_t`` -- the state its action was taken in, the contract of
  :mod:`rt.deep.tweaker` -- computed under ``no_grad`` and transformed by
  :func:`rt.deep.tweaker.reward_as_used` (``combine="replace"``: the paper; ``"add"``:
  ``r + beta r~``; ``standardize``). SB3's own ``train()`` then forms its critic target
  (TD3: ``y = r~(s_t) + gamma (1 - d) min_k Q'_k(s_{t+1}, a')``; SAC: the same with the
  entropy term) without any change to SB3's code. r~ is used from the update after env
  step ``warmup`` on (``num_timesteps > warmup``: rt's trainer uses it at its 0-based step
  ``t >= tweak_warmup``); before, the batches carry the env's reward, and a tweaked model
  makes exactly the random draws of the plain algorithm with the same seed (the tweaker
  has its own streams), so the two are identical until r~ is first used.
* **One ranking step of r~** (Algorithm 1, "Minimize sum L(r~; ...)", eq. (loss) averaged
  over drawn pairs, eq. (diff objective)) every ``tweak.every`` env steps, from SB3's
  first gradient step on (0-based step ``t >= learning_starts`` with ``t % every == 0``,
  as rt's trainer trains r~ from ``start_steps``), in the algorithm's per-step hook
  ``_on_step`` (``OffPolicyAlgorithm`` calls it after each transition is stored). It is
  rt's own :func:`rt.deep.tweaker.tweaker_update` (in ``tweak.precision``) on
  ``tweak.segments`` segments of up to ``tweak.max_len``
  consecutive transitions of one episode, drawn by rt's own
  :meth:`rt.deep.buffer.EpisodeReplayBuffer.sample_segments` over the SB3 buffer's arrays
  (episode ids recorded by :meth:`TweakedReplayBuffer.add`; the remaining time relabelled
  "as if timeout occurred in the last sampled state", paper appendix, or kept with
  ``time_labels="true"``), with ``tweak.pairs`` pairs of ``tweak.pairing``,
  ``tweak.subsample``, Adam(``tweak.lr``, ``tweak.weight_decay``), and the training split
  of ``tweak.holdout_every`` (every k-th episode is held out, as in rt's trainer; with
  ``tweak_diagnostics_every=n`` the held-out ranking diagnostics are logged every n steps).
  The ranking uses the algorithm's ``gamma``.
* **Finite horizon by default.** The buffer's ``handle_timeout_termination`` defaults to
  False: the time limit ends the return (no bootstrap), the paper's finite-horizon setting
  with the remaining time in the state (``rt.deep.envs.bootstrap_mask``, mode
  ``"finite"``); SB3's default (True) bootstraps at timeouts. Pass
  ``replay_buffer_kwargs={"handle_timeout_termination": True}`` for SB3's behaviour.

Seeds: the tweaker's initial weights and its two streams (numpy: segments; torch: pairs)
come from :func:`rt.deep.train.tweak_seeds` of the model's ``seed`` (a random seed if None).

Save and load: the tweaker and its Adam are in SB3's ``_get_torch_save_params`` (state
dicts in the zip, next to the policy's); the options (``tweak``), the streams, the
counters and the last statistics are pickled with the other attributes, so
``TweakedTD3.load(path, env=env)`` continues with the same r~, optimizer state and streams.
``save_replay_buffer`` / ``load_replay_buffer`` keep the episode ids; the loaded buffer is
re-attached to the model's tweaker (a pickled buffer never carries its own copy of r~).

Refused (``ValueError`` naming the option and its value): an env whose observations lack
the remaining-time feature (``rt.deep.envs.RemainingTime``; make the env with
``rt.deep.envs.make_env(id, "finite")``), more than one env (``n_envs > 1``: the segments
follow one episode stream), a non-``Box`` or non-flat observation space, on-policy
algorithms (PPO, A2C: they have no replay buffer), another ``replay_buffer_class`` (HER),
``n_steps > 1`` (SB3's n-step returns would sum env rewards) and ``holdout_every=1``
(every episode held out: nothing to train r~ on).

Why a subclass and not a replay buffer plus a ``BaseCallback``: the tweaker is then part
of the model, so SB3's ``save``/``load`` keep it with no extra files, ``learn`` needs no
callback argument that a user could forget, and the env is checked when the model is
made. The per-step work a callback would do is done in ``_on_step``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from torch import Tensor

from rt.deep.buffer import EpisodeReplayBuffer, Segments
from rt.deep.config import TweakerConfig
from rt.deep.envs import RemainingTime
from rt.deep.pairs import PairSampler
from rt.deep.train import tweak_seeds
from rt.deep.tweaker import (
    RankingStats,
    RewardTweaker,
    ranking_diagnostics,
    reward_as_used,
    tweaker_update,
)

__all__ = [
    "TweakedReplayBuffer",
    "RewardTweakingMixin",
    "TweakedTD3",
    "TweakedSAC",
    "TweakedDDPG",
    "tweaked",
    "tweaked_class",
    "check_tweak_env",
]


class _StoredSegments(EpisodeReplayBuffer):
    """rt's segment sampler over a :class:`TweakedReplayBuffer`'s arrays, without a copy.

    :meth:`rt.deep.buffer.EpisodeReplayBuffer.sample_segments` reads ``obs`` (C, obs_dim),
    ``reward`` (C,), ``episode`` (C,), ``capacity``, ``size``, ``total``, ``time_feature``,
    ``time_limit`` and ``device``; SB3's buffer has the same ring layout (slot
    ``g % capacity`` holds the transition of absolute index ``g``), so views of its
    storage are all it needs. ``EpisodeReplayBuffer.__init__`` is not called: it would
    allocate a second storage.
    """

    def __init__(self, buf: TweakedReplayBuffer) -> None:
        self.obs = buf.observations[:, 0]  # (C, obs_dim) view: s_t of each stored transition
        self.reward = buf.rewards[:, 0]  # (C,) the env's r_t (unnormalized)
        self.episode = buf.episode_ids  # (C,)
        self.obs_dim = int(self.obs.shape[1])
        self.act_dim = int(buf.action_dim)
        self.capacity = int(buf.buffer_size)
        self.size = int(buf.size())
        self.total = int(buf.transitions_added)
        self.ptr = self.total % self.capacity
        self.current_episode = int(buf.next_episode)
        self.time_feature = True
        self.time_limit = buf.time_limit
        self.device = torch.device(buf.device)


class TweakedReplayBuffer(ReplayBuffer):
    """SB3 ``ReplayBuffer`` with episode ids, rt segments and ``r~(s_t)`` in its minibatches.

    Parameters
    ----------
    buffer_size, observation_space, action_space, device, optimize_memory_usage :
        as SB3's ``ReplayBuffer``.
    n_envs : must be 1.
    handle_timeout_termination : False (default): a time limit ends the return (finite
        horizon, paper); True: SB3's timeout bootstrapping.

    Attributes
    ----------
    episode_ids : (buffer_size,) int64, the episode of each stored transition (a counter
        that grows by one after every ``done``, terminated or truncated).
    transitions_added : transitions ever added (rt's absolute index of the next one).
    tweaker, tweak, time_limit : set by :meth:`attach` (the model does it).
    r_tilde_active : whether :meth:`sample` returns r~ (the model sets it before each
        ``train()``: ``num_timesteps > tweak.warmup``).
    reward_affine : ``(a, b)`` of the standardization of the last batch (None unless
        ``tweak.standardize``).
    """

    def __init__(self, buffer_size: int, observation_space: spaces.Space,
                 action_space: spaces.Space, device: torch.device | str = "auto",
                 n_envs: int = 1, optimize_memory_usage: bool = False,
                 handle_timeout_termination: bool = False) -> None:
        if n_envs != 1:
            raise ValueError(f"n_envs={n_envs}: TweakedReplayBuffer keeps one episode stream "
                             "(segments of consecutive transitions); use one env")
        super().__init__(buffer_size, observation_space, action_space, device=device,
                         n_envs=n_envs, optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination)
        self.episode_ids = np.zeros(self.buffer_size, dtype=np.int64)
        self.transitions_added = 0
        self.next_episode = 0
        self.tweaker: RewardTweaker | None = None
        self.tweak: TweakerConfig | None = None
        self.time_limit: int | None = None
        self.r_tilde_active = False
        self.reward_affine: tuple[float, float] | None = None

    def attach(self, tweaker: RewardTweaker, tweak: TweakerConfig, time_limit: int) -> None:
        """Use ``tweaker`` (with the options ``tweak``) in :meth:`sample`; ``time_limit`` is
        the ``T`` of the remaining-time feature ``(T - t) / T`` (relabelled in segments)."""
        self.tweaker, self.tweak, self.time_limit = tweaker, tweak, int(time_limit)

    # ------------------------------------------------------------------ writing
    def reset(self) -> None:
        """Empty the buffer (SB3's ``reset``), its episode ids and counters too."""
        super().reset()
        self.episode_ids[:] = 0
        self.transitions_added = 0
        self.next_episode = 0

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray,
            reward: np.ndarray, done: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """SB3's ``add`` (arrays with a leading ``n_envs = 1`` axis), plus the episode id."""
        slot = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        self.episode_ids[slot] = self.next_episode
        self.transitions_added += 1
        if bool(np.asarray(done).reshape(-1)[0]):
            self.next_episode += 1

    # ------------------------------------------------------------------ segments
    def has_split(self, split: str, holdout_every: int) -> bool:
        """Whether ``split`` (``"all"``, ``"train"``, ``"heldout"``; every
        ``holdout_every``-th episode held out) holds a stored transition. O(1): the stored
        episode ids are the contiguous range from the oldest to the newest."""
        if self.transitions_added == 0:
            return False
        if split == "all" or holdout_every == 0:
            return True
        k, cap = int(holdout_every), self.buffer_size
        oldest = int(self.episode_ids[(self.transitions_added - self.size()) % cap])
        newest = int(self.episode_ids[(self.transitions_added - 1) % cap])
        if split == "heldout":
            return newest // k * k >= oldest
        if k == 1:
            return False
        return newest > oldest or newest % k != 0

    def sample_segments(self, n: int, max_len: int, rng: np.random.Generator, *,
                        split: str = "all", holdout_every: int = 0,
                        relabel_time: bool = True) -> Segments:
        """``n`` segments of up to ``max_len`` consecutive transitions of one episode each.

        :meth:`rt.deep.buffer.EpisodeReplayBuffer.sample_segments` itself (starts uniform
        over the split's stored transitions, never across an episode end or the write
        pointer, the remaining time relabelled with ``relabel_time``) over this buffer's
        arrays. Returns :class:`rt.deep.buffer.Segments` with float32 ``obs``
        (n, Lmax, obs_dim), ``reward`` (n, Lmax), ``length`` (n,), ``mask`` (n, Lmax).
        """
        if self.time_limit is None:
            raise ValueError("TweakedReplayBuffer.sample_segments: time_limit is unset; the "
                             "model calls attach(tweaker, tweak, time_limit) first")
        segs = _StoredSegments(self).sample_segments(
            n, max_len, rng, split=split, holdout_every=holdout_every,
            relabel_time=relabel_time)
        if segs.obs.dtype != torch.float32:
            segs = Segments(segs.obs.float(), segs.reward, segs.length, segs.mask)
        return segs

    # ------------------------------------------------------------------ minibatches
    def _get_samples(self, batch_inds: np.ndarray,
                     env: VecNormalize | None = None) -> ReplayBufferSamples:
        samples = super()._get_samples(batch_inds, env=env)
        if not self.r_tilde_active or self.tweaker is None:
            return samples
        return samples._replace(rewards=self.critic_reward(batch_inds, samples.rewards))

    @torch.no_grad()
    def critic_reward(self, batch_inds: np.ndarray, reward: Tensor) -> Tensor:
        """The critic's reward of the transitions ``batch_inds`` (B,) from ``r~(s_t)``.

        ``s_t`` is the stored (unnormalized) state of each transition, the input r~ is
        trained on; ``reward`` (B, 1) is the batch's env reward (as SB3 returns it, e.g.
        normalized by ``VecNormalize``), used by ``combine="add"`` and ``standardize``.
        Returns (B, 1) in ``reward``'s dtype (:func:`rt.deep.tweaker.reward_as_used`).
        """
        tw = self.tweak
        obs = self.to_torch(np.asarray(self.observations[batch_inds, 0, :], dtype=np.float32))
        used, self.reward_affine = reward_as_used(
            self.tweaker(obs), reward.reshape(-1), combine=tw.combine, beta=tw.beta,
            standardize=tw.standardize)
        return used.reshape(-1, 1).to(reward.dtype)

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        """Pickled without the tweaker: a loaded buffer is attached to its model's r~."""
        state = self.__dict__.copy()
        state["tweaker"] = None
        return state


def check_tweak_env(env: VecEnv) -> int:
    """Check that reward tweaking can use ``env`` (SB3's wrapped ``VecEnv``); returns ``T``.

    ``ValueError`` naming the problem unless there is one env whose flat ``Box``
    observation ends with rt's remaining-time feature ``(T - t) / T``
    (:class:`rt.deep.envs.RemainingTime`).
    """
    if env.num_envs != 1:
        raise ValueError(f"n_envs={env.num_envs}: rt.deep.sb3 supports one env (the segments "
                         "of eq. (loss) are consecutive transitions of one episode stream); "
                         "pass a single env")
    box = env.observation_space
    if not isinstance(box, spaces.Box) or len(box.shape) != 1:
        raise ValueError(f"observation_space={box}: r~ is a function of flat continuous "
                         "observations (a 1-D Box)")
    spec = env.get_attr("spec")[0]
    name = spec.id if spec is not None else type(env.unwrapped).__name__
    if not env.env_is_wrapped(RemainingTime)[0]:
        raise ValueError(
            f"env={name!r}: its observation lacks the remaining-time feature (T - t) / T "
            "that r~ (paper, finite horizon) and the relabelling of segments need; make the "
            f"env with rt.deep.envs.make_env({name!r}, 'finite') instead of gym.make")
    return int(env.get_attr("T")[0])


class RewardTweakingMixin:
    """Reward tweaking for an SB3 ``OffPolicyAlgorithm`` (put it first in the bases).

    Parameters
    ----------
    policy, env, *args, **kwargs : the algorithm's (``gamma``, ``learning_starts``, ...).
    tweak : :class:`rt.deep.tweaker.TweakerConfig` (None: its defaults, the paper's
        appendix: 256 segments of <= 100 steps, 4096 pairs, 256-256-256, warm-up 50k).
    tweak_diagnostics_every : n > 0: every n env steps, log r~'s ranking diagnostics on
        held-out segments (:func:`rt.deep.tweaker.ranking_diagnostics`, paper pairing)
        under ``tweak/heldout_*`` and append them to ``tweak_diagnostics``; 0: off.

    Attributes
    ----------
    tweaker : :class:`rt.deep.tweaker.RewardTweaker` ``|s| -> tweak.hidden -> 1``.
    tweak_optimizer : its ``torch.optim.Adam``.
    tweak_rng, tweak_gen : the tweaker's streams (segments; ranking pairs).
    tweak_time_limit : ``T`` of the env's remaining-time feature.
    tweak_updates, tweak_rows : ranking steps taken; states they evaluated (rt's
        ``tweak_rows``, :func:`rt.deep.tweaker.flops_per_row` turns it into FLOPs).
    tweak_stats : the last step's loss and accuracy (:class:`rt.deep.tweaker.RankingStats`).
    """

    def __init__(self, policy: Any, env: Any, *args: Any, tweak: TweakerConfig | None = None,
                 tweak_diagnostics_every: int = 0, _init_setup_model: bool = True,
                 **kwargs: Any) -> None:
        tweak = TweakerConfig() if tweak is None else tweak
        if not isinstance(tweak, TweakerConfig):
            raise ValueError(f"tweak={tweak!r}, expected an rt.deep.tweaker.TweakerConfig")
        if tweak.holdout_every == 1:
            raise ValueError("tweak_holdout_every=1: every episode would be held out and r~ "
                             "would have nothing to train on; use 0 (no hold-out) or k >= 2")
        if int(tweak_diagnostics_every) != tweak_diagnostics_every or tweak_diagnostics_every < 0:
            raise ValueError(f"tweak_diagnostics_every={tweak_diagnostics_every!r}, expected "
                             "an integer >= 0")
        rb_class = kwargs.pop("replay_buffer_class", None)
        if rb_class not in (None, TweakedReplayBuffer):
            raise ValueError(f"replay_buffer_class={getattr(rb_class, '__name__', rb_class)}: "
                             "reward tweaking brings its own (TweakedReplayBuffer); HER and "
                             "other buffers are not supported")
        if kwargs.get("n_steps", 1) != 1:
            raise ValueError(f"n_steps={kwargs['n_steps']}: n-step returns would sum the env's "
                             "rewards, not r~; use n_steps=1")
        self.tweak = tweak
        self.tweak_diagnostics_every = int(tweak_diagnostics_every)
        self.tweak_time_limit: int | None = None
        self.tweak_seed: int | None = None
        self.tweak_rng: np.random.Generator | None = None
        self.tweak_gen: torch.Generator | None = None
        self.tweak_updates = 0
        self.tweak_rows = 0
        self.tweak_stats: dict[str, float] = {}
        self.tweak_diagnostics: list[dict[str, float]] = []
        self.tweaker: RewardTweaker | None = None
        self.tweak_optimizer: torch.optim.Optimizer | None = None
        super().__init__(policy, env, *args, replay_buffer_class=TweakedReplayBuffer,
                         _init_setup_model=False, **kwargs)
        if self.env is not None:
            self.tweak_time_limit = check_tweak_env(self.env)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ set-up
    def _setup_model(self) -> None:
        super()._setup_model()
        if self.tweak_time_limit is None:
            raise ValueError("env=None: reward tweaking needs the env (its remaining-time "
                             "feature's T) to set up a model")
        if self.tweak_seed is None:  # a loaded model has its own (and its streams)
            self.tweak_seed = (int(self.seed) if self.seed is not None
                               else int(np.random.default_rng().integers(2**31 - 1)))
        ss, pair_seed, init_seed = tweak_seeds(self.tweak_seed)
        tw = self.tweak
        with torch.random.fork_rng(devices=[]):  # SB3's global stream untouched
            torch.manual_seed(init_seed)
            self.tweaker = RewardTweaker(int(self.observation_space.shape[0]), tw.hidden,
                                         bound=tw.bound).to(self.device)
        self.tweak_optimizer = torch.optim.Adam(self.tweaker.parameters(), lr=tw.lr,
                                                weight_decay=tw.weight_decay)
        self.pairs = PairSampler(tw.pairing)  # the pairs of the ranking updates
        if self.tweak_rng is None:
            self.tweak_rng = np.random.default_rng(ss)
            self.tweak_gen = torch.Generator().manual_seed(pair_seed)
        self.replay_buffer.attach(self.tweaker, tw, self.tweak_time_limit)

    def set_env(self, env: Any, force_reset: bool = True) -> None:
        """SB3's ``set_env``, refusing an env reward tweaking cannot use or whose time limit
        differs from the one r~ was trained with."""
        super().set_env(env, force_reset=force_reset)
        T = check_tweak_env(self.env)
        if self.tweak_time_limit is not None and T != self.tweak_time_limit:
            raise ValueError(f"env time limit T={T}: r~ was trained with "
                             f"T={self.tweak_time_limit}")
        self.tweak_time_limit = T

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """SB3's ``load_replay_buffer``, attaching the loaded buffer to this model's r~."""
        super().load_replay_buffer(path, truncate_last_traj=truncate_last_traj)
        if not isinstance(self.replay_buffer, TweakedReplayBuffer):
            raise ValueError(f"replay buffer {type(self.replay_buffer).__name__}: expected a "
                             "TweakedReplayBuffer (saved by a tweaked model)")
        self.replay_buffer.attach(self.tweaker, self.tweak, self.tweak_time_limit)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "tweaker", "tweak_optimizer"], variables

    # ------------------------------------------------------------------ learning
    @property
    def r_tilde_active(self) -> bool:
        """Whether r~ replaces r in the critic now: 0-based step ``num_timesteps - 1 >=
        tweak.warmup`` (rt's trainer: ``step >= tweak_warmup``)."""
        return self.num_timesteps - 1 >= self.tweak.warmup

    def train(self, *args: Any, **kwargs: Any) -> None:
        """The algorithm's ``train``, its batches carrying r~ once :attr:`r_tilde_active`."""
        self.replay_buffer.r_tilde_active = self.r_tilde_active
        super().train(*args, **kwargs)
        if self._has_logger():
            self.logger.record("tweak/r_tilde_used", float(self.replay_buffer.r_tilde_active))

    def _on_step(self) -> None:
        """After each env step: a ranking step of r~ every ``tweak.every`` steps from SB3's
        first gradient step on, and the held-out diagnostics when due."""
        super()._on_step()
        t = self.num_timesteps - 1  # 0-based index of the step just stored (rt's step)
        if t >= self.learning_starts and t % self.tweak.every == 0:
            self.tweak_update()
        n = self.tweak_diagnostics_every
        if n and self.num_timesteps % n == 0:
            self.heldout_diagnostics()

    def tweak_update(self) -> RankingStats | None:
        """One ranking step of r~ (eq. (loss), rt's update) on segments of the training
        split; None (no step) while the split holds no transition."""
        tw, buf = self.tweak, self.replay_buffer
        split = "train" if tw.holdout_every else "all"
        if not buf.has_split(split, tw.holdout_every):
            return None
        segs = buf.sample_segments(tw.segments, tw.max_len, self.tweak_rng, split=split,
                                   holdout_every=tw.holdout_every,
                                   relabel_time=tw.time_labels == "relabel")
        st = tweaker_update(self.tweaker, self.tweak_optimizer, segs, float(self.gamma),
                            tw.pairs, self.tweak_gen, precision=tw.precision,
                            compile=tw.compile, sampler=self.pairs,
                            subsample=tw.subsample)
        self.tweak_updates += 1
        self.tweak_rows += st.rows
        self.tweak_stats = {"rank_loss": st.loss, "rank_accuracy": st.accuracy,
                            "tie_fraction": st.tie_fraction, "n_pairs": st.n_pairs}
        if self._has_logger():
            self.logger.record("tweak/rank_loss", st.loss)
            self.logger.record("tweak/rank_accuracy", st.accuracy)
            self.logger.record("tweak/updates", self.tweak_updates, exclude="tensorboard")
        return st

    def heldout_diagnostics(self) -> dict[str, float] | None:
        """r~'s ranking diagnostics on segments of held-out episodes (training segments with
        ``holdout_every = 0``), from a generator of (seed, step) so that they change no
        training draw; None before a held-out episode is stored."""
        tw, buf = self.tweak, self.replay_buffer
        split = "heldout" if tw.holdout_every else "all"
        if not buf.has_split(split, tw.holdout_every):
            return None
        ss = np.random.SeedSequence([int(self.tweak_seed), int(self.num_timesteps), 14])
        rng = np.random.default_rng(ss)
        gen = torch.Generator().manual_seed(int(ss.generate_state(1)[0]))
        segs = buf.sample_segments(tw.segments, tw.max_len, rng, split=split,
                                   holdout_every=tw.holdout_every,
                                   relabel_time=tw.time_labels == "relabel")
        st = ranking_diagnostics(self.tweaker, segs, float(self.gamma), tw.pairs, gen)
        row = {"step": float(self.num_timesteps), "rank_loss": st.loss,
               "rank_accuracy": st.accuracy, "rank_accuracy_constant": st.constant_accuracy,
               "return_correlation": st.return_correlation}
        self.tweak_diagnostics.append(row)
        if self._has_logger():
            for k, v in row.items():
                if k != "step" and not math.isnan(v):
                    self.logger.record(f"tweak/heldout_{k}", v)
        return row

    def _has_logger(self) -> bool:
        return getattr(self, "_logger", None) is not None


class TweakedTD3(RewardTweakingMixin, TD3):
    """SB3's TD3 with reward tweaking (:class:`RewardTweakingMixin`)."""


class TweakedSAC(RewardTweakingMixin, SAC):
    """SB3's SAC with reward tweaking (:class:`RewardTweakingMixin`)."""


class TweakedDDPG(RewardTweakingMixin, DDPG):
    """SB3's DDPG with reward tweaking (:class:`RewardTweakingMixin`)."""


_CLASSES: dict[type, type] = {TD3: TweakedTD3, SAC: TweakedSAC, DDPG: TweakedDDPG}


def tweaked_class(algo: type) -> type:
    """The reward-tweaking subclass of the SB3 off-policy algorithm ``algo`` (``TD3`` ->
    :class:`TweakedTD3`; other ``OffPolicyAlgorithm`` subclasses get one made once and
    cached, so ``tweaked_class(algo).load(path)`` finds it again)."""
    if isinstance(algo, type) and issubclass(algo, RewardTweakingMixin):
        return algo
    if not (isinstance(algo, type) and issubclass(algo, OffPolicyAlgorithm)):
        name = getattr(algo, "__name__", repr(algo))
        raise ValueError(f"algo={name}: reward tweaking needs an off-policy algorithm with a "
                         "replay buffer (TD3, SAC, DDPG); on-policy algorithms (PPO, A2C) "
                         "learn from fresh rollouts, not from replayed transitions")
    if algo not in _CLASSES:
        _CLASSES[algo] = type(f"Tweaked{algo.__name__}", (RewardTweakingMixin, algo),
                              {"__module__": __name__,
                               "__doc__": f"{algo.__name__} with reward tweaking."})
    return _CLASSES[algo]


def tweaked(algo: type, policy: Any, env: Any, *, tweak: TweakerConfig | None = None,
            **kwargs: Any) -> OffPolicyAlgorithm:
    """``algo(policy, env, **kwargs)`` with reward tweaking: ``tweaked_class(algo)(policy,
    env, tweak=tweak, **kwargs)`` (see the module docstring)."""
    return tweaked_class(algo)(policy, env, tweak=tweak, **kwargs)
