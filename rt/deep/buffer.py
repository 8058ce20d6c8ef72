"""Replay buffer that keeps episode boundaries, for TD3 batches and tweaker segments.

Paper, Algorithm 1 ("Sample batch of trajectories") and appendix "Experimental Details":
the reward tweaker r~ is trained on sub-trajectories of up to ``L = 100`` consecutive
transitions sampled from the replay buffer, with the normalized remaining time of the
sampled states relabelled "as if timeout occurred in the last sampled state".

Storage
-------
A ring buffer of ``capacity`` transitions ``(s_t, a_t, r_t, s_{t+1}, not_done_t)`` in
preallocated numpy arrays, plus the **episode id** of every stored transition (a counter
that increases by one after every ``episode_end``).  Every transition also has an
*absolute index* ``g`` (the number of transitions added before it); slot ``g % capacity``
holds it while ``g >= total - size``.  Episodes are contiguous in ``g``.

Segment sampling (:meth:`EpisodeReplayBuffer.sample_segments`)
--------------------------------------------------------------
For each of the ``n`` segments independently:

1. the start ``g0`` is a uniformly random **stored** transition (``total - size <= g0 < total``);
2. the length is ``l = min(max_len, e - g0 + 1, total - g0)`` where ``e`` is the absolute index
   of the last transition of ``g0``'s episode (its ``episode_end``); for the current,
   unfinished episode the last stored transition ``total - 1`` bounds it instead;
3. the segment is the transitions ``g0, ..., g0 + l - 1``: one episode, in the order they
   were written, never across an episode boundary and never across the write pointer
   (after wrap-around the newest transition is never followed by the oldest surviving one).

A start in the oldest surviving episode whose first transitions were already overwritten
is allowed: its segment still consists of consecutive transitions of that one episode.
Short segments occur near episode ends (and at the newest data), as in the paper.

Time feature (``time_feature=True``)
------------------------------------
The last observation component is the normalized remaining time ``(T - t) / T`` of the
state ``s_t`` (``T = time_limit``; ``s_0`` has 1, the state from which the last action of a
full-length episode is taken has ``1 / T``, the final next state ``s_T`` has 0).
:meth:`~EpisodeReplayBuffer.sample_segments` relabels the states of a segment of length
``l`` as if the time limit fell right after its last transition: state ``j`` (0-based) gets

    (l - j) / T,        j = 0, ..., l - 1,

so the segment's last state gets ``1 / T`` (it still takes one action and receives
``r_{l-1}``) and the state *after* the segment would get 0 -- exactly the labels the last
``l`` states of a full-length episode carry (a state labelled 0 never takes an action).
This is the paper's procedure ("as if timeout occurred in the last sampled state",
appendix; the authors' code relabels the same way, ``TD3.py`` ``train``).  Its cost: r~
is trained only on remaining times up to ``L / T`` but applied at every remaining time in
``(0, 1]`` (the paper: "the model is required to extrapolate").

``relabel_time=False`` (``tweak_time_labels="true"``) keeps the stored remaining time of
every state, the value r~ is applied at in the critic target.  The ranked returns stay
those of the sampled window (the segment's truncated suffix ``sum_{t=n}^{l-1} r_t``, over
the same steps as its r~-return ``U``), so each pair compares like with like; eq. (loss)'s
sums to ``T`` are exact where the segment reaches its episode's end.  :meth:`sample`
returns the stored observations unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = ["Batch", "Segments", "EpisodeReplayBuffer"]


@dataclass
class Batch:
    """A uniform minibatch of transitions (float32 tensors).

    Attributes
    ----------
    obs : (B, obs_dim) states ``s_t``.
    action : (B, act_dim) actions ``a_t``.
    reward : (B,) true rewards ``r_t``.
    next_obs : (B, obs_dim) next states ``s_{t+1}``.
    not_done : (B,) 0.0 where ``s_{t+1}`` is terminal (no bootstrap), 1.0 else (also at
        truncation, where the critic bootstraps).
    """

    obs: Tensor
    action: Tensor
    reward: Tensor
    next_obs: Tensor
    not_done: Tensor


@dataclass
class Segments:
    """Sub-trajectories of one episode each, padded to the longest sampled length ``Lmax``.

    Attributes
    ----------
    obs : (N, Lmax, obs_dim) float32 states ``s_t`` of the transitions (time feature
        relabelled, see module docstring), 0 in padding.
    reward : (N, Lmax) float32 true rewards ``r_t``, 0 in padding.
    length : (N,) int64, ``1 <= length <= max_len``.
    mask : (N, Lmax) bool, True on real steps (``mask[i, t] == t < length[i]``).
    """

    obs: Tensor
    reward: Tensor
    length: Tensor
    mask: Tensor


_ARRAYS = ("obs", "action", "reward", "next_obs", "not_done", "episode")


class EpisodeReplayBuffer:
    """Ring buffer of transitions with episode ids (see module docstring for the rules).

    Parameters
    ----------
    obs_dim, act_dim : sizes of ``s`` and ``a``.
    capacity : number of transitions kept; the oldest are overwritten.
    time_feature : whether the last component of ``obs`` is ``(T - t) / T`` (relabelled in
        :meth:`sample_segments`).
    time_limit : ``T``; required when ``time_feature`` is True.
    device : torch device of the returned tensors.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        capacity: int,
        *,
        time_feature: bool = False,
        time_limit: int | None = None,
        device: str = "cpu",
    ) -> None:
        for name, value in (("obs_dim", obs_dim), ("act_dim", act_dim), ("capacity", capacity)):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if time_feature and (time_limit is None or int(time_limit) != time_limit or time_limit < 1):
            raise ValueError(
                f"time_limit must be a positive integer when time_feature=True, got {time_limit!r}"
            )
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.capacity = int(capacity)
        self.time_feature = bool(time_feature)
        self.time_limit = None if time_limit is None else int(time_limit)
        self.device = torch.device(device)

        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.action = np.zeros((capacity, act_dim), dtype=np.float32)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.not_done = np.zeros(capacity, dtype=np.float32)
        self.episode = np.zeros(capacity, dtype=np.int64)
        self.ptr = 0  # slot the next transition is written to
        self.size = 0  # number of stored transitions
        self.total = 0  # transitions ever added (absolute index of the next one)
        self.current_episode = 0  # episode id of the next transition

    def __len__(self) -> int:
        return self.size

    # ------------------------------------------------------------------ writing
    def add(
        self,
        obs,
        action,
        reward: float,
        next_obs,
        terminated: bool,
        episode_end: bool,
    ) -> None:
        """Store one transition ``(s_t, a_t, r_t, s_{t+1})``.

        Parameters
        ----------
        obs, next_obs : (obs_dim,) array-likes.
        action : (act_dim,) array-like.
        reward : the true reward ``r_t``.
        terminated : no bootstrap from ``s_{t+1}`` (stored ``not_done = 0``): a true
            termination, or -- in the finite-horizon mode -- also the time limit (pass
            ``rt.deep.envs.bootstrap_mask(...) == 0``).  Segment sampling only uses
            ``episode_end``, so this flag does not change which segments are drawn.
        episode_end : terminated or truncated: the episode stops here and the next ``add``
            starts a new episode.  ``terminated`` implies ``episode_end``.
        """
        obs = np.asarray(obs, dtype=np.float32).reshape(-1)
        next_obs = np.asarray(next_obs, dtype=np.float32).reshape(-1)
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"obs has {obs.size} components, expected obs_dim={self.obs_dim}")
        if next_obs.shape != (self.obs_dim,):
            raise ValueError(
                f"next_obs has {next_obs.size} components, expected obs_dim={self.obs_dim}"
            )
        if action.shape != (self.act_dim,):
            raise ValueError(
                f"action has {action.size} components, expected act_dim={self.act_dim}"
            )
        if not np.isfinite(reward):
            raise ValueError(f"reward must be finite, got {reward!r}")
        if terminated and not episode_end:
            raise ValueError(
                "terminated=True requires episode_end=True (termination ends the episode)"
            )
        i = self.ptr
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.not_done[i] = 0.0 if terminated else 1.0
        self.episode[i] = self.current_episode
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.total += 1
        if episode_end:
            self.current_episode += 1

    # ------------------------------------------------------------------ sampling
    def _tensor(self, x: np.ndarray) -> Tensor:
        return torch.from_numpy(x).to(self.device)

    def _check_nonempty(self) -> None:
        if self.size == 0:
            raise ValueError("cannot sample from an empty EpisodeReplayBuffer (size=0)")

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """Uniform minibatch of ``batch_size`` stored transitions (with replacement)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self._check_nonempty()
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(
            obs=self._tensor(self.obs[idx]),
            action=self._tensor(self.action[idx]),
            reward=self._tensor(self.reward[idx]),
            next_obs=self._tensor(self.next_obs[idx]),
            not_done=self._tensor(self.not_done[idx]),
        )

    def sample_segments(
        self,
        n: int,
        max_len: int,
        rng: np.random.Generator,
        *,
        split: str = "all",
        holdout_every: int = 0,
        relabel_time: bool = True,
    ) -> Segments:
        """``n`` segments of up to ``max_len`` consecutive transitions of one episode each.

        Start and length are drawn as in the module docstring; vectorized gather, no loop
        over segments or steps.  Returns :class:`Segments` padded to ``Lmax = max(length)``.

        Held-out episodes: with ``holdout_every = k > 0``, the episodes whose id is a multiple
        of ``k`` form the held-out split.  ``split="train"`` draws starts only from the other
        episodes, ``split="heldout"`` only from those (rejection sampling: the start is drawn
        uniformly among the stored transitions of the split); ``"all"`` ignores the split.
        Raises ``ValueError`` if the split holds no stored transition.

        ``relabel_time`` (with ``time_feature``): relabel the remaining time as if the time
        limit fell after the segment (paper, module docstring); False keeps the stored one.
        """
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        if max_len < 1:
            raise ValueError(f"max_len must be >= 1, got {max_len}")
        if split not in ("all", "train", "heldout"):
            raise ValueError(f"split={split!r}, expected 'all', 'train' or 'heldout'")
        if holdout_every < 0 or (split != "all" and holdout_every < 1):
            raise ValueError(f"holdout_every={holdout_every}, expected >= 1 for split={split!r}")
        self._check_nonempty()
        cap = self.capacity
        oldest = self.total - self.size
        if split == "all":
            g0 = oldest + rng.integers(0, self.size, size=n)  # absolute start indices (n,)
        else:
            g0 = self._split_starts(n, rng, split == "heldout", holdout_every)
        window = g0[:, None] + np.arange(max_len)  # (n, max_len) absolute indices
        slots = window % cap
        # Same episode as the start and not past the newest transition.  Episodes are
        # contiguous in absolute index, so the valid steps form a prefix of the window.
        valid = (window < self.total) & (self.episode[slots] == self.episode[slots[:, :1]])
        length = valid.sum(axis=1)
        lmax = int(length.max())
        slots = slots[:, :lmax]
        mask = valid[:, :lmax]
        obs = self.obs[slots]  # (n, lmax, obs_dim)
        obs[~mask] = 0.0
        reward = np.where(mask, self.reward[slots], np.float32(0.0))
        if self.time_feature and relabel_time:
            j = np.arange(lmax)
            remaining = (length[:, None] - j[None, :]) / np.float32(self.time_limit)
            obs[..., -1] = np.where(mask, remaining, 0.0).astype(np.float32)
        return Segments(
            obs=self._tensor(obs),
            reward=self._tensor(reward.astype(np.float32, copy=False)),
            length=self._tensor(length.astype(np.int64, copy=False)),
            mask=self._tensor(mask),
        )

    def _split_starts(
        self, n: int, rng: np.random.Generator, heldout: bool, k: int
    ) -> np.ndarray:
        """(n,) absolute start indices drawn uniformly among the split's stored transitions."""
        oldest = self.total - self.size
        stored = self.episode[: self.size] if self.size < self.capacity else self.episode
        in_split = (stored % k == 0) == heldout
        frac = float(in_split.mean())
        if frac == 0.0:
            name = "heldout" if heldout else "train"
            raise ValueError(f"split={name!r}: no stored transition (holdout_every={k})")
        out = np.empty(0, dtype=np.int64)
        while out.size < n:  # a few rounds: each draws about 2n accepted candidates
            m = int(np.ceil(2 * (n - out.size) / frac)) + 8
            g = oldest + rng.integers(0, self.size, size=m)
            ok = (self.episode[g % self.capacity] % k == 0) == heldout
            out = np.concatenate([out, g[ok]])
        return out[:n]

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything needed to resume, as numpy arrays only (``np.savez``-ready, no pickle).

        Stores the filled part of the storage (``size`` rows; while the buffer is not full
        these are slots ``0 .. size - 1``), the pointers and the configuration
        (``time_limit`` is stored as -1 when None).
        """
        n = self.size
        d = {name: getattr(self, name)[:n].copy() for name in _ARRAYS}
        for name in ("ptr", "size", "total", "current_episode", "obs_dim", "act_dim", "capacity"):
            d[name] = np.array(getattr(self, name), dtype=np.int64)
        d["time_feature"] = np.array(self.time_feature)
        d["time_limit"] = np.array(
            -1 if self.time_limit is None else self.time_limit, dtype=np.int64
        )
        return d

    def load_state_dict(self, d: dict) -> None:
        """Restore from :meth:`state_dict` (also accepts the dict of an ``np.load`` of it)."""
        missing = [k for k in (*_ARRAYS, "ptr", "size", "total", "current_episode") if k not in d]
        if missing:
            raise ValueError(f"buffer state_dict lacks keys {missing}")
        for name in ("obs_dim", "act_dim", "capacity"):
            if name in d and int(d[name]) != getattr(self, name):
                raise ValueError(
                    f"buffer state_dict has {name}={int(d[name])}, this buffer has "
                    f"{name}={getattr(self, name)}"
                )
        if "time_feature" in d and bool(d["time_feature"]) != self.time_feature:
            raise ValueError(
                f"buffer state_dict has time_feature={bool(d['time_feature'])}, this buffer has "
                f"time_feature={self.time_feature}"
            )
        if "time_limit" in d:
            tl = int(d["time_limit"])
            if (None if tl == -1 else tl) != self.time_limit:
                raise ValueError(
                    f"buffer state_dict has time_limit={tl}, this buffer has "
                    f"time_limit={self.time_limit}"
                )
        size = int(d["size"])
        if not 0 <= size <= self.capacity:
            raise ValueError(f"buffer state_dict has size={size}, capacity is {self.capacity}")
        for name in _ARRAYS:
            arr = np.asarray(d[name])
            target = getattr(self, name)
            if arr.shape != (size, *target.shape[1:]):
                raise ValueError(
                    f"buffer state_dict[{name!r}] has shape {arr.shape}, expected "
                    f"{(size, *target.shape[1:])}"
                )
            target[:size] = arr
            target[size:] = 0
        self.size = size
        self.ptr = int(d["ptr"])
        self.total = int(d["total"])
        self.current_episode = int(d["current_episode"])
