"""The networks of TD3 (Fujimoto, van Hoof & Meger 2018): the actor and the twin critic.

* :class:`Actor`: the deterministic policy ``pi(s) in [-1, 1]^k``, a ReLU MLP with a tanh
  output (``actor.state_dict()`` keys ``net.0.weight``, ``net.0.bias``, ``net.2.weight``,
  ... as in every ``best_actor.pt`` written so far).
* :class:`TwinCritic`: the clipped double-Q pair ``Q_1, Q_2`` as ONE network whose
  parameters are stacked along a leading axis of size 2 in ``nn.Linear``'s layout
  (``W_l: (2, out_l, in_l)``, ``b_l: (2, out_l)``).  :meth:`TwinCritic.q1` evaluates ``Q_1``
  alone (the actor's objective, TD3 Algorithm 1).
* :func:`stacked_mlp`: the one functional forward of the stacked parameters, two ways:
  ``fused=False`` applies ``F.linear`` head by head to the views ``W_l[i]`` -- the kernels of
  two ``nn.Linear`` critics, so fp32 numbers bit for bit those of the per-network TD3 that
  earlier runs used; ``fused=True`` does one ``torch.baddbmm`` per layer for both heads
  (bf16 and ``torch.compile``, where it is faster and bit-equality is not the contract).
* :func:`policy_action`: the actor on one observation, the per-environment-step fast path.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

__all__ = ["Actor", "TwinCritic", "mlp", "policy_action", "stacked_mlp"]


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
    """Deterministic policy ``pi(s) in [-1, 1]^k``; ``obs: (B, d) -> (B, k)``.

    Attributes
    ----------
    obs_dim : ``d``.
    act_dim : ``k``.
    hidden : the hidden widths, ``d -> hidden... -> k`` (what :meth:`rt.deep.load.Policy.save`
        stores to rebuild the network).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.hidden: tuple[int, ...] = tuple(int(h) for h in hidden)
        self.net = mlp((obs_dim, *hidden, act_dim), nn.Tanh())

    def forward(self, obs: Tensor) -> Tensor:
        return self.net(obs)


def policy_action(actor: Actor, obs: np.ndarray, device: torch.device | None = None
                  ) -> np.ndarray:
    """``pi(s)`` for one observation ``obs: (d,)`` -> ``(k,)`` float32, as ``actor(obs)``.

    The layers are applied as ``F.linear`` / ``relu`` / ``tanh`` under
    ``torch.inference_mode``: the same kernels as the module call, so the same numbers, at
    about half the per-step cost (no module dispatch, no autograd bookkeeping; this runs once
    per environment step).  ``device``: the actor's device when it is not the CPU (e.g.
    CUDA): the observation is moved there and the action back (numpy in and out); ``None``
    (default) for a CPU actor, the path above untouched (a device check per call costs
    ~10% of it).
    """
    x = torch.from_numpy(np.asarray(obs, dtype=np.float32).reshape(1, -1))
    if device is not None and device.type != "cpu":
        with torch.inference_mode():
            return actor(x.to(device))[0].cpu().numpy()
    with torch.inference_mode():
        for layer in actor.net:
            if isinstance(layer, nn.Linear):
                x = F.linear(x, layer.weight, layer.bias)
            elif isinstance(layer, nn.ReLU):
                x = torch.relu(x)
            elif isinstance(layer, nn.Tanh):
                x = torch.tanh(x)
            else:  # an actor built some other way: the plain module call
                x = layer(x)
        return x[0].numpy()


def stacked_mlp(weights: list[Tensor], biases: list[Tensor], x: Tensor, *,
                fused: bool = False) -> Tensor:
    """``n`` equally shaped ReLU MLPs (linear output) with stacked parameters, or one.

    Parameters
    ----------
    weights : ``W_l: (n, out_l, in_l)`` per layer (``nn.Linear.weight`` of each head stacked),
        or ``(out_l, in_l)`` for a single MLP (e.g. ``W_l[0]``, a view).
    biases : ``b_l: (n, out_l)`` per layer, resp. ``(out_l,)``.
    x : ``(B, in_0)``, the same input for every head.
    fused : one ``torch.baddbmm`` per layer for all heads; else ``F.linear`` per head (the
        kernels of separate ``nn.Linear`` modules: bit-identical to them).

    Returns
    -------
    ``(n, B, out_L)``, resp. ``(B, out_L)``: head ``i`` is
    ``relu(... relu(x W_0[i]^T + b_0[i]) ...) W_L[i]^T + b_L[i]``.
    """
    last = len(weights) - 1
    if weights[0].dim() == 2 or not fused:
        if weights[0].dim() == 3:  # head by head
            return torch.stack([stacked_mlp([w[i] for w in weights], [b[i] for b in biases], x)
                                for i in range(weights[0].shape[0])])
        h = x
        for layer, (w, b) in enumerate(zip(weights, biases, strict=True)):
            h = F.linear(h, w, b)
            if layer < last:
                h = torch.relu(h)
        return h
    h = x.expand(weights[0].shape[0], *x.shape)
    for layer, (w, b) in enumerate(zip(weights, biases, strict=True)):
        h = torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2))
        if layer < last:
            h = torch.relu(h)
    return h


class TwinCritic(nn.Module):
    """The twin critics ``Q_1, Q_2`` of TD3 with stacked parameters.

    ``weights[l]: (2, out_l, in_l)`` and ``biases[l]: (2, out_l)`` (``nn.Linear``'s layout per
    head) with layer sizes ``(obs_dim + act_dim, *hidden, 1)``; index 0 along the first axis
    is ``Q_1``, index 1 is ``Q_2``.  Initialised as two ``nn.Linear`` MLPs (``Q_1`` first,
    then ``Q_2``), so with one seed it draws the same numbers as two separate :func:`mlp`
    critics.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        sizes = (obs_dim + act_dim, *hidden, 1)
        q1, q2 = mlp(sizes), mlp(sizes)  # default nn.Linear initialisation, Q_1 then Q_2
        pairs = [(a, b) for a, b in zip(q1, q2, strict=True) if isinstance(a, nn.Linear)]
        self.weights = nn.ParameterList(
            [nn.Parameter(torch.stack([a.weight.detach(), b.weight.detach()])) for a, b in pairs])
        self.biases = nn.ParameterList(
            [nn.Parameter(torch.stack([a.bias.detach(), b.bias.detach()])) for a, b in pairs])
        # the same Parameter objects as plain lists: indexing a ParameterList costs ~2 us per
        # item (module attribute lookup), ~0.1 ms per eager TD3 update (deepcopy keeps them)
        self._w, self._b = list(self.weights), list(self.biases)

    @staticmethod
    def _sa(obs: Tensor, action: Tensor) -> Tensor:
        return torch.cat([obs, action.to(obs.dtype)], dim=-1)

    def forward(self, obs: Tensor, action: Tensor, *, fused: bool = False) -> Tensor:
        """``(Q_1(s, a), Q_2(s, a))`` for ``obs: (B, d)``, ``action: (B, k)`` -> ``(2, B)``
        (``fused``: see :func:`stacked_mlp`)."""
        return stacked_mlp(self._w, self._b, self._sa(obs, action), fused=fused).squeeze(-1)

    def q1(self, obs: Tensor, action: Tensor) -> Tensor:
        """``Q_1(s, a)`` alone -> ``(B,)`` (gradients reach only ``Q_1``'s parameters)."""
        return stacked_mlp([w[0] for w in self._w], [b[0] for b in self._b],
                           self._sa(obs, action))[:, 0]
