"""Many seeds in one process: K independent runs whose TD3 networks are stacked.

``rt deep train --seeds 0-9`` (:func:`train_seeds`) trains K runs that differ only in their
seed. Each is a :class:`rt.deep.train.Trainer` of its own -- its env, replay buffer,
random streams (``rng``, ``gen``, the tweaker's), tweaker, evaluations and run folder, with
the folder's lock, checkpoints, checksums and ``--resume`` exactly as a single run's -- but
the K agents' parameters, target networks and Adam moments live in stacked tensors
``(K, ...)`` (:class:`StackedTD3`), of which each agent's own tensors are views. One TD3
step then updates all K at once: one ``torch.baddbmm`` per layer for the K actors and one
for the 2K critic heads, instead of K small updates that are bound by per-operation
overhead (64-64 networks, ``docs/benchmarks.md``). The actors' actions at each environment
step are one batched forward pass too. The tweaker updates stay per seed (their segments
differ in shape from seed to seed, and at the paper's budget they are compute-bound, where
stacking gains nothing).

Same draws, not the same bits: every seed makes exactly the random draws of its single
run, in the same order, and starts from the same weights; but a batched matrix product
rounds differently from K single ones, so a K-seed run is not bit-identical to K single
runs, and the difference grows through training as any float perturbation does. A K-seed
run is reproducible by itself (same seeds, same K, same numbers on the CPU), and its
per-seed results agree with single runs in distribution (``tests/test_multiseed.py``,
``docs/results.md``). The seeds of a K-seed run must be trained together: a seed resumed
alone continues correctly, only not bit for bit as it would have in the stack.

What it cannot vectorize it refuses, naming the option (:func:`check_stackable`): a
compiled or bf16 TD3 step and a non-CPU device. The configs must agree in everything but
the seed and the run folder.
"""

from __future__ import annotations

import contextlib
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from rt.config import flatten
from rt.deep import checkpoints, run_files, runs
from rt.deep.config import RUN_ONLY, TrainConfig
from rt.deep.cpu import setup_cpu
from rt.deep.device import resolve_device
from rt.deep.evaluate import _Stopped, check_env, final_evaluation
from rt.deep.session import after_step, finish_run, open_run, open_writer, signals_as_flag
from rt.deep.td3 import Adam, TD3Agent
from rt.deep.train import Trainer, budget_warnings

__all__ = ["SEED_FIELD", "StackedTD3", "check_stackable", "seed_run_dirs", "seeds_command",
           "stacked_step", "train_seeds"]

#: The placeholder of ``--run-dir`` that each seed's folder replaces by its seed.
SEED_FIELD = "{seed}"


def check_stackable(cfgs: Sequence[TrainConfig]) -> None:
    """``ValueError`` naming the option unless ``cfgs`` can train as one K-seed process:
    at least one config, distinct seeds, the same options apart from ``seed`` and the
    run-only ones (``run_dir``, ``progress``, ...), eager fp32 TD3 on the CPU."""
    if not cfgs:
        raise ValueError("seeds: no seed given, expected at least one (e.g. --seeds 0-9)")
    seeds = [c.seed for c in cfgs]
    if len(set(seeds)) != len(seeds):
        twice = sorted({s for s in seeds if seeds.count(s) > 1})
        raise ValueError(f"seeds={seeds}: seed {twice[0]} twice")
    base = {k: v for k, v in flatten(cfgs[0]).items() if k not in ("seed", *RUN_ONLY)}
    for c in cfgs[1:]:
        for k, v in flatten(c).items():
            if k in base and base[k] != v:
                raise ValueError(f"{k}: {base[k]!r} for seed {cfgs[0].seed} but {v!r} for "
                                 f"seed {c.seed}; the seeds of one process share their options")
    cfg = cfgs[0]
    if cfg.td3.compile:
        raise ValueError("td3_compile=True: the K-seed step is eager (a compiled step is one "
                         "agent's graph); drop --td3-compile or train the seeds singly")
    if cfg.td3.precision != "fp32":
        raise ValueError(f"td3_precision={cfg.td3.precision!r}: the K-seed step computes in "
                         "fp32; use --td3-precision fp32 or train the seeds singly")
    device = resolve_device(cfg.run.device)
    if device.type != "cpu":
        raise ValueError(f"device={cfg.run.device!r} resolves to {device}: the K-seed mode "
                         "runs on the CPU; pass --device cpu or train the seeds singly")


def seed_run_dirs(cfgs: Sequence[TrainConfig]) -> list[Path]:
    """Each seed's run folder: ``run_dir`` with :data:`SEED_FIELD` replaced by the seed, or
    the seed's default folder where ``run_dir`` is empty. ``ValueError`` for a ``run_dir``
    without the placeholder when there are several seeds (they would share a folder)."""
    out = []
    for c in cfgs:
        rd = c.run.run_dir
        if rd and SEED_FIELD not in rd and len(cfgs) > 1:
            raise ValueError(f"run_dir={rd!r} has no {SEED_FIELD}: with several seeds each "
                             f"needs its folder, e.g. --run-dir 'runs/x-s{SEED_FIELD}'")
        out.append(Path(rd.replace(SEED_FIELD, str(c.seed))) if rd else c.default_run_dir())
    return out


class StackedTD3:
    """The parameters, targets and Adam moments of K :class:`rt.deep.td3.TD3Agent` stacked
    along a new leading axis, and one TD3 step for all of them (TD3 Algorithm 1; with reward
    tweaking, Algorithm 2: the critic target's reward is each seed's ``r~(s_t)``).

    After construction each agent's tensors are views of the stacks (``param.data`` and the
    Adam moment lists re-pointed), so everything per seed -- acting, evaluation,
    :meth:`TD3Agent.get_state` for checkpoints -- reads the stacked values, and the stacked
    update is each agent's update. Build it after any checkpoint is loaded.

    Shapes: actor layer ``l``: ``W (K, out, in)``, ``b (K, out)``; critic layer ``l``:
    ``W (K, 2, out, in)``, ``b (K, 2, out)``, evaluated as ``2K`` heads.
    """

    def __init__(self, agents: Sequence[TD3Agent]) -> None:
        a0 = agents[0]
        for a in agents:
            if a.cfg.compile or a.cfg.precision != "fp32" or a.device.type != "cpu":
                raise ValueError("StackedTD3 needs eager fp32 agents on the CPU")
            if (a.actor_opt.step, a.critic_opt.step) != (a0.actor_opt.step, a0.critic_opt.step):
                raise ValueError(f"Adam step counts differ: {a.actor_opt.step} and "
                                 f"{a0.actor_opt.step}; the agents must be at the same update")
        self.agents, self.K, self.cfg = list(agents), len(agents), a0.cfg
        self.actor = self._stack([a.actor_opt.params for a in agents], grad=True)
        self.critic = self._stack([a.critic_opt.params for a in agents], grad=True)
        self.actor_target = self._stack([list(a.actor_target.parameters()) for a in agents])
        self.critic_target = self._stack([list(a.critic_target.parameters()) for a in agents])
        # one Adam over the stacks is K Adams (it is elementwise); its moments are stacked
        # from, and viewed by, the agents' own, its step count is theirs
        self.actor_opt = self._stacked_adam([a.actor_opt for a in agents], self.actor)
        self.critic_opt = self._stacked_adam([a.critic_opt for a in agents], self.critic)
        n_actor = len(self.actor) // 2  # named (net.i.weight, net.i.bias) per layer
        self._aw, self._ab = self.actor[0::2], self.actor[1::2]
        self._taw, self._tab = self.actor_target[0::2], self.actor_target[1::2]
        names = a0.critic_opt.names  # weights.0..L, biases.0..L
        depth = len(names) // 2
        if n_actor < 1 or names[:depth] != [f"weights.{i}" for i in range(depth)]:
            raise ValueError(f"unexpected parameter layout {names}")
        self._cw, self._cb = self.critic[:depth], self.critic[depth:]
        self._tcw, self._tcb = self.critic_target[:depth], self.critic_target[depth:]

    @classmethod
    def _stacked_adam(cls, opts: Sequence[Adam], stacks: list[Tensor]) -> Adam:
        """An :class:`rt.deep.td3.Adam` over ``stacks`` (exact: ``torch.optim.Adam``'s
        arithmetic) whose moments are the agents' ``opts``' moments, stacked."""
        ref = opts[0]
        adam = Adam(dict(zip(ref.names, stacks, strict=True)), ref.lr,
                    (ref.beta1, ref.beta2), ref.eps)
        adam.exp_avg = cls._stack([o.exp_avg for o in opts], params=False)
        adam.exp_avg_sq = cls._stack([o.exp_avg_sq for o in opts], params=False)
        adam.set_step(ref.step)
        return adam

    @staticmethod
    def _stack(lists: list[list[Tensor]], *, grad: bool = False, params: bool = True
               ) -> list[Tensor]:
        """Stack slot ``i`` of every list into ``(K, ...)``; re-point each list's tensor to
        its view (``.data`` of a parameter; the list entry of a plain tensor)."""
        stacks = []
        for i in range(len(lists[0])):
            s = torch.stack([lst[i].detach() for lst in lists]).contiguous()
            for k, lst in enumerate(lists):
                if params:
                    lst[i].data = s[k]
                else:
                    lst[i] = s[k]
            stacks.append(s.requires_grad_(grad))
        return stacks

    # ------------------------------------------------------------------ networks
    @staticmethod
    def _mlp(ws: Sequence[Tensor], bs: Sequence[Tensor], x: Tensor) -> Tensor:
        """``N`` ReLU MLPs (linear output): ``ws[l] (N, out, in)``, ``bs[l] (N, out)``,
        ``x (N, B, in)`` -> ``(N, B, out_L)``."""
        last = len(ws) - 1
        for layer, (w, b) in enumerate(zip(ws, bs, strict=True)):
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            if layer < last:
                x = torch.relu(x)
        return x

    def _pi(self, ws, bs, obs: Tensor) -> Tensor:
        return torch.tanh(self._mlp(ws, bs, obs))

    def _twin(self, ws, bs, obs: Tensor, action: Tensor) -> Tensor:
        """Both heads of the K critics: ``(K, B, d), (K, B, k) -> (K, 2, B)``."""
        sa = torch.cat([obs, action], dim=-1)
        K, B, n = sa.shape
        x = sa.unsqueeze(1).expand(K, 2, B, n).reshape(2 * K, B, n)
        w2 = [w.reshape(2 * K, *w.shape[2:]) for w in ws]
        b2 = [b.reshape(2 * K, b.shape[-1]) for b in bs]
        return self._mlp(w2, b2, x).reshape(K, 2, B)

    def _q1(self, obs: Tensor, action: Tensor) -> Tensor:
        """``Q_1`` of the K critics -> ``(K, B)`` (gradients reach only the inputs and
        ``Q_1``'s parameters)."""
        sa = torch.cat([obs, action], dim=-1)
        return self._mlp([w[:, 0] for w in self._cw], [b[:, 0] for b in self._cb],
                         sa).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """``pi_k(s_k)`` of every agent's current observation: ``(K, d) -> (K, k)``."""
        x = torch.from_numpy(np.asarray(obs, np.float32)).unsqueeze(1)
        return self._pi(self._aw, self._ab, x)[:, 0].numpy()

    # ------------------------------------------------------------------ learning
    def update(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor,
               not_done: Tensor, noise: Tensor, gamma: float, update_actor: bool
               ) -> list[dict[str, float]]:
        """One TD3 step of all K agents (:meth:`rt.deep.td3.TD3Agent.update` per agent).

        Parameters
        ----------
        obs, next_obs : ``(K, B, d)``; action : ``(K, B, k)``; reward, not_done : ``(K, B)``
            (each agent's batch, reward as the critic uses it);
        noise : ``(K, B, k)``, each agent's clipped target-policy noise, drawn from its
            own generator.

        Returns each agent's stats (``critic_loss``, ``q1``, ``target``, ``actor_loss``).
        """
        for a in self.agents:  # their step counts, for their checkpoints
            a.critic_opt.advance()
            if update_actor:
                a.actor_opt.advance()
        self.critic_opt.advance()
        if update_actor:
            self.actor_opt.advance()
        with torch.no_grad():
            next_action = (self._pi(self._taw, self._tab, next_obs) + noise).clamp(-1.0, 1.0)
            q_next = self._twin(self._tcw, self._tcb, next_obs, next_action)
            y = reward + gamma * not_done * torch.min(q_next[:, 0], q_next[:, 1])
        q = self._twin(self._cw, self._cb, obs, action)
        per_seed = ((q - y.unsqueeze(1)) ** 2).mean(dim=2).sum(dim=1)  # (K,)
        self.critic_opt.apply(torch.autograd.grad(per_seed.sum(), self.critic))
        stats = [per_seed.detach(), q[:, 0].detach().mean(dim=1), y.mean(dim=1)]
        if update_actor:
            actor_loss = -self._q1(obs, self._pi(self._aw, self._ab, obs)).mean(dim=1)  # (K,)
            self.actor_opt.apply(torch.autograd.grad(actor_loss.sum(), self.actor))
            with torch.no_grad():
                torch._foreach_lerp_(self.critic_target, [p.detach() for p in self.critic],
                                     self.cfg.tau)
                torch._foreach_lerp_(self.actor_target, [p.detach() for p in self.actor],
                                     self.cfg.tau)
            stats.append(actor_loss.detach())
        table = torch.stack(stats).T.tolist()  # (K, 3 or 4)
        keys = ("critic_loss", "q1", "target", "actor_loss")
        return [dict(zip(keys, row, strict=False)) for row in table]


def stacked_step(trainers: Sequence[Trainer], td3: StackedTD3) -> None:
    """One environment step and one learning step of every trainer (all at the same step):
    the single run's :func:`rt.deep.train._train_step` up to the evaluation, with the actors
    and the TD3 update batched over the seeds."""
    step, cfg = trainers[0].step, trainers[0].cfg
    pis = None
    if step >= cfg.start_steps:
        pis = td3.act(np.stack([t.obs for t in trainers]))
    for k, t in enumerate(trainers):
        t.env_step(None if pis is None else pis[k])
    prepared = [t.td3_inputs() for t in trainers]
    if prepared[0] is not None:
        # TD3Agent.update's draw, from each run's own generator
        noise = [t.agent.target_noise(batch.action.shape, t.gen)
                 for t, (batch, _, _) in zip(trainers, prepared, strict=True)]
        batches = [p[0] for p in prepared]
        rewards = [b.reward if r is None else r.detach() for b, (_, r, _) in
                   zip(batches, prepared, strict=True)]
        stats = td3.update(torch.stack([b.obs for b in batches]),
                           torch.stack([b.action for b in batches]), torch.stack(rewards),
                           torch.stack([b.next_obs for b in batches]),
                           torch.stack([b.not_done for b in batches]), torch.stack(noise),
                           float(cfg.gamma), bool(prepared[0][2]))
        for t, st in zip(trainers, stats, strict=True):
            t.last_td3 = st
        for t in trainers:
            t.tweak_step()
    for t in trainers:
        t.step += 1


def seeds_command(cfg: TrainConfig, seeds: str, run_dir: str, *, resume: bool = False) -> str:
    """The ``rt deep train --seeds`` command line of a K-seed run."""
    argv = shlex.split(cfg.replace(seed=0).command(resume=resume))
    return shlex.join([*argv, "--seeds", seeds, *(["--run-dir", run_dir] if run_dir else [])])


def _align_steps(trainers: list[Trainer]) -> None:
    """Bring resumed seeds to one step. A kill while the K checkpoints were being written
    leaves some seeds one checkpoint interval ahead; each of those has the checkpoint of the
    others' step as ``checkpoint.prev.pt``, which is loaded instead. ``CheckpointError``
    naming the seeds where no such checkpoint exists."""
    low = min(t.step for t in trainers)
    for t in trainers:
        if t.step == low:
            continue
        prev = t.run_dir / runs.PREVIOUS
        state = checkpoints.load(prev) if prev.exists() else None
        if state is None or state["step"] != low:
            raise checkpoints.CheckpointError(
                f"seed {t.cfg.seed} ({t.run_dir}) is at step {t.step}, the other seeds at "
                f"{low}, and it has no checkpoint of step {low}: resume it singly (rt deep "
                "train --resume --run-dir ...) to the others' next checkpoint, or the others "
                "to its step")
        t.load_state_dict(state)
        run_files.write_evals(t.run_dir, t.evals)


def train_seeds(cfgs: Sequence[TrainConfig], *, seeds_text: str = "",
                stop_at: int | None = None) -> list[Path]:
    """Train (or resume) the runs ``cfgs`` (one per seed, otherwise equal) in one process
    with stacked TD3 networks; returns their run folders (:func:`seed_run_dirs`).

    Each folder is locked, checked, resumed and finished as by :func:`rt.deep.train.train`;
    seeds that already finished are left as they are. SIGTERM / SIGINT checkpoint every
    seed and print the resume command. ``stop_at`` (tests only): return after that many
    steps without the final evaluation, as if killed.
    """
    from tqdm import tqdm

    check_stackable(cfgs)
    cfg0 = cfgs[0]
    setup_cpu(cfg0.run.threads)
    check_env(cfg0.env)
    for warning in budget_warnings(cfg0):
        print(f"[rt] warning: {warning}", file=sys.stderr)
    dirs = seed_run_dirs(cfgs)
    pattern = cfg0.run.run_dir
    cfgs = [c.replace(run_dir=str(d)) for c, d in zip(cfgs, dirs, strict=True)]  # as recorded
    if not cfg0.run.resume and not cfg0.run.overwrite:
        for d in dirs:  # refuse before any folder is written
            runs.prepare_fresh(d, overwrite=False)
    trainers = [Trainer(c, d) for c, d in zip(cfgs, dirs, strict=True)]
    with contextlib.ExitStack() as locks:
        for d in dirs:
            d.mkdir(parents=True, exist_ok=True)
            locks.enter_context(runs.RunLock(d))
        active = [t for t in trainers if not open_run(t, t.cfg, t.run_dir)]
        if not active:
            return dirs
        _align_steps(active)
        for t in active:
            t.seeds_in_process = len(active)
        td3 = StackedTD3([t.agent for t in active])
        opened = [open_writer(t, t.cfg, t.run_dir) for t in active]
        bar = tqdm(total=cfg0.total_steps, initial=active[0].step,
                   disable=not cfg0.run.progress, unit="step", dynamic_ncols=True,
                   smoothing=0.05, desc=f"{len(active)} seeds")
        t0, s0 = time.perf_counter(), active[0].step
        with signals_as_flag() as stop:
            while active[0].step < cfg0.total_steps:
                if stop_at is not None and active[0].step >= stop_at:
                    bar.close()
                    for w, _ in opened:
                        w.close()
                    return dirs
                if stop:
                    break
                stacked_step(active, td3)
                bar.update(1)
                for t, (w, title) in zip(active, opened, strict=True):
                    after_step(t, w, bar, title, t0, s0)
            bar.close()
            finals = []
            if not stop:
                with contextlib.suppress(_Stopped):
                    for t in active:
                        finals.append(final_evaluation(t, stop))
            if stop:
                for t in active:
                    t.save_checkpoint()
                for w, _ in opened:
                    w.close()
                command = seeds_command(cfg0, seeds_text or ",".join(str(c.seed) for c in cfgs),
                                        pattern, resume=True)
                print(f"[rt] stopped by signal {stop[0]} at step {active[0].step}; "
                      f"checkpoints written; continue with:\n  {command}", file=sys.stderr)
                return dirs
        for t, (w, _), final in zip(active, opened, finals, strict=True):
            finish_run(t, w, final)
    return dirs

