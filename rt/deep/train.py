"""Finite-horizon TD3 with reward tweaking (paper Sec. 5.2, Algorithm 1, appendix).

One environment, our own loop (explicit terminated / truncated, no vector autoreset)::

    for t in steps:
        a_t = uniform (t < start_steps) or clip(pi(s_t) + N(0, expl_noise))
        store (s_t, a_t, r_t, s_{t+1}), bootstrap per rt.deep.envs.bootstrap_mask
        TD3 update with r_t, or with r~(s_t) once t >= tweak_warmup (reward tweaking; as
            transformed by rt.deep.tweaker.reward_as_used: --tweak-standardize,
            --tweak-combine / --tweak-beta; --tweak-bound is inside r~), or with r_t + c
            (--alive-bonus c, the control without r~)
        every tweak_every steps: one ranking step of r~ on sampled segments
        every eval_every steps: evaluate, diagnostics of r~, checkpoint best actor
        every checkpoint_every steps: full atomic checkpoint (resume gives identical numbers)

The options are :class:`rt.deep.config.TrainConfig` (torch-free: read and checked without this
module); the evaluation episodes, their reset seeds and the final re-evaluation are
:mod:`rt.deep.evaluate`; the run folder's files :mod:`rt.deep.runs`, the layout of
``best_actor.pt`` / ``last_actor.pt`` :func:`rt.deep.load.policy_file`; the folder around the
loop (opened, logged, finished; signals) :mod:`rt.deep.session`.

Determinism: every random draw of TD3 comes from the run's numpy Generator ``rng``
(actions, exploration noise, batches, env reset seeds) or from one ``torch.Generator``
``gen`` (target-policy noise); its networks are initialised from ``torch.manual_seed``.
The tweaker has streams of its own (issue 14): ``tweak_rng`` (numpy: training and held-out
segments), ``tweak_gen`` (torch: ranking pairs) and its initial weights, all derived from
the seed by :func:`tweak_seeds`; so a run with ``--tweak`` makes exactly the draws of TD3
without it, and both are identical until r~ is first used (step ``tweak_warmup``).
The env is reseeded from ``rng`` at every reset; a checkpoint mid-episode stores that
episode's seed and actions and a resume replays them, so no env RNG needs pickling.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from rt.deep import checkpoints, run_files, runs
from rt.deep.buffer import EpisodeReplayBuffer
from rt.deep.config import TrainConfig, TweakerConfig
from rt.deep.cpu import release_free_memory, setup_cpu
from rt.deep.device import resolve_device
from rt.deep.envs import bootstrap_mask, make_env, time_limit
from rt.deep.evaluate import (
    ActionScale,
    _Stopped,
    check_env,
    check_spaces,
    eval_seeds,
    evaluate_episodes,
    final_evaluation,
)
from rt.deep.load import load_run, policy_file
from rt.deep.pairs import PairSampler
from rt.deep.session import after_step, finish_run, open_run, open_writer, signals_as_flag
from rt.deep.stats import pearson
from rt.deep.td3 import TD3Agent
from rt.deep.tweaker import RewardTweaker, ranking_diagnostics, reward_as_used, tweaker_update

#: Ranking diagnostics of r~ on held-out segments (columns of ``evals.csv``).
HELDOUT_COLUMNS = ("rank_loss", "rank_accuracy", "tie_fraction", "return_correlation",
                   "rank_accuracy_constant", "rank_accuracy_equal_length",
                   "equal_length_fraction", "rank_accuracy_own", "rank_accuracy_constant_own")
#: r~ on the last TD3 batch (columns of ``evals.csv``).
REWARD_COLUMNS = ("r_tilde_mean", "r_tilde_std", "r_tilde_min", "r_tilde_max", "r_mean",
                  "r_tilde_r_correlation", "tweak_loss")


def tweak_seeds(seed: int) -> tuple[np.random.SeedSequence, int, int]:
    """The tweaker's own streams of run seed ``seed``: ``(numpy seed sequence of
    tweak_rng, seed of tweak_gen, seed of its initial weights)``, from
    ``SeedSequence([seed, 0x7E4A])`` (independent of the TD3 streams)."""
    ss = np.random.SeedSequence([int(seed), 0x7E4A])
    pair_seed, init_seed = (int(x) >> 1 for x in ss.generate_state(2, np.uint64))
    return ss, pair_seed, init_seed


class Trainer:
    """State of one run: env, agent, tweaker, buffer, RNGs, counters, eval history."""

    def __init__(self, cfg: TrainConfig, run_dir: Path) -> None:
        self.cfg, self.run_dir = cfg, run_dir
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        ss, pair_seed, init_seed = tweak_seeds(cfg.seed)
        self.tweak_rng = np.random.default_rng(ss)
        self.tweak_gen = torch.Generator().manual_seed(pair_seed)
        self.env = make_env(cfg.env, cfg.mode)
        self.eval_env = make_env(cfg.env, cfg.mode)
        check_spaces(cfg.env, self.env)
        self.T = time_limit(self.env)
        self.scale = ActionScale.from_space(self.env.action_space)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.act_dim = int(np.prod(self.env.action_space.shape))
        self.device = resolve_device(cfg.run.device)
        self.agent = TD3Agent(self.obs_dim, self.act_dim, cfg.td3, device=self.device)
        tw = cfg.tweaker
        self.tweaker = None
        if cfg.tweak:  # initial weights from its own seed; the global torch RNG untouched
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(init_seed)
                self.tweaker = RewardTweaker(self.obs_dim, tw.hidden, bound=tw.bound
                                             ).to(self.device)
        #: how r~ enters the critic's reward (combine, beta, standardize): this run's
        #: options, or with --reward-from those of the run the frozen r~ comes from
        self.use = tw
        self.frozen = bool(cfg.reward_from)  # r~ of another run, never updated here
        #: the checkpoint a resume of a frozen-r~ run read first (its r~ and its options
        #: come from there, not from the source run, which may have changed or moved)
        self.resume_state: dict | None = None
        #: the run's evaluation seeding scheme (:func:`eval_seeds`; a resume reads the run's)
        self.eval_seeding = run_files.EVAL_SEEDING
        if self.frozen:
            self.tweaker, self.use = self._frozen_reward(cfg, run_dir)
            self.tweaker = self.tweaker.to(self.device)
        self.pairs = PairSampler(tw.pairing)  # the pairs of the ranking updates
        self.tweak_opt = (torch.optim.Adam(self.tweaker.parameters(), lr=tw.lr,
                                           weight_decay=tw.weight_decay)
                          if cfg.tweak else None)  # the tweaker is trained only with --tweak
        #: (a, b) of the standardization of r~ on the last TD3 batch (None: not used)
        self.reward_affine: tuple[float, float] | None = None
        self.buffer = EpisodeReplayBuffer(
            self.obs_dim, self.act_dim, min(cfg.buffer_size, cfg.total_steps),
            time_feature=cfg.mode == "finite", time_limit=self.T if cfg.mode == "finite" else None,
            device=str(self.device))
        self.step = 0
        self.n_updates = 0
        #: states the tweaker's updates evaluated so far (forward + backward each;
        #: rt.deep.tweaker.flops_per_row turns it into FLOPs)
        self.tweak_rows = 0
        #: wall seconds this run has trained for, summed over its processes (resumes); with
        #: other work on the cores it measures the run's cost there, not the code's speed
        #: (benchmarks/deep.py times that)
        self.train_seconds = 0.0
        #: runs trained in this process together (rt.deep.multiseed sets it): they share its
        #: wall time, so a process's env steps/s is this times each run's
        self.seeds_in_process = 1
        self._clock = time.perf_counter()
        #: (return, length) of the last :data:`RECENT` training episodes (with exploration
        #: noise; TensorBoard's rollout/ep_rew_mean, as Stable-Baselines3 logs it)
        self.recent_episodes: list[tuple[float, int]] = []
        self.episodes = 0
        self.evals: list[dict[str, float]] = []
        self.best = -math.inf
        self.best_state: dict | None = None  # what best_actor.pt holds
        self.last_td3: dict[str, float] = {}
        self.last_rank: dict[str, float] = {}
        self._last_batch = None
        self._begin_episode()

    def _frozen_reward(self, cfg: TrainConfig, run_dir: Path
                       ) -> tuple[RewardTweaker, TweakerConfig]:
        """The frozen r~ and the options it is used with: on a resume, those the run started
        with, from its own checkpoint (``frozen_use`` and ``tweaker``); else (a fresh run, or
        a checkpoint of a run without a frozen r~, which the resume check then refuses),
        from ``cfg.reward_from``."""
        ckpt = Path(run_dir) / runs.CHECKPOINT
        if cfg.run.resume and ckpt.exists():
            self.resume_state = checkpoints.load(ckpt)
            use = self.resume_state.get("frozen_use")
            if use is not None:
                tw = TweakerConfig(**{k: tuple(v) if isinstance(v, list) else v
                                      for k, v in use.items()})
                net = RewardTweaker(self.obs_dim, tw.hidden, bound=tw.bound)
                net.load_state_dict(self.resume_state["tweaker"])
                return net.requires_grad_(False), tw
        return _frozen_tweaker(cfg, self.obs_dim)

    # ------------------------------------------------------------------ episodes
    def _begin_episode(self) -> None:
        self.ep_seed = int(self.rng.integers(2**31 - 1))
        self.ep_actions: list[np.ndarray] = []
        self.obs, _ = self.env.reset(seed=self.ep_seed)
        self.ep_return, self.ep_len = 0.0, 0

    def _replay_episode(self) -> None:
        """Rebuild the env's mid-episode state from the episode's seed and actions."""
        self.obs, _ = self.env.reset(seed=self.ep_seed)
        self.ep_return, self.ep_len = 0.0, 0
        for a in self.ep_actions:
            self.obs, r, terminated, truncated, _ = self.env.step(self.scale(a))
            self.ep_return += float(r)
            self.ep_len += 1
            if terminated or truncated:
                raise ValueError("checkpoint replay ended the episode early: env is not "
                                 "deterministic given its reset seed")

    # ------------------------------------------------------------------ one env step
    def env_step(self, pi: np.ndarray | None = None) -> None:
        """One environment step: a uniform random action before ``start_steps``, then
        ``clip(pi(s) + noise, -1, 1)``. ``pi``: the deterministic action ``pi(s)`` of the
        current observation if the caller computed it (:mod:`rt.deep.multiseed`, for all
        seeds at once); the same draws from ``rng`` either way."""
        cfg = self.cfg
        if self.step < cfg.start_steps:
            a = self.rng.uniform(-1.0, 1.0, self.act_dim).astype(np.float32)
        elif pi is None:
            a = self.agent.act(self.obs,
                               cfg.td3.expl_noise * self.rng.standard_normal(self.act_dim))
        else:
            noise = cfg.td3.expl_noise * self.rng.standard_normal(self.act_dim)
            a = np.clip(pi + noise, -1.0, 1.0).astype(np.float32)
        next_obs, r, terminated, truncated, _ = self.env.step(self.scale(a))
        self.ep_actions.append(a)
        no_bootstrap = bootstrap_mask(terminated, truncated, cfg.mode) == 0.0
        self.buffer.add(self.obs, a, float(r), next_obs, terminated=no_bootstrap,
                        episode_end=terminated or truncated)
        self.obs = next_obs
        self.ep_return += float(r)
        self.ep_len += 1
        if terminated or truncated:
            self.episodes += 1
            self.recent_episodes = [*self.recent_episodes[-(RECENT - 1):],
                                    (self.ep_return, self.ep_len)]
            self._begin_episode()

    def learn(self) -> None:
        """TD3 update (r; the controls k r + c; or r~ as used) and, every ``tweak_every`` steps,
        one tweaker update (from the tweaker's own streams ``tweak_rng`` / ``tweak_gen``)."""
        prepared = self.td3_inputs()
        if prepared is None:
            return
        batch, reward, actor_step = prepared
        self.last_td3 = self.agent.update(batch, self.cfg.gamma, reward,
                                          update_actor=actor_step, generator=self.gen)
        self.tweak_step()

    def td3_inputs(self):
        """What this step's TD3 update takes, ``(batch, reward, update_actor)`` (the batch
        drawn from ``rng``; ``reward`` None for the env's r), or None before
        ``start_steps``; counts the update."""
        cfg, tw = self.cfg, self.cfg.tweaker
        if self.step < cfg.start_steps:
            return None
        batch = self.buffer.sample(cfg.batch_size, self.rng)
        self._last_batch = batch  # for reward_diagnostics at the next evaluation
        reward = None
        if self.tweaker is not None and (self.frozen or self.step >= tw.warmup):
            reward = self.critic_reward(batch)
        elif cfg.reward_scale != 1.0 or cfg.alive_bonus:  # the controls: TD3 on k r + c
            reward = cfg.reward_scale * batch.reward + cfg.alive_bonus  # (plain TD3: None, r)
        self.n_updates += 1
        return batch, reward, self.n_updates % cfg.td3.policy_delay == 0

    def tweak_step(self) -> None:
        """Every ``tweak_every`` steps (with ``--tweak``), one tweaker update."""
        cfg, tw = self.cfg, self.cfg.tweaker
        if self.tweak_opt is not None and self.step % tw.every == 0:
            segs = self.buffer.sample_segments(
                tw.segments, tw.max_len, self.tweak_rng,
                split="train" if tw.holdout_every else "all", holdout_every=tw.holdout_every,
                relabel_time=tw.time_labels == "relabel")
            st = tweaker_update(self.tweaker, self.tweak_opt, segs, cfg.gamma, tw.pairs,
                                self.tweak_gen, precision=tw.precision,
                                compile=tw.compile, sampler=self.pairs,
                                subsample=tw.subsample)
            self.last_rank = {"rank_loss": st.loss, "rank_accuracy": st.accuracy}
            self.tweak_rows += st.rows

    @torch.no_grad()
    def critic_reward(self, batch) -> torch.Tensor:
        """The reward of the critic target from r~(s_t) of ``batch``'s states ``s_t`` (the
        contract of :mod:`rt.deep.tweaker`; not ``s_{t+1}``), transformed by
        :func:`rt.deep.tweaker.reward_as_used` (standardization, combine); records the
        standardization's affine map in ``reward_affine``."""
        use = self.use
        reward, affine = reward_as_used(self.tweaker(batch.obs), batch.reward,
                                        combine=use.combine, beta=use.beta,
                                        standardize=use.standardize)
        self.reward_affine = affine
        return reward

    # ------------------------------------------------------------------ evaluation
    def evaluate_now(self) -> dict[str, float]:
        cfg = self.cfg
        ep = evaluate_episodes(self.agent.actor, self.eval_env, self.scale,
                               eval_seeds(cfg.seed, cfg.run.eval_episodes,
                                          scheme=self.eval_seeding),
                               reward=None if self.tweaker is None else self._r_tilde_of)
        returns = ep.returns
        row = {"step": float(self.step), "return_mean": float(returns.mean()),
               "return_std": float(returns.std()), "return_min": float(returns.min()),
               "return_max": float(returns.max()), "episodes": float(self.episodes),
               "episode_length": float(ep.lengths.mean()),
               "forward_distance": float(ep.distances.mean()),
               "mean_speed": float(ep.speeds.mean()),
               "critic_loss": self.last_td3.get("critic_loss", math.nan),
               "q1": self.last_td3.get("q1", math.nan)}
        if self.tweak_opt is not None:
            row.update(self.heldout_diagnostics())
        if self.tweaker is not None:
            row.update(self.reward_diagnostics())
            row["r_tilde_velocity_correlation"] = ep.velocity_correlation
        self.evals.append(row)
        if row["return_mean"] > self.best:
            self.best = row["return_mean"]
            # best_actor.pt: the actor and the r~ that was current with it (None without
            # tweaking), so that a run's best policy and its reward can be used together;
            # reward_affine: the standardization of r~ on the last TD3 batch (None if unused)
            self.best_state = self.policy_state(self.best)
            checkpoints.save_atomic(self.best_state, self.run_dir / runs.BEST)
        return row

    @torch.no_grad()
    def _r_tilde_of(self, obs: np.ndarray) -> np.ndarray:
        """r~ of evaluation states ``(n, d)`` (float32 numpy) -> ``(n,)``."""
        x = torch.from_numpy(np.ascontiguousarray(obs, np.float32)).to(self.device)
        return self.tweaker(x).cpu().numpy()

    def policy_state(self, return_mean: float) -> dict:
        """The layout of ``best_actor.pt`` and ``last_actor.pt``: CPU copies of the actor and
        of the r~ current with it (None without tweaking), the step, the evaluation return
        and ``reward_affine`` (the standardization of r~ on the last TD3 batch; None if
        unused), so that a policy and its reward can be used together."""
        return policy_file(
            {k: _cpu_copy(v) for k, v in self.agent.actor.state_dict().items()},
            None if self.tweaker is None else
            {k: _cpu_copy(v) for k, v in self.tweaker.state_dict().items()},
            self.step, return_mean, self.reward_affine, env=self.env_record())

    def env_record(self) -> dict:
        """:func:`rt.deep.checkpoints.env_record` of this run (env id, mode, the shapes of the
        observations and actions its networks see): recorded in every ``.pt`` file."""
        return checkpoints.env_record(self.cfg.env, self.cfg.mode, self.env)

    def heldout_diagnostics(self) -> dict[str, float]:
        """Ranking diagnostics of r~ on segments of held-out episodes (NaN before any).

        With ``tweak_holdout_every = 0`` they come from the training data instead.  The
        segments carry the time labels of training (``tweak_time_labels``); the pairs are
        the paper's all-offset pairs whatever ``tweak_pairing`` is, so that the columns mean
        the same in every run; ``rank_accuracy_own`` / ``rank_accuracy_constant_own`` are
        r~'s and the best constant's accuracy on pairs of the run's own ``tweak_pairing``
        drawn from the same segments (the paper's columns again for the paper's pairing).
        Draws come from the tweaker's streams and :meth:`diagnostics_generator` only.
        """
        cfg, tw = self.cfg, self.cfg.tweaker
        split = "heldout" if tw.holdout_every else "all"
        try:
            segs = self.buffer.sample_segments(tw.segments, tw.max_len, self.tweak_rng,
                                               split=split, holdout_every=tw.holdout_every,
                                               relabel_time=tw.time_labels == "relabel")
        except ValueError:  # no held-out episode stored yet
            return dict.fromkeys(HELDOUT_COLUMNS, math.nan)
        st = ranking_diagnostics(self.tweaker, segs, cfg.gamma, tw.pairs, self.tweak_gen)
        own = st  # the paper's pairing is the run's own
        if not self.pairs.is_paper:
            own = ranking_diagnostics(self.tweaker, segs, cfg.gamma, tw.pairs,
                                      self.diagnostics_generator(), sampler=self.pairs)
        return {"rank_loss": st.loss, "rank_accuracy": st.accuracy,
                "tie_fraction": st.tie_fraction, "return_correlation": st.return_correlation,
                "rank_accuracy_constant": st.constant_accuracy,
                "rank_accuracy_equal_length": st.equal_length_accuracy,
                "equal_length_fraction": st.equal_length_fraction,
                "rank_accuracy_own": own.accuracy,
                "rank_accuracy_constant_own": own.constant_accuracy}

    def diagnostics_generator(self) -> torch.Generator:
        """A generator for the pairs of the own-pairing diagnostic, seeded from (seed, step):
        it draws nothing from the training streams, so adding the diagnostic changed no
        run's training."""
        seed = int(np.random.SeedSequence([self.cfg.seed, self.step, 14]).generate_state(1)[0])
        return torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def reward_diagnostics(self) -> dict[str, float]:
        """r~ on the last TD3 batch against its true rewards: mean, std, min, max of r~, the
        mean of r and their correlation (NaN before the first batch). Draws no random
        numbers, so logging it changes no run."""
        batch = self._last_batch
        if batch is None or self.tweaker is None:
            return dict.fromkeys(REWARD_COLUMNS, math.nan)
        rt_ = self.tweaker(batch.obs).double()
        r = batch.reward.double()
        return {"r_tilde_mean": float(rt_.mean()), "r_tilde_std": float(rt_.std(unbiased=False)),
                "r_tilde_min": float(rt_.min()), "r_tilde_max": float(rt_.max()),
                "r_mean": float(r.mean()),
                "r_tilde_r_correlation": pearson(rt_.cpu().numpy(), r.cpu().numpy()),
                "tweak_loss": self.last_rank.get("rank_loss", math.nan)}

    # ------------------------------------------------------------------ checkpoints
    def elapsed(self) -> float:
        """:attr:`train_seconds`, brought up to now."""
        now = time.perf_counter()
        self.train_seconds += now - self._clock
        self._clock = now
        return self.train_seconds

    def state_dict(self) -> dict:
        return {
            "step": self.step, "n_updates": self.n_updates, "episodes": self.episodes,
            "tweak_rows": self.tweak_rows, "train_seconds": self.elapsed(),
            "recent_episodes": list(self.recent_episodes),
            "td3": self.agent.get_state(),
            "tweaker": None if self.tweaker is None else
            {k: _cpu_copy(v) for k, v in self.tweaker.state_dict().items()},
            "tweak_opt": None if self.tweak_opt is None else self.tweak_opt.state_dict(),
            "buffer": checkpoints.arrays_to_tensors(self.buffer.state_dict()),
            "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
            "gen": self.gen.get_state(),
            "tweak_rng": self.tweak_rng.bit_generator.state,
            "tweak_gen": self.tweak_gen.get_state(), "reward_affine": self.reward_affine,
            "ep_seed": self.ep_seed,
            "ep_actions": torch.from_numpy(np.array(self.ep_actions, np.float32).reshape(
                -1, self.act_dim)),
            "evals": self.evals, "best": self.best, "best_state": self.best_state,
            "last_td3": self.last_td3, "last_rank": self.last_rank,
            # how the frozen r~ of --reward-from is used: a resume needs no source run
            "frozen_use": dataclasses.asdict(self.use) if self.frozen else None,
            checkpoints.ENV: self.env_record(),
        }

    def load_state_dict(self, d: dict) -> None:
        self.step, self.n_updates, self.episodes = d["step"], d["n_updates"], d["episodes"]
        self.tweak_rows = int(d["tweak_rows"])
        self.train_seconds = float(d["train_seconds"])
        self._clock = time.perf_counter()
        self.recent_episodes = [(float(r), int(n)) for r, n in d["recent_episodes"]]
        self.agent.set_state(d["td3"])
        if self.tweaker is not None:  # a frozen r~ too: the one this run started with
            self.tweaker.load_state_dict(d["tweaker"])
        if self.tweak_opt is not None:
            self.tweak_opt.load_state_dict(d["tweak_opt"])
        self.buffer.load_state_dict(checkpoints.tensors_to_arrays(d["buffer"]))
        self.rng.bit_generator.state = d["rng"]
        torch.set_rng_state(d["torch_rng"])
        self.gen.set_state(d["gen"])
        self.tweak_rng.bit_generator.state = d["tweak_rng"]
        self.tweak_gen.set_state(d["tweak_gen"])
        self.reward_affine = d["reward_affine"]
        self.ep_seed = int(d["ep_seed"])
        self.ep_actions = list(d["ep_actions"].numpy())
        self.evals, self.best = list(d["evals"]), float(d["best"])
        self.best_state = d["best_state"]
        if self.best_state is not None:  # undo a best_actor.pt written after the checkpoint
            checkpoints.save_atomic(self.best_state, self.run_dir / runs.BEST)
        self.last_td3, self.last_rank = dict(d["last_td3"]), dict(d["last_rank"])
        self._replay_episode()

    def save_checkpoint(self) -> Path:
        path = checkpoints.save_atomic(self.state_dict(), self.run_dir / runs.CHECKPOINT,
                                keep_previous=True)
        release_free_memory()  # the copies of the state, ~5x the buffer: not kept in RSS
        return path


def _cpu_copy(v: torch.Tensor) -> torch.Tensor:
    """A CPU copy of ``v`` (files written from a GPU run load anywhere; on the CPU, a clone)."""
    return v.detach().to("cpu", copy=True)


def budget_warnings(cfg: TrainConfig) -> list[str]:
    """What a run's step budget leaves out, in words (``[]`` if nothing): a run that ends
    before TD3 learns (``start_steps >= total_steps``: random actions throughout) or before
    r~ enters the critic (``tweak_warmup >= total_steps`` with ``--tweak``). The defaults
    are the paper's 1M-step settings (25k random steps, r~ from 50k), so a short run with
    them learns nothing and scores like a random policy."""
    out = []
    hint = ("; shorten it for a short run (the testbed's settings: studies/testbed.toml, "
            "e.g. --start-steps 2000 --tweak-warmup 4000)")
    if cfg.start_steps >= cfg.total_steps:
        out.append(f"start_steps={cfg.start_steps} >= total_steps={cfg.total_steps}: every "
                   f"step is a random action and TD3 never learns{hint}")
    if cfg.tweak and cfg.tweaker.warmup >= cfg.total_steps:
        out.append(f"tweak_warmup={cfg.tweaker.warmup} >= total_steps={cfg.total_steps}: r~ is "
                   f"learned but never replaces r in the critic{hint}")
    return out


def train(cfg: TrainConfig, *, stop_at: int | None = None) -> Path:
    """Run (or resume) training; returns the run folder.

    Before anything is written: the env is made and checked, and the folder is locked
    (:class:`rt.deep.runs.RunLock`). A fresh run refuses a folder that holds a run unless
    ``run.overwrite``; ``run.resume`` continues from the checkpoint (a finished run is only
    reported). SIGTERM / SIGINT write a checkpoint and return (``final.json`` not written);
    the resume command is printed.

    ``stop_at`` (tests only) returns after that many env steps without the final
    evaluation, as if the process had been killed there.
    """
    from tqdm import tqdm

    setup_cpu(cfg.run.threads)  # the set-up the benchmarks measure with (rt.deep.cpu)
    check_env(cfg.env)
    for warning in budget_warnings(cfg):
        print(f"[rt] warning: {warning}", file=sys.stderr)
    run_dir = Path(cfg.run.run_dir) if cfg.run.run_dir else cfg.default_run_dir()
    trainer = Trainer(cfg, run_dir)  # env, spaces and networks built: nothing on disk yet
    run_dir.mkdir(parents=True, exist_ok=True)
    with runs.RunLock(run_dir):
        if open_run(trainer, cfg, run_dir):
            return run_dir
        writer, title = open_writer(trainer, cfg, run_dir)
        bar = tqdm(total=cfg.total_steps, initial=trainer.step, disable=not cfg.run.progress,
                   unit="step", dynamic_ncols=True, smoothing=0.05)
        t0, s0 = time.perf_counter(), trainer.step
        with signals_as_flag() as stop:
            while trainer.step < cfg.total_steps:
                if stop_at is not None and trainer.step >= stop_at:
                    bar.close()
                    writer.close()
                    return run_dir
                if stop:  # SIGTERM / SIGINT: checkpoint now, so that --resume loses nothing
                    break
                _train_step(trainer, cfg, run_dir, writer, bar, title, t0, s0)
            bar.close()
            final = None
            if not stop:
                with contextlib.suppress(_Stopped):  # a signal during the final evaluation
                    final = final_evaluation(trainer, stop)
            if stop:  # also when it came during the last step or the final evaluation
                path = trainer.save_checkpoint()
                writer.close()
                print(f"[rt] stopped by signal {stop[0]} at step {trainer.step}; checkpoint "
                      f"{path}; continue with:\n  {cfg.command(run_dir, resume=True)}",
                      file=sys.stderr)
                return run_dir
        finish_run(trainer, writer, final)
    return run_dir


def _frozen_tweaker(cfg: TrainConfig, obs_dim: int) -> tuple[RewardTweaker, TweakerConfig]:
    """The r~ of ``cfg.reward_from``'s best or last checkpoint (``reward_from_which``), frozen
    (``requires_grad`` off), and that run's tweaker options (how it used r~: bound, combine,
    beta, standardize).

    ``ValueError`` naming the option if the run is not a tweaking run of the same env and
    mode (its r~ would see other observations), or if this run also tweaks.
    """
    if cfg.tweak:
        raise ValueError(f"reward_from={cfg.reward_from!r} and tweak=True: a frozen r~ is not "
                         "trained; drop --tweak")
    src = load_run(cfg.reward_from, cfg.reward_from_which)
    if (src.config.env, src.config.mode) != (cfg.env, cfg.mode):
        raise ValueError(f"reward_from={cfg.reward_from!r} was trained on env="
                         f"{src.config.env!r}, mode={src.config.mode!r}, not env={cfg.env!r}, "
                         f"mode={cfg.mode!r}")
    if src.reward is None:
        raise ValueError(f"reward_from={cfg.reward_from!r} has no r~: {src.reward_note}")
    if not src.config.tweak:  # its r~ is loaded, but a frozen one of a third run
        raise ValueError(f"reward_from={cfg.reward_from!r} did not learn r~: it was paid the "
                         f"frozen r~ of reward_from={src.config.reward_from!r}; pass that run")
    tweaker = src.reward.tweaker
    if int(tweaker.obs_dim) != obs_dim:
        raise ValueError(f"reward_from={cfg.reward_from!r}: its r~ takes {tweaker.obs_dim} "
                         f"inputs, this env's observations have {obs_dim}")
    return tweaker.requires_grad_(False), src.config.tweaker


def finished(run_dir: Path) -> bool:
    """Whether the run in ``run_dir`` finished (its ``final.json`` exists)."""
    return (Path(run_dir) / runs.FINAL).exists()


#: Training episodes averaged in TensorBoard's rollout/ep_rew_mean (SB3's window).
RECENT = 100


def _train_step(trainer: Trainer, cfg: TrainConfig, run_dir: Path, writer, bar, title: str,
                t0: float, s0: int) -> None:
    """One environment step of the loop: act, learn, and evaluate / checkpoint when due."""
    trainer.env_step()
    trainer.learn()
    trainer.step += 1
    bar.update(1)
    after_step(trainer, writer, bar, title, t0, s0)


