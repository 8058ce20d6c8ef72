"""Fast TD3 update: :func:`rt.deep.td3.td3_update` with fused twin critics and a functional Adam.

Same semantics as the reference (Fujimoto et al. 2018, Algorithm 1; reward tweaking
replaces ``r_t`` by ``r~(s_t)``, paper Algorithm 2): the same target-policy noise is drawn
from the same ``generator`` in the same order, the same losses (``mse(Q1, y) + mse(Q2, y)``;
``-mean Q1(s, pi(s))``), Adam with the reference's hyper-parameters and update formula,
Polyak averaging of both targets after each actor step.

What changes:

* the twin critics ``Q_1, Q_2`` are one network with parameters stacked along a leading
  axis of size 2 (``W_l: (2, in_l, out_l)``, ``b_l: (2, 1, out_l)``) evaluated with
  ``torch.baddbmm``: one kernel per layer instead of two;
* gradients come from ``torch.autograd.grad`` and Adam is written as ``torch._foreach_*``
  tensor operations over all parameters (no ``.grad`` fields, no ``zero_grad``);
* optional ``precision="bf16"``: forward/backward under ``torch.autocast`` (fp32 master
  weights, fp32 Adam).  Not the default: whether bf16 TD3 learns as well has not been
  shown with learning curves;
* optional ``compile=True``: the whole step -- critic gradients, critic Adam, actor
  gradients, actor Adam, Polyak averaging -- is one ``torch.compile``-d function
  (:meth:`FastTD3._step_eager`; ``torch.autograd.grad`` traced with
  ``torch._dynamo.config.trace_autograd_ops``), one graph per step kind (with / without
  the actor step).  Adam's step count stays a Python int; its bias corrections enter the
  graph as 0-dim tensors (a step count held as a tensor and incremented inside the graph
  was not written back by torch 2.13's compiled code: NaN updates), so no recompilation
  per step.  Inductor's C++ wrapper (``cpp_wrapper``) calls the graph's kernels: the
  default Python wrapper costs a few microseconds per kernel, 2-8% of a bf16 step here.
  The first call compiles (about 25 s cold, 5 s with a warm on-disk cache, see
  ``docs/benchmarks.md``).  The noise draw stays outside, so the generator's stream is the
  reference's.

:class:`FastTD3` wraps a :class:`rt.deep.td3.TD3Agent`: the actor parameters are the
agent's own tensors (so ``agent.act`` always uses the current policy); the fused critic,
targets and Adam moments live in :class:`FastTD3` and :meth:`FastTD3.sync_to_agent` copies
them back into the agent (critic, critic target, both torch Adam states) before a
checkpoint or an evaluation of the critic; :meth:`FastTD3.load_from_agent` reads them
again, in place, after the agent was loaded from a checkpoint (``rt deep train --resume``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from rt.deep.td3 import TD3Agent

__all__ = ["FastTD3", "stack_critic", "fused_q"]


#: Inductor options of the compiled step (see module docstring).
COMPILE_OPTIONS = {"cpp_wrapper": True}


def _linears(seq: nn.Sequential) -> list[nn.Linear]:
    return [m for m in seq if isinstance(m, nn.Linear)]


def stack_critic(q1: nn.Sequential, q2: nn.Sequential) -> list[Tensor]:
    """Stack two equally shaped MLPs into ``[W_1, b_1, W_2, b_2, ...]``.

    ``W_l: (2, in_l, out_l)`` (transposed ``nn.Linear.weight``), ``b_l: (2, 1, out_l)``;
    new contiguous tensors (no grad).
    """
    out: list[Tensor] = []
    for a, b in zip(_linears(q1), _linears(q2), strict=True):
        out.append(torch.stack([a.weight.detach().t(), b.weight.detach().t()]).contiguous())
        out.append(torch.stack([a.bias.detach(), b.bias.detach()]).unsqueeze(1).contiguous())
    return out


def fused_q(params: list[Tensor], sa: Tensor) -> Tensor:
    """Both critics on ``sa`` (B, d + k): ReLU MLP with stacked params -> (2, B)."""
    h = sa.unsqueeze(0).expand(2, *sa.shape)
    n = len(params) // 2
    for layer in range(n):
        h = torch.baddbmm(params[2 * layer + 1], h, params[2 * layer])
        if layer < n - 1:
            h = torch.relu(h)
    return h.squeeze(-1)


def _mlp(params: list[Tensor], x: Tensor, out_tanh: bool) -> Tensor:
    """``nn.Sequential`` of :func:`rt.deep.td3.mlp` with params ``[W (out, in), b, ...]``."""
    n = len(params) // 2
    for layer in range(n):
        x = torch.nn.functional.linear(x, params[2 * layer], params[2 * layer + 1])
        if layer < n - 1:
            x = torch.relu(x)
    return torch.tanh(x) if out_tanh else x


class _Adam:
    """Adam (Kingma & Ba) as foreach tensor ops; torch.optim.Adam's formula and defaults.

    ``theta -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)``.  The step count
    ``t`` is a Python int; the two bias-correction scalars are computed from it in float64
    (as torch.optim.Adam does) by :meth:`advance` and handed to the step as 0-dim tensors,
    so that a compiled step needs no recompilation per ``t``.
    """

    def __init__(self, params: list[Tensor], lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
        self.params = params
        self.lr, (self.beta1, self.beta2), self.eps = lr, betas, eps
        self.exp_avg = [torch.zeros_like(p) for p in params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in params]
        self.step = 0
        self.step_size = torch.zeros(())  # lr / (1 - beta1^t)
        self.bc2_sqrt = torch.ones(())  # sqrt(1 - beta2^t)

    def advance(self) -> None:
        """``t += 1`` and refresh the bias-correction tensors (in place)."""
        self.step += 1
        self.step_size.fill_(self.lr / (1 - self.beta1**self.step))
        self.bc2_sqrt.fill_((1 - self.beta2**self.step) ** 0.5)

    def apply(self, grads: list[Tensor]) -> None:
        """The parameter update for the current :meth:`advance`-d step."""
        _adam_(self.params, grads, self.exp_avg, self.exp_avg_sq, self.step_size,
               self.bc2_sqrt, self.beta1, self.beta2, self.eps)

    def update(self, grads: list[Tensor]) -> None:
        self.advance()
        self.apply(grads)


@torch.no_grad()
def _adam_(params: list[Tensor], grads: list[Tensor], exp_avg: list[Tensor],
           exp_avg_sq: list[Tensor], step_size: Tensor, bc2_sqrt: Tensor, beta1: float,
           beta2: float, eps: float) -> None:
    """One in-place Adam step on ``params``; pure tensor ops (compilable)."""
    torch._foreach_lerp_(exp_avg, grads, 1 - beta1)
    torch._foreach_mul_(exp_avg_sq, beta2)
    torch._foreach_addcmul_(exp_avg_sq, grads, grads, 1 - beta2)
    denom = torch._foreach_sqrt(exp_avg_sq)
    torch._foreach_div_(denom, bc2_sqrt)
    torch._foreach_add_(denom, eps)
    upd = torch._foreach_div(exp_avg, denom)
    torch._foreach_mul_(upd, step_size)
    torch._foreach_sub_(params, upd)


class FastTD3:
    """Fused-critic TD3 state around ``agent``; :meth:`update` replaces ``td3_update``.

    Parameters
    ----------
    agent : the :class:`rt.deep.td3.TD3Agent` to train (its actor tensors are shared; its
        critic, targets and optimizer states are read once here, written back by
        :meth:`sync_to_agent`).
    precision : ``"fp32"`` (default, the reference's numbers up to float rounding) or
        ``"bf16"`` (autocast; experimental, see module docstring).
    compile : ``torch.compile`` the critic and actor steps.
    """

    def __init__(self, agent: TD3Agent, *, precision: str = "fp32", compile: bool = False):
        if precision not in ("fp32", "bf16"):
            raise ValueError(f"precision={precision!r}, expected 'fp32' or 'bf16'")
        self.agent, self.cfg = agent, agent.cfg
        self.precision, self.compiled = precision, bool(compile)
        self.actor = [p for m in _linears(agent.actor.net) for p in (m.weight, m.bias)]
        self.actor_target = [p.detach().clone() for p in agent.actor_target.parameters()]
        self.critic = [p.requires_grad_(True) for p in
                       stack_critic(agent.critic.q1, agent.critic.q2)]
        self.critic_target = stack_critic(agent.critic_target.q1, agent.critic_target.q2)
        a_hp, c_hp = agent.actor_opt.defaults, agent.critic_opt.defaults
        self.actor_opt = _Adam(self.actor, a_hp["lr"], a_hp["betas"], a_hp["eps"])
        self.critic_opt = _Adam(self.critic, c_hp["lr"], c_hp["betas"], c_hp["eps"])
        self._load_opt_state(agent.actor_opt, self.actor_opt, stacked=False)
        self._load_opt_state(agent.critic_opt, self.critic_opt, stacked=True)
        self._critic_grads = self._critic_grads_eager
        self._actor_grads = self._actor_grads_eager
        self._step = self._step_eager
        if compile:
            import torch._dynamo

            # torch.autograd.grad inside the graph (no graph break): one graph per step kind
            torch._dynamo.config.trace_autograd_ops = True
            self._step = torch.compile(self._step_eager, dynamic=False,
                                       options=COMPILE_OPTIONS)

    # ------------------------------------------------------------------ state transfer
    def _torch_params(self, opt: torch.optim.Optimizer) -> list[Tensor]:
        return [p for g in opt.param_groups for p in g["params"]]

    def _to_stacked(self, tensors: list[Tensor]) -> list[Tensor]:
        """Critic parameter order ``[q1 W, q1 b, ..., q2 W, q2 b, ...]`` -> stacked list."""
        n = len(tensors) // 2
        out = []
        for i in range(n):
            a, b = tensors[i], tensors[n + i]
            if a.dim() == 2:
                out.append(torch.stack([a.t(), b.t()]).contiguous())
            else:
                out.append(torch.stack([a, b]).unsqueeze(1).contiguous())
        return out

    def _from_stacked(self, stacked: list[Tensor]) -> list[Tensor]:
        q1, q2 = [], []
        for i, s in enumerate(stacked):
            if i % 2 == 0:  # weight (2, in, out)
                q1.append(s[0].t().contiguous())
                q2.append(s[1].t().contiguous())
            else:  # bias (2, 1, out)
                q1.append(s[0, 0].contiguous())
                q2.append(s[1, 0].contiguous())
        return q1 + q2

    def _load_opt_state(self, opt: torch.optim.Optimizer, mine: _Adam, stacked: bool) -> None:
        params = self._torch_params(opt)
        states = [opt.state.get(p, {}) for p in params]
        if not any(states):
            return
        if not all(states):
            raise ValueError("optimizer state covers only some parameters")
        steps = {float(s["step"]) for s in states}
        if len(steps) != 1:
            raise ValueError(f"optimizer parameters have different step counts {steps}")
        m = [s["exp_avg"] for s in states]
        v = [s["exp_avg_sq"] for s in states]
        if stacked:
            m, v = self._to_stacked(m), self._to_stacked(v)
        mine.exp_avg = [t.detach().clone() for t in m]
        mine.exp_avg_sq = [t.detach().clone() for t in v]
        mine.step = int(steps.pop())

    def _store_opt_state(self, opt: torch.optim.Optimizer, mine: _Adam, stacked: bool) -> None:
        params = self._torch_params(opt)
        if mine.step == 0:
            return
        m = self._from_stacked(mine.exp_avg) if stacked else mine.exp_avg
        v = self._from_stacked(mine.exp_avg_sq) if stacked else mine.exp_avg_sq
        for p, mi, vi in zip(params, m, v, strict=True):
            opt.state[p] = {
                "step": torch.tensor(float(mine.step)),
                "exp_avg": mi.detach().clone(),
                "exp_avg_sq": vi.detach().clone(),
            }

    @torch.no_grad()
    def sync_to_agent(self) -> TD3Agent:
        """Write critic, critic target, actor target and both Adam states into the agent."""
        a = self.agent
        for dst, src in zip(a.critic.parameters(), self._from_stacked(self.critic), strict=True):
            dst.copy_(src)
        for dst, src in zip(a.critic_target.parameters(), self._from_stacked(self.critic_target),
                            strict=True):
            dst.copy_(src)
        for dst, src in zip(a.actor_target.parameters(), self.actor_target, strict=True):
            dst.copy_(src)
        self._store_opt_state(a.actor_opt, self.actor_opt, stacked=False)
        self._store_opt_state(a.critic_opt, self.critic_opt, stacked=True)
        return a

    @torch.no_grad()
    def load_from_agent(self) -> None:
        """Re-read critic, targets and both Adam states from the agent, in place.

        After ``agent.load_state_dict`` / ``load_optim_state_dict`` (a resume): the tensors
        keep their identity, so a compiled step stays valid.  The actor tensors are the
        agent's own and need nothing.
        """
        a = self.agent
        for dst, src in zip(self.critic, stack_critic(a.critic.q1, a.critic.q2), strict=True):
            dst.copy_(src)
        for dst, src in zip(self.critic_target,
                            stack_critic(a.critic_target.q1, a.critic_target.q2), strict=True):
            dst.copy_(src)
        for dst, src in zip(self.actor_target, a.actor_target.parameters(), strict=True):
            dst.copy_(src)
        for opt, mine, stacked in ((a.actor_opt, self.actor_opt, False),
                                   (a.critic_opt, self.critic_opt, True)):
            tmp = _Adam(mine.params, mine.lr, (mine.beta1, mine.beta2), mine.eps)  # zeros
            self._load_opt_state(opt, tmp, stacked)  # no state in opt: stays zero, step 0
            for dst, src in zip(mine.exp_avg + mine.exp_avg_sq, tmp.exp_avg + tmp.exp_avg_sq,
                                strict=True):
                dst.copy_(src)
            mine.step = tmp.step

    # ------------------------------------------------------------------ the math
    def _autocast(self):
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.precision == "bf16")

    def _critic_grads_eager(
        self, critic: list[Tensor], critic_target: list[Tensor], actor_target: list[Tensor],
        obs: Tensor, action: Tensor, r: Tensor, next_obs: Tensor, not_done: Tensor,
        noise: Tensor, gamma: float,
    ) -> tuple[list[Tensor], Tensor, Tensor, Tensor]:
        with torch.no_grad(), self._autocast():
            next_action = (_mlp(actor_target, next_obs, True) + noise).clamp(-1.0, 1.0)
            q_next = fused_q(critic_target, torch.cat([next_obs, next_action.to(next_obs.dtype)],
                                                      -1)).float()
            y = r + gamma * not_done * torch.min(q_next[0], q_next[1])
        with self._autocast():
            q = fused_q(critic, torch.cat([obs, action], -1)).float()
        diff = q - y
        # mse(Q1, y) + mse(Q2, y), each a mean over the batch
        critic_loss = (diff[0] * diff[0]).mean() + (diff[1] * diff[1]).mean()
        grads = torch.autograd.grad(critic_loss, critic)
        return list(grads), critic_loss.detach(), q[0].detach().mean(), y.mean()

    def _actor_grads_eager(
        self, actor: list[Tensor], critic: list[Tensor], obs: Tensor
    ) -> tuple[list[Tensor], Tensor]:
        with self._autocast():
            a = _mlp(actor, obs, True)
            sa = torch.cat([obs, a.to(obs.dtype)], -1)
            q1 = [c[0] for c in critic]
            h = sa
            n = len(q1) // 2
            for layer in range(n):
                h = torch.addmm(q1[2 * layer + 1][0], h, q1[2 * layer])
                if layer < n - 1:
                    h = torch.relu(h)
            actor_loss = -h.squeeze(-1).float().mean()
        grads = torch.autograd.grad(actor_loss, actor)
        return list(grads), actor_loss.detach()

    def _step_eager(
        self, obs: Tensor, action: Tensor, r: Tensor, next_obs: Tensor, not_done: Tensor,
        noise: Tensor, gamma: float, update_actor: bool,
    ) -> Tensor:
        """Critic step, then (``update_actor``) actor step and Polyak averaging, all in place.

        Returns the float32 stats ``[critic_loss, mean Q1, mean y(, actor_loss)]``.
        """
        grads, critic_loss, q1_mean, y_mean = self._critic_grads_eager(
            self.critic, self.critic_target, self.actor_target, obs, action, r, next_obs,
            not_done, noise, gamma)
        self.critic_opt.apply(grads)
        stats = [critic_loss, q1_mean, y_mean]
        if update_actor:
            agrads, actor_loss = self._actor_grads_eager(self.actor, self.critic, obs)
            self.actor_opt.apply(agrads)
            with torch.no_grad():
                torch._foreach_lerp_(self.critic_target, self.critic, self.cfg.tau)
                torch._foreach_lerp_(self.actor_target, self.actor, self.cfg.tau)
            stats.append(actor_loss)
        return torch.stack(stats)

    def update(
        self,
        batch,
        gamma: float,
        reward: Tensor | None = None,
        update_actor: bool = True,
        generator: torch.Generator | None = None,
    ) -> dict[str, float]:
        """One TD3 step, exactly the contract of :func:`rt.deep.td3.td3_update`.

        Returns ``critic_loss``, ``q1``, ``target`` and, when the actor was updated,
        ``actor_loss`` (floats).
        """
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma={gamma}, expected in [0, 1]")
        cfg = self.cfg
        r = batch.reward if reward is None else reward
        if r.shape != batch.reward.shape:
            raise ValueError(
                f"reward has shape {tuple(r.shape)}, expected {tuple(batch.reward.shape)}"
            )
        noise = torch.randn(batch.action.shape, generator=generator) * cfg.policy_noise
        noise = noise.clamp(-cfg.noise_clip, cfg.noise_clip)
        self.critic_opt.advance()
        if update_actor:
            self.actor_opt.advance()
        stats = self._step(batch.obs, batch.action, r.detach(), batch.next_obs, batch.not_done,
                           noise, float(gamma), bool(update_actor)).tolist()
        info = {"critic_loss": stats[0], "q1": stats[1], "target": stats[2]}
        if update_actor:
            info["actor_loss"] = stats[3]
        return info
