"""Finite-horizon TD3 with reward tweaking (paper Sec. 5.2, Algorithm 1, appendix).

One environment, our own loop (explicit terminated / truncated, no vector autoreset)::

    for t in steps:
        a_t = uniform (t < start_steps) or clip(pi(s_t) + N(0, expl_noise))
        store (s_t, a_t, r_t, s_{t+1}), bootstrap per rt.deep.envs.bootstrap_mask
        TD3 update with r_t, or with r~(s_t) once t >= tweak_warmup (reward tweaking)
        every tweak_every steps: one ranking step of r~ on sampled segments
        every eval_every steps: evaluate, diagnostics of r~, checkpoint best actor
        every checkpoint_every steps: full atomic checkpoint (resume gives identical numbers)

Determinism: every random draw comes from the run's numpy Generator ``rng`` (actions,
exploration noise, batches, segments, env reset seeds) or from one ``torch.Generator``
(target-policy noise, ranking pairs); networks are initialised from ``torch.manual_seed``.
The env is reseeded from ``rng`` at every reset; a checkpoint mid-episode stores that
episode's seed and actions and a resume replays them, so no env RNG needs pickling.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from rt.deep import runs
from rt.deep.buffer import EpisodeReplayBuffer
from rt.deep.envs import MODES, bootstrap_mask, check_mode, make_env, time_limit
from rt.deep.fast_td3 import FastTD3
from rt.deep.fast_tweaker import fast_tweaker_update
from rt.deep.td3 import Actor, TD3Agent, TD3Config, policy_action, td3_update
from rt.deep.tweaker import RewardTweaker, ranking_diagnostics

TD3_IMPLS: tuple[str, ...] = ("reference", "fused")


def _h(text: str, **kw) -> dict:
    return {"help": text, **kw}


@dataclass
class TrainConfig:
    """All options of ``rt deep train`` (defaults: TD3 paper and reward-tweaking appendix)."""

    env: str = field(default="Hopper-v5", metadata=_h("gymnasium environment id"))
    gamma: float = field(default=0.99, metadata=_h("discount of the TD3 critic"))
    mode: str = field(default="finite", metadata=_h(
        "finite: time limit ends the return, remaining time in the state (paper); "
        "infinite: time limit bootstraps, no time feature (sfujim TD3)", choices=MODES))
    total_steps: int = field(default=1_000_000, metadata=_h("environment steps"))
    seed: int = field(default=0, metadata=_h("random seed"))
    start_steps: int = field(default=25_000, metadata=_h(
        "uniformly random actions before this step; learning starts here"))
    batch_size: int = field(default=256, metadata=_h("TD3 minibatch size"))
    hidden: tuple[int, ...] = field(default=(256, 256), metadata=_h("actor / critic widths"))
    lr: float = field(default=3e-4, metadata=_h("actor and critic Adam learning rate"))
    tau: float = field(default=0.005, metadata=_h("target network Polyak rate"))
    policy_noise: float = field(default=0.2, metadata=_h("target policy smoothing noise std"))
    noise_clip: float = field(default=0.5, metadata=_h("target policy noise clip"))
    policy_delay: int = field(default=2, metadata=_h("critic updates per actor update"))
    expl_noise: float = field(default=0.1, metadata=_h("exploration noise std (action units)"))
    buffer_size: int = field(default=1_000_000, metadata=_h("replay capacity (transitions)"))
    eval_every: int = field(default=5000, metadata=_h("evaluate every this many steps"))
    eval_episodes: int = field(default=10, metadata=_h("deterministic episodes per evaluation"))
    final_episodes: int = field(default=100, metadata=_h(
        "episodes of the final re-evaluation of the best and of the last policy"))
    tweak: bool = field(default=False, metadata=_h("learn r~ and use it in the critic target"))
    tweak_every: int = field(default=4, metadata=_h("env steps between tweaker updates"))
    tweak_segments: int = field(default=256, metadata=_h("segments per tweaker update"))
    tweak_max_len: int = field(default=100, metadata=_h("max states per segment (L)"))
    tweak_pairs: int = field(default=4096, metadata=_h("ranking pairs per tweaker update"))
    tweak_lr: float = field(default=3e-4, metadata=_h("tweaker Adam learning rate"))
    tweak_hidden: tuple[int, ...] = field(default=(256, 256, 256), metadata=_h("tweaker widths"))
    tweak_warmup: int = field(default=50_000, metadata=_h(
        "env step from which r~(s_t) replaces r_t in the critic target"))
    tweak_holdout_every: int = field(default=10, metadata=_h(
        "every k-th episode is held out of the tweaker's training; its segments give the "
        "held-out ranking diagnostics (0: no hold-out, diagnostics on training data)"))
    tweak_precision: str = field(default="auto", metadata=_h(
        "tweaker update arithmetic: auto (bf16 autocast where the CPU has AMX, else fp32), "
        "fp32 (bit-identical to the reference update) or bf16 (forced)",
        choices=("auto", "fp32", "bf16")))
    td3_impl: str = field(default="reference", metadata=_h(
        "TD3 update: reference (rt.deep.td3.td3_update) or fused (rt.deep.fast_td3.FastTD3: "
        "stacked twin critics, foreach Adam, one functional step; equal to the reference "
        "within float rounding; uncompiled fp32 it is only 0-5%% faster end to end, its "
        "gains come with --compile and --td3-precision bf16)", choices=TD3_IMPLS))
    td3_precision: str = field(default="fp32", metadata=_h(
        "fused TD3 arithmetic: fp32, or bf16 autocast with fp32 master weights and Adam "
        "(experimental: not shown to learn as well; gradients differ ~5%%)",
        choices=("fp32", "bf16")))
    compile: bool = field(default=False, metadata=_h(
        "torch.compile the fused TD3 step (td3_impl fused; about 25 s cold, 5 s with a warm "
        "inductor cache; Hopper steps/s 1.24x the reference in fp32, 1.8x in bf16) and the "
        "bf16 tweaker MLP (15 s cold, 4 s warm; update 1.3x faster)"))
    run_dir: str = field(default="", metadata=_h(
        "run folder (default runs/<env>-g<gamma>-<mode>[-rt]-s<seed>)"))
    resume: bool = field(default=False, metadata=_h("continue from run_dir/checkpoint.pt"))
    checkpoint_every: int = field(default=50_000, metadata=_h("full checkpoint every k steps"))
    threads: int = field(default=1, metadata=_h("torch threads"))
    progress: bool = field(default=True, metadata=_h("show a tqdm progress bar"))

    def __post_init__(self) -> None:
        check_mode(self.mode)
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma={self.gamma}, expected in [0, 1]")
        for name in ("total_steps", "batch_size", "policy_delay", "buffer_size", "eval_every",
                     "eval_episodes", "tweak_every", "tweak_segments", "tweak_max_len",
                     "tweak_pairs", "checkpoint_every", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}, expected >= 1")
        if self.td3_impl not in TD3_IMPLS:
            raise ValueError(f"td3_impl={self.td3_impl!r}, expected one of {TD3_IMPLS}")
        if self.td3_precision not in ("fp32", "bf16"):
            raise ValueError(f"td3_precision={self.td3_precision!r}, expected 'fp32' or 'bf16'")
        if self.td3_impl == "reference" and self.td3_precision != "fp32":
            raise ValueError("td3_impl='reference' runs fp32 only: td3_precision="
                             f"{self.td3_precision!r}")
        for name in ("start_steps", "tweak_warmup", "final_episodes", "tweak_holdout_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)}, expected >= 0")

    def td3(self) -> TD3Config:
        return TD3Config(hidden=tuple(self.hidden), lr=self.lr, tau=self.tau,
                         policy_noise=self.policy_noise, noise_clip=self.noise_clip,
                         policy_delay=self.policy_delay, expl_noise=self.expl_noise)

    def default_run_dir(self) -> Path:
        name = self.env.replace("/", "_")
        tag = "-rt" if self.tweak else ""
        return Path("runs") / f"{name}-g{self.gamma}-{self.mode}{tag}-s{self.seed}"


class ActionScale:
    """Map the agent's [-1, 1]^k to the env's Box ``[low, high]`` (affine)."""

    def __init__(self, space) -> None:
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"action space {space} must be bounded")
        self.mid, self.half = (high + low) / 2, (high - low) / 2

    def __call__(self, a: np.ndarray) -> np.ndarray:
        return (self.mid + self.half * a).astype(np.float32)


def evaluate(actor: Actor, env, scale: ActionScale, seeds: list[int]) -> np.ndarray:
    """True total reward of the deterministic policy ``actor``, one episode per reset seed.

    Returns (len(seeds),) episode returns (undiscounted sums of the env's rewards).
    """
    out = np.empty(len(seeds))
    for i, s in enumerate(seeds):
        obs, _ = env.reset(seed=int(s))
        total, done = 0.0, False
        while not done:
            a = policy_action(actor, obs)
            obs, r, terminated, truncated, _ = env.step(scale(a))
            total += float(r)
            done = terminated or truncated
        out[i] = total
    return out


def eval_seeds(seed: int, n: int, final: bool = False) -> list[int]:
    """Reset seeds of the evaluation episodes: fixed per run; the final re-evaluation uses
    fresh ones (the best checkpoint was chosen on the training-time ones)."""
    base = seed * 1_000_003 + (20_000_000 if final else 10_000_000)
    return [base + i for i in range(n)]


class Trainer:
    """State of one run: env, agent, tweaker, buffer, RNGs, counters, eval history."""

    def __init__(self, cfg: TrainConfig, run_dir: Path) -> None:
        self.cfg, self.run_dir = cfg, run_dir
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.env = make_env(cfg.env, cfg.mode)
        self.eval_env = make_env(cfg.env, cfg.mode)
        self.T = time_limit(self.env)
        self.scale = ActionScale(self.env.action_space)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.act_dim = int(np.prod(self.env.action_space.shape))
        self.agent = TD3Agent(self.obs_dim, self.act_dim, cfg.td3())
        # the fused path owns critic, targets and Adam states; state_dict() syncs them back
        self.fast = (FastTD3(self.agent, precision=cfg.td3_precision, compile=cfg.compile)
                     if cfg.td3_impl == "fused" else None)
        self.tweaker = RewardTweaker(self.obs_dim, tuple(cfg.tweak_hidden)) if cfg.tweak else None
        self.tweak_opt = (torch.optim.Adam(self.tweaker.parameters(), lr=cfg.tweak_lr)
                          if self.tweaker is not None else None)
        self.buffer = EpisodeReplayBuffer(
            self.obs_dim, self.act_dim, min(cfg.buffer_size, cfg.total_steps),
            time_feature=cfg.mode == "finite", time_limit=self.T if cfg.mode == "finite" else None)
        self.step = 0
        self.n_updates = 0
        self.episodes = 0
        self.evals: list[dict[str, float]] = []
        self.best = -math.inf
        self.best_state: dict | None = None  # what best_actor.pt holds
        self.last_td3: dict[str, float] = {}
        self.last_rank: dict[str, float] = {}
        self._begin_episode()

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
    def env_step(self) -> None:
        cfg = self.cfg
        if self.step < cfg.start_steps:
            a = self.rng.uniform(-1.0, 1.0, self.act_dim).astype(np.float32)
        else:
            a = self.agent.act(self.obs, cfg.expl_noise * self.rng.standard_normal(self.act_dim))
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
            self._begin_episode()

    def learn(self) -> None:
        """TD3 update (r or r~) and, every ``tweak_every`` steps, one tweaker update."""
        cfg = self.cfg
        if self.step < cfg.start_steps:
            return
        batch = self.buffer.sample(cfg.batch_size, self.rng)
        reward = None
        if self.tweaker is not None and self.step >= cfg.tweak_warmup:
            with torch.no_grad():
                reward = self.tweaker(batch.obs)  # r~(s_t), the contract of rt.deep.tweaker
        self.n_updates += 1
        actor_step = self.n_updates % cfg.policy_delay == 0
        if self.fast is None:
            self.last_td3 = td3_update(self.agent, batch, cfg.gamma, reward,
                                       update_actor=actor_step, generator=self.gen)
        else:
            self.last_td3 = self.fast.update(batch, cfg.gamma, reward, update_actor=actor_step,
                                             generator=self.gen)
        if self.tweaker is not None and self.step % cfg.tweak_every == 0:
            segs = self.buffer.sample_segments(
                cfg.tweak_segments, cfg.tweak_max_len, self.rng,
                split="train" if cfg.tweak_holdout_every else "all",
                holdout_every=cfg.tweak_holdout_every)
            st = fast_tweaker_update(self.tweaker, self.tweak_opt, segs, cfg.gamma,
                                     cfg.tweak_pairs, self.gen, precision=cfg.tweak_precision,
                                     compile=cfg.compile)
            self.last_rank = {"rank_loss": st.loss, "rank_accuracy": st.accuracy}

    # ------------------------------------------------------------------ evaluation
    def evaluate_now(self) -> dict[str, float]:
        cfg = self.cfg
        returns = evaluate(self.agent.actor, self.eval_env, self.scale,
                           eval_seeds(cfg.seed, cfg.eval_episodes))
        row = {"step": float(self.step), "return_mean": float(returns.mean()),
               "return_std": float(returns.std()), "return_min": float(returns.min()),
               "return_max": float(returns.max()), "episodes": float(self.episodes),
               "critic_loss": self.last_td3.get("critic_loss", math.nan),
               "q1": self.last_td3.get("q1", math.nan)}
        if self.tweaker is not None:
            row.update(self.heldout_diagnostics())
        self.evals.append(row)
        if row["return_mean"] > self.best:
            self.best = row["return_mean"]
            self.best_state = {"actor": {k: v.clone() for k, v in
                                         self.agent.actor.state_dict().items()},
                               "step": self.step, "return_mean": self.best}
            runs.save_atomic(self.best_state, self.run_dir / runs.BEST)
        return row

    def heldout_diagnostics(self) -> dict[str, float]:
        """Ranking diagnostics of r~ on segments of held-out episodes (NaN before any).

        With ``tweak_holdout_every = 0`` they come from the training data instead.
        """
        cfg = self.cfg
        split = "heldout" if cfg.tweak_holdout_every else "all"
        try:
            segs = self.buffer.sample_segments(cfg.tweak_segments, cfg.tweak_max_len, self.rng,
                                               split=split,
                                               holdout_every=cfg.tweak_holdout_every)
        except ValueError:  # no held-out episode stored yet
            return dict.fromkeys(("rank_loss", "rank_accuracy", "tie_fraction",
                                  "return_correlation"), math.nan)
        st = ranking_diagnostics(self.tweaker, segs, cfg.gamma, cfg.tweak_pairs, self.gen)
        return {"rank_loss": st.loss, "rank_accuracy": st.accuracy,
                "tie_fraction": st.tie_fraction, "return_correlation": st.return_correlation}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        if self.fast is not None:
            self.fast.sync_to_agent()  # fused critic, targets, Adam states -> the agent
        return {
            "step": self.step, "n_updates": self.n_updates, "episodes": self.episodes,
            "agent": self.agent.state_dict(), "agent_optim": self.agent.optim_state_dict(),
            "tweaker": None if self.tweaker is None else self.tweaker.state_dict(),
            "tweak_opt": None if self.tweak_opt is None else self.tweak_opt.state_dict(),
            "buffer": runs.arrays_to_tensors(self.buffer.state_dict()),
            "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
            "gen": self.gen.get_state(),
            "ep_seed": self.ep_seed,
            "ep_actions": torch.from_numpy(np.array(self.ep_actions, np.float32).reshape(
                -1, self.act_dim)),
            "evals": self.evals, "best": self.best, "best_state": self.best_state,
            "last_td3": self.last_td3, "last_rank": self.last_rank,
        }

    def load_state_dict(self, d: dict) -> None:
        self.step, self.n_updates, self.episodes = d["step"], d["n_updates"], d["episodes"]
        self.agent.load_state_dict(d["agent"])
        self.agent.load_optim_state_dict(d["agent_optim"])
        if self.fast is not None:
            self.fast.load_from_agent()
        if self.tweaker is not None:
            self.tweaker.load_state_dict(d["tweaker"])
            self.tweak_opt.load_state_dict(d["tweak_opt"])
        self.buffer.load_state_dict(runs.tensors_to_arrays(d["buffer"]))
        self.rng.bit_generator.state = d["rng"]
        torch.set_rng_state(d["torch_rng"])
        self.gen.set_state(d["gen"])
        self.ep_seed = int(d["ep_seed"])
        self.ep_actions = list(d["ep_actions"].numpy())
        self.evals, self.best = list(d["evals"]), float(d["best"])
        self.best_state = d["best_state"]
        if self.best_state is not None:  # undo a best_actor.pt written after the checkpoint
            runs.save_atomic(self.best_state, self.run_dir / runs.BEST)
        self.last_td3, self.last_rank = dict(d["last_td3"]), dict(d["last_rank"])
        self._replay_episode()

    def save_checkpoint(self) -> Path:
        return runs.save_atomic(self.state_dict(), self.run_dir / runs.CHECKPOINT)


def _hparam_table(cfg: TrainConfig) -> str:
    rows = "\n".join(f"|{k}|{v}|" for k, v in dataclasses.asdict(cfg).items())
    return "|param|value|\n|-|-|\n" + rows


def train(cfg: TrainConfig, *, stop_at: int | None = None) -> Path:
    """Run (or resume) training; returns the run folder.

    ``stop_at`` (tests only) returns after that many env steps without the final
    evaluation, as if the process had been killed there.
    """
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    run_dir = Path(cfg.run_dir) if cfg.run_dir else cfg.default_run_dir()
    run_dir.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(cfg, run_dir)
    if cfg.resume:
        if not (run_dir / runs.CHECKPOINT).exists():
            raise ValueError(f"--resume: no {runs.CHECKPOINT} in {run_dir}")
        runs.check_resumable(run_dir, cfg, ignore=("resume", "run_dir", "progress"))
        trainer.load_state_dict(runs.load(run_dir / runs.CHECKPOINT))
        runs.write_evals(run_dir, trainer.evals)  # drop rows written after the checkpoint
    else:
        if (run_dir / runs.CHECKPOINT).exists():
            raise ValueError(f"run_dir={str(run_dir)!r} already holds a run: pass --resume "
                             "or choose another --run-dir")
        runs.write_config(run_dir, cfg)
    writer = SummaryWriter(str(run_dir / runs.TB), purge_step=trainer.step or None)
    if not cfg.resume:
        writer.add_text("hyperparameters", _hparam_table(cfg))
    title = f"{cfg.env} gamma={cfg.gamma} {cfg.mode}{' +RT' if cfg.tweak else ''}"

    bar = tqdm(total=cfg.total_steps, initial=trainer.step, disable=not cfg.progress,
               unit="step", dynamic_ncols=True, smoothing=0.05)
    t0, s0 = time.perf_counter(), trainer.step
    with _signals_as_flag() as stop:
        while trainer.step < cfg.total_steps:
            if stop_at is not None and trainer.step >= stop_at:
                bar.close()
                writer.close()
                return run_dir
            if stop:  # SIGTERM / SIGINT: checkpoint now, so that --resume loses nothing
                path = trainer.save_checkpoint()
                bar.close()
                writer.close()
                print(f"[rt] stopped by signal {stop[0]} at step {trainer.step}; checkpoint "
                      f"{path}; continue with --resume", file=sys.stderr)
                return run_dir
            _train_step(trainer, cfg, run_dir, writer, bar, title, t0, s0)
    bar.close()

    final = final_evaluation(trainer)
    runs.write_json(run_dir / runs.FINAL, final)
    writer.add_scalar("final/best_mean", final["best"]["mean"], trainer.step)
    writer.add_scalar("final/last_mean", final["last"]["mean"], trainer.step)
    writer.close()
    trainer.save_checkpoint()
    return run_dir


def _train_step(trainer: Trainer, cfg: TrainConfig, run_dir: Path, writer, bar, title: str,
                t0: float, s0: int) -> None:
    """One environment step of the loop: act, learn, and evaluate / checkpoint when due."""
    trainer.env_step()
    trainer.learn()
    trainer.step += 1
    bar.update(1)
    if trainer.step % cfg.eval_every == 0 or trainer.step == cfg.total_steps:
        row = trainer.evaluate_now()
        runs.write_evals(run_dir, trainer.evals)
        runs.plot_learning_curve(run_dir, trainer.evals, title)
        sps = (trainer.step - s0) / max(time.perf_counter() - t0, 1e-9)
        for k, v in row.items():
            if k != "step" and not math.isnan(v):
                writer.add_scalar(f"eval/{k}", v, trainer.step)
        writer.add_scalar("charts/steps_per_second", sps, trainer.step)
        bar.set_postfix(ret=f"{row['return_mean']:.1f}", best=f"{trainer.best:.1f}")
    if trainer.step % cfg.checkpoint_every == 0:
        trainer.save_checkpoint()


@contextlib.contextmanager
def _signals_as_flag():
    """While training, SIGTERM and SIGINT append their number to the yielded list instead of
    killing the process; the loop then writes a checkpoint and returns (main thread only)."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    previous = {sig: signal.signal(sig, lambda signum, frame: caught.append(signum))
                for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield caught
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def final_evaluation(trainer: Trainer) -> dict:
    """Re-evaluate the best checkpoint and the last policy over ``final_episodes`` fresh
    episodes (paper: "we re-evaluate (over 100 episodes) the policy believed to be best")."""
    cfg = trainer.cfg
    out: dict = {}
    seeds = eval_seeds(cfg.seed, cfg.final_episodes, final=True)
    if cfg.final_episodes == 0:
        return {"best": {"mean": math.nan}, "last": {"mean": math.nan}}
    best_state = runs.load(trainer.run_dir / runs.BEST)
    best_actor = TD3Agent(trainer.obs_dim, trainer.act_dim, cfg.td3()).actor
    best_actor.load_state_dict(best_state["actor"])
    for name, actor in (("best", best_actor), ("last", trainer.agent.actor)):
        ret = evaluate(actor, trainer.eval_env, trainer.scale, seeds)
        out[name] = {"mean": float(ret.mean()), "std": float(ret.std()),
                     "min": float(ret.min()), "max": float(ret.max()), "episodes": len(seeds)}
    out["best"]["step"] = int(best_state["step"])
    out["best"]["train_eval_mean"] = float(best_state["return_mean"])
    return out
