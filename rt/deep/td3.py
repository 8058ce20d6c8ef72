"""TD3 (Fujimoto, van Hoof & Meger 2018, Algorithm 1), optionally on a tweaked reward.

The agent acts in the normalized action box [-1, 1]^k; the training loop maps actions to
the environment's bounds.  :meth:`TD3Agent.update` is the whole learning step.  With reward
tweaking (Tessler & Mannor, Sec. 4, Algorithm 2) the critic target uses ``r~(s_t)`` in
place of ``r_t``: pass it as ``reward``.

One agent, one update, options of the same object (:class:`TD3Config`):

* the twin critics are one :class:`rt.deep.nets.TwinCritic` (parameters stacked along a
  leading axis of size 2).  In fp32 eager -- the default -- they are evaluated head by head
  with ``nn.Linear``'s kernels and Adam runs ``torch.optim.Adam``'s own sequence of
  operations (:class:`Adam`, ``exact``): the numbers are bit for bit those of the
  per-network TD3 of earlier versions (``tests/td3_reference.py``, the tests' oracle), so
  earlier runs resume and rerun identically.  bf16 and compiled steps use one ``baddbmm``
  per layer for both heads and ``torch._foreach_*`` Adam, equal up to float rounding;
* gradients come from ``torch.autograd.grad`` (no ``.grad`` fields, no ``zero_grad``);
* ``precision="bf16"``: forward and backward under ``torch.autocast`` (fp32 master weights,
  fp32 Adam, losses and targets in fp32).  Whether bf16 TD3 learns as well as fp32 is a
  question for learning curves (``docs/results.md``);
* ``compile=True``: the same step function (:meth:`TD3Agent._step`) under
  ``torch.compile``, one graph per step kind (with / without the actor step), ``autograd.grad``
  traced (``torch._dynamo.config.trace_autograd_ops``).  torch 2.13 workaround: Adam's step
  count is a Python int and the two bias corrections enter the graph as 0-dim tensors
  refreshed outside it (:meth:`Adam.advance`) -- a tensor step count incremented inside the
  compiled graph was not written back by torch 2.13's compiled code (NaN updates), and a
  Python number inside the graph would recompile every step.  Inductor's C++ wrapper
  (:data:`COMPILE_OPTIONS`) calls the graph's kernels: the default Python wrapper costs a
  few microseconds per kernel, 2-8% of a bf16 step.  The first call compiles (tens of
  seconds cold, a few with a warm on-disk cache, ``docs/benchmarks.md``).  The
  target-policy noise is drawn outside the graph, so the generator's stream does not depend
  on ``compile``;
* ``device`` (:func:`rt.deep.device.resolve_device`): networks, targets and Adam state live
  there; the networks are initialised on the CPU and then moved, so one seed gives the same
  initial weights on every device. :meth:`TD3Agent.act` takes and returns numpy;
  :meth:`TD3Agent.update` expects the batch on the agent's device
  (:func:`rt.deep.device.to_device`); the target-policy noise is drawn on the CPU from the
  caller's (CPU) generator and then moved, so the random stream does not depend on the
  device; :meth:`TD3Agent.get_state` returns CPU tensors (checkpoints load on any device)
  and :meth:`TD3Agent.set_state` copies onto the agent's device. On the CPU every number is
  that of the agent without a device, bit for bit (``tests/test_device.py``). On CUDA
  (untested here): fp32 equal to the CPU up to float rounding; ``precision="bf16"`` is
  ``torch.autocast("cuda", dtype=torch.bfloat16)``, fp32 master weights and Adam.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import Tensor
from torch.nn import functional as F

from rt.deep.config import TD3Config
from rt.deep.device import resolve_device
from rt.deep.nets import Actor, TwinCritic, policy_action

__all__ = ["COMPILE_OPTIONS", "Adam", "TD3Agent"]

#: Inductor options of the compiled step (see module docstring).
COMPILE_OPTIONS = {"cpp_wrapper": True}


class Adam:
    """Adam (Kingma & Ba 2015) on a list of tensors, in place; ``torch.optim.Adam``'s formula.

    ``m <- b1 m + (1 - b1) g``, ``v <- b2 v + (1 - b2) g^2``,
    ``theta <- theta - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)``.
    The step count ``t`` is a Python int; :meth:`advance` computes the two bias corrections
    from it in float64 (as ``torch.optim.Adam``) into 0-dim tensors, which the (compilable)
    :meth:`apply` reads -- the torch 2.13 workaround of the module docstring.
    """

    def __init__(self, named_params: dict[str, Tensor], lr: float, betas=(0.9, 0.999),
                 eps: float = 1e-8, *, exact: bool = True):
        self.exact = exact
        self.names, self.params = list(named_params), list(named_params.values())
        self.lr, (self.beta1, self.beta2), self.eps = lr, betas, eps
        self.exp_avg = [torch.zeros_like(p, requires_grad=False) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p, requires_grad=False) for p in self.params]
        self.step = 0
        self._step_size, self._bc2_sqrt = 0.0, 1.0  # the same as Python floats (exact path)
        dev = self.params[0].device if self.params else torch.device("cpu")
        self.step_size = torch.zeros((), device=dev)  # lr / (1 - beta1^t)
        self.bc2_sqrt = torch.ones((), device=dev)  # sqrt(1 - beta2^t)

    def advance(self) -> None:
        """``t += 1`` and refresh the bias-correction tensors (in place, outside a graph)."""
        self.set_step(self.step + 1)

    def set_step(self, t: int) -> None:
        """Step count ``t`` (0: no step yet) and its bias corrections, in place."""
        self.step = int(t)
        self._step_size = self.lr / (1 - self.beta1**self.step) if self.step else 0.0
        self._bc2_sqrt = (1 - self.beta2**self.step) ** 0.5 if self.step else 1.0
        self.step_size.fill_(self._step_size)
        self.bc2_sqrt.fill_(self._bc2_sqrt)

    @torch.no_grad()
    def apply(self, grads: list[Tensor]) -> None:
        """The parameter update of the current (:meth:`advance`-d) step.

        ``exact`` (eager): ``torch.optim.Adam``'s own per-tensor sequence of operations with
        Python-float bias corrections, so bit for bit its numbers (tested); else ``foreach``
        tensor ops with 0-dim-tensor bias corrections (compilable, no recompilation per
        step), equal up to float rounding.
        """
        if self.exact:
            for p, g, m, v in zip(self.params, grads, self.exp_avg, self.exp_avg_sq,
                                  strict=True):
                m.lerp_(g, 1 - self.beta1)
                v.mul_(self.beta2).addcmul_(g, g, value=1 - self.beta2)
                denom = (v.sqrt() / self._bc2_sqrt).add_(self.eps)
                p.addcdiv_(m, denom, value=-self._step_size)
            return
        torch._foreach_lerp_(self.exp_avg, grads, 1 - self.beta1)
        torch._foreach_mul_(self.exp_avg_sq, self.beta2)
        torch._foreach_addcmul_(self.exp_avg_sq, grads, grads, 1 - self.beta2)
        denom = torch._foreach_sqrt(self.exp_avg_sq)
        torch._foreach_div_(denom, self.bc2_sqrt)
        torch._foreach_add_(denom, self.eps)
        upd = torch._foreach_div(self.exp_avg, denom)
        torch._foreach_mul_(upd, self.step_size)
        torch._foreach_sub_(self.params, upd)

    def get_state(self) -> dict:
        """``{"step": int, "exp_avg": {name: tensor}, "exp_avg_sq": {name: tensor}}`` (copies,
        on the CPU)."""
        return {"step": self.step,
                "exp_avg": {n: _cpu_copy(t) for n, t in zip(self.names, self.exp_avg,
                                                            strict=True)},
                "exp_avg_sq": {n: _cpu_copy(t) for n, t in zip(self.names, self.exp_avg_sq,
                                                               strict=True)}}

    def check_state(self, d: dict, name: str) -> None:
        """Raise ``ValueError`` naming the first missing or mismatched entry of ``d``."""
        for key in ("step", "exp_avg", "exp_avg_sq"):
            if key not in d:
                raise ValueError(f"{name}: missing key {key!r}")
        step = d["step"]
        if isinstance(step, Tensor):
            step = step.item()
        if float(step) != int(step) or int(step) < 0:
            raise ValueError(f"{name}.step={step!r}, expected an int >= 0")
        for key in ("exp_avg", "exp_avg_sq"):
            _check_named(dict(zip(self.names, self.params, strict=True)), d[key],
                         f"{name}.{key}")

    @torch.no_grad()
    def set_state(self, d: dict) -> None:
        """Load :meth:`get_state`'s dict in place (check it first with :meth:`check_state`)."""
        for key in ("exp_avg", "exp_avg_sq"):
            for n, t in zip(self.names, getattr(self, key), strict=True):
                t.copy_(d[key][n])
        self.set_step(int(d["step"]))


def _cpu_copy(t: Tensor) -> Tensor:
    """A detached copy of ``t`` on the CPU (``clone`` of a CPU tensor: the same numbers)."""
    return t.detach().to("cpu", copy=True)


def _check_named(own: dict[str, Tensor], src: dict, name: str) -> None:
    if not isinstance(src, dict) or set(src) != set(own):
        keys = set(src) if isinstance(src, dict) else set()
        raise ValueError(f"{name}: missing keys {sorted(set(own) - keys)}, unexpected keys "
                         f"{sorted(keys - set(own))}")
    for k, v in own.items():
        if tuple(src[k].shape) != tuple(v.shape):
            raise ValueError(f"{name}.{k}: shape {tuple(src[k].shape)}, expected "
                             f"{tuple(v.shape)}")


_NETS = ("actor", "critic", "actor_target", "critic_target")
_OPTS = ("actor_opt", "critic_opt")


class TD3Agent:
    """The state of TD3 -- actor, twin critic, their targets, two Adams -- and its update.

    Parameters
    ----------
    obs_dim, act_dim : ``d`` and ``k`` (actions in ``[-1, 1]^k``).
    cfg : :class:`TD3Config` (hyper-parameters, ``precision``, ``compile``).
    device : where the networks and the Adam state live: a ``torch.device``, a name for
        :func:`rt.deep.device.resolve_device` (``"auto"``, ``"cpu"``, ``"cuda"``), or
        ``None`` (the CPU, as before).

    Attributes
    ----------
    actor, actor_target : :class:`rt.deep.nets.Actor`, ``(B, d) -> (B, k)``.
    critic, critic_target : :class:`rt.deep.nets.TwinCritic`, ``(B, d), (B, k) -> (2, B)``.
    actor_opt, critic_opt : :class:`Adam` over the actor's / critic's parameters.
    device : the ``torch.device`` of all of them, with its index (``cuda:0`` for ``"cuda"``).
    """

    def __init__(self, obs_dim: int, act_dim: int, cfg: TD3Config = TD3Config(),  # noqa: B008
                 device: torch.device | str | None = None):
        for name, v in (("obs_dim", obs_dim), ("act_dim", act_dim)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}={v!r}, expected an int >= 1")
        if not isinstance(cfg, TD3Config):
            raise ValueError(f"cfg={cfg!r}, expected a TD3Config")
        if device is None:
            device = torch.device("cpu")
        elif isinstance(device, str):
            device = resolve_device(device)
        elif not isinstance(device, torch.device):
            raise ValueError(f"device={device!r}, expected a torch.device, 'auto', 'cpu' or "
                             "'cuda'")
        self.cfg, self.obs_dim, self.act_dim, self.device = cfg, obs_dim, act_dim, device
        # creation order (actor, Q_1, Q_2) = the seeded initialisation of the earlier agents,
        # on the CPU (the same weights on every device), then moved (a no-op on the CPU)
        self.actor = Actor(obs_dim, act_dim, cfg.hidden).to(device)
        self.critic = TwinCritic(obs_dim, act_dim, cfg.hidden).to(device)
        # the parameters' own device: "cuda" becomes "cuda:0", as the batch tensors report it
        self.device = self.critic.weights[0].device
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        # eager: torch.optim.Adam's arithmetic exactly; compiled: the tensor-only form
        self.actor_opt = Adam(dict(self.actor.named_parameters()), cfg.lr, exact=not cfg.compile)
        self.critic_opt = Adam(dict(self.critic.named_parameters()), cfg.lr,
                               exact=not cfg.compile)
        # fp32 eager: the critics head by head (the per-network TD3's kernels, bit for bit);
        # bf16 or compiled: one baddbmm per layer for both
        self._fused = cfg.compile or cfg.precision == "bf16"
        # Polyak pairs (target, online) in parameter order; set_state copies in place
        self._polyak = ((list(self.critic_target.parameters()), self.critic_opt.params),
                        (list(self.actor_target.parameters()), self.actor_opt.params))
        self._act_device = None if self.device.type == "cpu" else self.device  # policy_action
        self._run = self._step
        if cfg.compile:
            from torch import _dynamo

            # torch.autograd.grad inside the graph (no graph break): one graph per step kind
            _dynamo.config.trace_autograd_ops = True
            self._run = torch.compile(self._step, dynamic=False, options=COMPILE_OPTIONS)

    # ------------------------------------------------------------------ acting
    def act(self, obs: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """``clip(pi(s) + noise, -1, 1)`` for one observation ``obs: (d,)`` -> ``(k,)``
        (numpy in and out on every device).

        ``noise`` (k,) is drawn by the caller (the run's Generator), e.g.
        ``expl_noise * rng.standard_normal(k)``; ``None`` gives the deterministic policy.
        """
        a = policy_action(self.actor, obs, self._act_device)
        if noise is not None:
            a = np.clip(a + noise, -1.0, 1.0)
        return a.astype(np.float32)

    @torch.no_grad()
    def q_values(self, obs: Tensor, action: Tensor) -> Tensor:
        """``(Q_1(s, a), Q_2(s, a))`` for ``obs: (B, d)``, ``action: (B, k)`` -> ``(2, B)``
        (tensors on the agent's device)."""
        return self.critic(obs, action)

    # ------------------------------------------------------------------ learning
    def _autocast(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16,
                              enabled=self.cfg.precision == "bf16")

    def _step(self, obs: Tensor, action: Tensor, r: Tensor, next_obs: Tensor,
              not_done: Tensor, noise: Tensor, gamma: float, update_actor: bool) -> Tensor:
        """TD3 Algorithm 1, one iteration after sampling, in place; shapes as :meth:`update`.

        Returns the fp32 stats ``[critic_loss, mean Q_1(s, a), mean y(, actor_loss)]``.
        """
        # 1. target policy smoothing  a' = clip(pi'(s') + noise, -1, 1)
        # 2. clipped double-Q target  y = r + gamma * not_done * min(Q_1', Q_2')(s', a')
        with torch.no_grad(), self._autocast():
            next_action = (self.actor_target(next_obs) + noise).clamp(-1.0, 1.0)
            q_next = self.critic_target(next_obs, next_action, fused=self._fused).float()
            y = r + gamma * not_done * torch.min(q_next[0], q_next[1])
        # 3. critic regression  mse(Q_1(s, a), y) + mse(Q_2(s, a), y)
        with self._autocast():
            q = self.critic(obs, action, fused=self._fused).float()
        critic_loss = F.mse_loss(q[0], y) + F.mse_loss(q[1], y)
        self.critic_opt.apply(torch.autograd.grad(critic_loss, self.critic_opt.params))
        stats = [critic_loss.detach(), q[0].detach().mean(), y.mean()]
        if update_actor:
            # 4. delayed policy update: ascend Q_1(s, pi(s)), then Polyak-average the targets
            with self._autocast():
                actor_loss = -self.critic.q1(obs, self.actor(obs)).float().mean()
            self.actor_opt.apply(torch.autograd.grad(actor_loss, self.actor_opt.params))
            with torch.no_grad():  # theta' <- theta' + tau (theta - theta')
                for target, online in self._polyak:
                    torch._foreach_lerp_(target, online, self.cfg.tau)
            stats.append(actor_loss.detach())
        return torch.stack(stats)

    def target_noise(self, shape: tuple[int, ...] | torch.Size,
                     generator: torch.Generator | None = None) -> Tensor:
        """The target-policy smoothing noise ``clip(N(0, policy_noise), +-noise_clip)`` of
        one update, ``shape`` = the batch's actions ``(B, k)``: drawn on the CPU from
        ``generator`` (None: the global one), then moved to the agent's device."""
        cfg = self.cfg
        noise = torch.randn(shape, generator=generator) * cfg.policy_noise
        return noise.clamp(-cfg.noise_clip, cfg.noise_clip).to(self.device)

    def update(self, batch, gamma: float, reward: Tensor | None = None,
               update_actor: bool = True, generator: torch.Generator | None = None
               ) -> dict[str, float]:
        """One TD3 step on ``batch`` (a ``rt.deep.buffer.Batch``; obs (B, d), action (B, k),
        reward (B,), next_obs (B, d), not_done (B,)), its tensors and ``reward`` on the
        agent's :attr:`device` (:func:`rt.deep.device.to_device`; ``ValueError`` otherwise).

        1. Target policy smoothing: ``a' = clip(pi'(s') + clip(N(0, sigma), -c, c), -1, 1)``
           (the noise ``(B, k)`` is drawn from ``generator`` first, always the same draw).
        2. Clipped double-Q target: ``y = r + gamma * not_done * min(Q1'(s', a'), Q2'(s', a'))``
           with ``r = reward`` if given (reward tweaking, Algorithm 2: ``r~(s_t)``, shape
           (B,)), else ``batch.reward``.  ``not_done`` comes from
           :func:`rt.deep.envs.bootstrap_mask`.
        3. Critic regression ``mse(Q1(s, a), y) + mse(Q2(s, a), y)``, one Adam step.
        4. If ``update_actor`` (every ``policy_delay`` steps): ascend ``Q1(s, pi(s))`` (one
           Adam step), then soft-update both target networks.

        Returns floats: ``critic_loss``, ``q1`` (mean Q1(s, a)), ``target`` (mean y) and, when
        the actor was updated, ``actor_loss``. ``generator`` is a CPU generator (or None: the
        global one); the noise is drawn on the CPU and moved to the device.
        """
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma={gamma}, expected in [0, 1]")
        r = batch.reward if reward is None else reward
        if r.shape != batch.reward.shape:
            raise ValueError(
                f"reward has shape {tuple(r.shape)}, expected {tuple(batch.reward.shape)}")
        if batch.obs.device != self.device or r.device != self.device:
            raise ValueError(
                f"batch.obs.device={batch.obs.device}, reward.device={r.device}, expected the "
                f"agent's device={self.device} (rt.deep.device.to_device(batch, device))")
        noise = self.target_noise(batch.action.shape, generator)
        self.critic_opt.advance()
        if update_actor:
            self.actor_opt.advance()
        stats = self._run(batch.obs, batch.action, r.detach(), batch.next_obs, batch.not_done,
                          noise, float(gamma), bool(update_actor)).tolist()
        info = {"critic_loss": stats[0], "q1": stats[1], "target": stats[2]}
        if update_actor:
            info["actor_loss"] = stats[3]
        return info

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """Copies of everything: ``actor``, ``critic``, ``actor_target``, ``critic_target``
        (module state dicts) and ``actor_opt``, ``critic_opt`` (``step``: int, ``exp_avg``,
        ``exp_avg_sq``: ``{parameter name: tensor}``).  Tensors and numbers only, every
        tensor on the CPU whatever the agent's device (portable checkpoints), loadable with
        ``torch.load(..., weights_only=True)``."""
        out: dict = {n: {k: _cpu_copy(v) for k, v in getattr(self, n).state_dict().items()}
                     for n in _NETS}
        out.update({n: getattr(self, n).get_state() for n in _OPTS})
        return out

    @torch.no_grad()
    def set_state(self, d: dict) -> None:
        """Load :meth:`get_state`'s dict in place (a compiled step stays valid); tensors on
        any device are copied onto the agent's.  Raises ``ValueError`` naming a missing or
        mismatched key (a checkpoint of the earlier two-critic agent, ``"agent"`` /
        ``"agent_optim"``, is converted by ``rt deep migrate``, :mod:`rt.deep.commands.migrate`).
        """
        for n in (*_NETS, *_OPTS):
            if n not in d:
                raise ValueError(f"agent state: missing key {n!r}")
        for n in _NETS:
            _check_named(getattr(self, n).state_dict(), d[n], n)
        for n in _OPTS:
            getattr(self, n).check_state(d[n], n)
        for n in _NETS:  # everything checked first: a bad dict changes nothing
            for k, v in getattr(self, n).state_dict().items():
                v.copy_(d[n][k])
        for n in _OPTS:
            getattr(self, n).set_state(d[n])

