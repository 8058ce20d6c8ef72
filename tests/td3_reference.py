"""Test oracle: the per-network TD3 of ``rt.deep.td3`` before the stacked twin critic.

A verbatim copy of the earlier ``rt/deep/td3.py`` (TD3, Fujimoto et al. 2018, Algorithm 1;
reward tweaking, Tessler & Mannor Algorithm 2: the critic target uses ``r~(s_t)`` in place
of ``r_t``): two ``nn.Sequential`` critics, ``loss.backward()`` and two
``torch.optim.Adam``.  Deliberately a second definition of the update: the tests compare
:class:`rt.deep.td3.TD3Agent` against it, and :func:`legacy_checkpoint` builds the
checkpoint layout that runs written before the change hold (``rt deep migrate`` converts it,
:func:`rt.deep.commands.migrate.legacy_td3_state`).  Not for production use.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyper-parameters; defaults are the TD3 paper's (and sfujim/TD3's)."""

    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    expl_noise: float = 0.1


def mlp(sizes: tuple[int, ...], out_act: nn.Module | None = None) -> nn.Sequential:
    """Fully connected ReLU network with layer sizes ``sizes`` (input first, output last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_act is not None:
        layers.append(out_act)
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Deterministic policy ``pi(s) in [-1, 1]^k``; ``obs: (B, d) -> (B, k)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp((obs_dim, *hidden, act_dim), nn.Tanh())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class Critic(nn.Module):
    """Twin critics ``Q_1, Q_2``; ``(obs (B, d), action (B, k)) -> ((B,), (B,))``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.q1 = mlp((obs_dim + act_dim, *hidden, 1))
        self.q2 = mlp((obs_dim + act_dim, *hidden, 1))

    def forward(self, obs: torch.Tensor, action: torch.Tensor):
        sa = torch.cat([obs, action], dim=-1)
        return self.q1(sa).squeeze(-1), self.q2(sa).squeeze(-1)


class TD3Agent(nn.Module):
    """Actor, twin critics, their target copies and Adam optimizers (the state of TD3)."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TD3Config = TD3Config()):
        super().__init__()
        if obs_dim < 1 or act_dim < 1:
            raise ValueError(f"obs_dim={obs_dim}, act_dim={act_dim}: both must be >= 1")
        if cfg.policy_delay < 1:
            raise ValueError(f"policy_delay={cfg.policy_delay}, expected >= 1")
        self.cfg = cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.actor = Actor(obs_dim, act_dim, cfg.hidden)
        self.critic = Critic(obs_dim, act_dim, cfg.hidden)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr)

    def act(self, obs: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """``clip(pi(s) + noise, -1, 1)`` for one observation ``obs: (d,)`` -> ``(k,)``.

        ``noise`` (k,) is drawn by the caller (the run's Generator), e.g.
        ``expl_noise * rng.standard_normal(k)``; ``None`` gives the deterministic policy.
        """
        with torch.no_grad():
            a = self.actor(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
        if noise is not None:
            a = np.clip(a + noise, -1.0, 1.0)
        return a.astype(np.float32)

    def optim_state_dict(self) -> dict:
        return {
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
        }

    def load_optim_state_dict(self, d: dict) -> None:
        self.actor_opt.load_state_dict(d["actor_opt"])
        self.critic_opt.load_state_dict(d["critic_opt"])


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging ``theta' <- tau theta + (1 - tau) theta'``."""
    for tp, sp in zip(target.parameters(), source.parameters(), strict=True):
        tp.lerp_(sp, tau)


def td3_update(
    agent: TD3Agent,
    batch,
    gamma: float,
    reward: torch.Tensor | None = None,
    update_actor: bool = True,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """One TD3 step on ``batch`` (a ``rt.deep.buffer.Batch``; obs (B, d), action (B, k),
    reward (B,), next_obs (B, d), not_done (B,)).

    1. Target policy smoothing: ``a' = clip(pi'(s') + clip(N(0, sigma), -c, c), -1, 1)``.
    2. Clipped double-Q target: ``y = r + gamma * not_done * min(Q1'(s', a'), Q2'(s', a'))``
       with ``r = reward`` if given (reward tweaking: ``r~(s_t)``, shape (B,)), else
       ``batch.reward``. ``not_done`` comes from :func:`rt.deep.envs.bootstrap_mask`.
    3. Critic regression ``(Q1(s, a) - y)^2 + (Q2(s, a) - y)^2``.
    4. If ``update_actor`` (every ``policy_delay`` steps): ascend ``Q1(s, pi(s))``, then
       soft-update both target networks.

    Returns floats: ``critic_loss``, ``q1`` (mean Q1(s, a)), ``target`` (mean y) and, when
    the actor was updated, ``actor_loss``.
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma={gamma}, expected in [0, 1]")
    cfg = agent.cfg
    r = batch.reward if reward is None else reward
    if r.shape != batch.reward.shape:
        raise ValueError(f"reward has shape {tuple(r.shape)}, expected {tuple(batch.reward.shape)}")

    with torch.no_grad():
        noise = torch.randn(batch.action.shape, generator=generator) * cfg.policy_noise
        noise = noise.clamp(-cfg.noise_clip, cfg.noise_clip)
        next_action = (agent.actor_target(batch.next_obs) + noise).clamp(-1.0, 1.0)
        q1_next, q2_next = agent.critic_target(batch.next_obs, next_action)
        y = r + gamma * batch.not_done * torch.min(q1_next, q2_next)

    q1, q2 = agent.critic(batch.obs, batch.action)
    critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
    agent.critic_opt.zero_grad(set_to_none=True)
    critic_loss.backward()
    agent.critic_opt.step()
    info = {"critic_loss": critic_loss.item(), "q1": q1.mean().item(), "target": y.mean().item()}

    if update_actor:
        actor_loss = -agent.critic.q1(torch.cat([batch.obs, agent.actor(batch.obs)], -1)).mean()
        agent.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        agent.actor_opt.step()
        soft_update(agent.critic_target, agent.critic, cfg.tau)
        soft_update(agent.actor_target, agent.actor, cfg.tau)
        info["actor_loss"] = actor_loss.item()
    return info


def legacy_checkpoint(agent: TD3Agent) -> dict:
    """The agent part of a checkpoint written before the change:
    ``{"agent": state_dict, "agent_optim": {"actor_opt": ..., "critic_opt": ...}}``."""
    return {"agent": copy.deepcopy(agent.state_dict()),
            "agent_optim": copy.deepcopy(agent.optim_state_dict())}
