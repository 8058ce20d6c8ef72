"""The reward tweaker r~ and its ranking loss (paper, Sec. 4, eq. (loss), eq. (diff objective)).

Contract between r~ and the critic
----------------------------------
r~ is a function of the **state** ``s_t`` of a transition ``(s_t, a_t, r_t, s_{t+1})``.
It is trained on the states of sampled segments (:class:`rt.deep.buffer.Segments.obs`, the
``s_t``), and the critic target uses ``r~(s_t)`` -- the same state -- in place of ``r_t``::

    y = r~(s_t) + gamma * not_done * min_k Q'_k(s_{t+1}, a')

(The authors' code trains r~ on next states but applies it on states; we do not.)

Ranking loss
------------
For sub-trajectories ``tau_i^n`` (segment ``i`` from offset ``n`` to its end) the true
return is ``R(tau_i^n) = sum_{t >= n} r_t`` (undiscounted) and the r~-return is
``U(tau_i^n) = sum_{t >= n} gamma^(t - n) r~(s_t)``.  For a pair with ``R_i > R_j``,
eq. (loss) is the two-way softmax probability that ``tau_i^n`` wins; we minimize its negative
log, ``-log softmax = softplus(-(U_win - U_lose))``, averaged (mean, not sum) over the drawn,
non-tied pairs -- a Monte-Carlo estimate of eq. (diff objective).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rt.deep.buffer import Segments

__all__ = [
    "TweakerConfig",
    "RewardTweaker",
    "RankingStats",
    "discounted_suffix_sums",
    "suffix_sums",
    "draw_pairs",
    "ranking_loss",
    "naive_ranking_loss",
    "tweaker_update",
    "ranking_diagnostics",
    "evaluate_on_segments",
]


PRECISIONS: tuple[str, ...] = ("auto", "fp32", "bf16")


def _h(text: str, **kw) -> dict:
    return {"help": text, **kw}


@dataclass(frozen=True)
class TweakerConfig:
    """Options of the reward tweaker r~ and its ranking updates (paper Sec. 4, appendix).

    On the command line of ``rt deep train`` each field has the prefix ``tweak``
    (``--tweak-lr``); whether r~ is learned at all is ``--tweak``.
    """

    every: int = field(default=4, metadata=_h("env steps between tweaker updates"))
    segments: int = field(default=256, metadata=_h("segments per tweaker update"))
    max_len: int = field(default=100, metadata=_h("max states per segment (L)"))
    pairs: int = field(default=4096, metadata=_h("ranking pairs per tweaker update"))
    lr: float = field(default=3e-4, metadata=_h("tweaker Adam learning rate"))
    hidden: tuple[int, ...] = field(default=(256, 256, 256), metadata=_h("tweaker widths"))
    warmup: int = field(default=50_000, metadata=_h(
        "env step from which r~(s_t) replaces r_t in the critic target"))
    holdout_every: int = field(default=10, metadata=_h(
        "every k-th episode is held out of the tweaker's training; its segments give the "
        "held-out ranking diagnostics (0: no hold-out, diagnostics on training data)"))
    precision: str = field(default="auto", metadata=_h(
        "tweaker update arithmetic: auto (bf16 autocast where the CPU has AMX, else fp32), "
        "fp32 (bit-identical to the reference update) or bf16 (forced)", choices=PRECISIONS))
    compile: bool = field(default=False, metadata=_h(
        "torch.compile the bf16 tweaker MLP (about 15 s cold, 4 s with a warm inductor cache; "
        "no effect in fp32; see docs/benchmarks.md)"))

    def __post_init__(self) -> None:
        from rt.config import MAX_BATCH, MAX_STEPS, MAX_WIDTH, check_int, check_range

        check_int("tweak_every", self.every, 1, MAX_STEPS)
        for name in ("segments", "max_len", "pairs"):
            check_int(f"tweak_{name}", getattr(self, name), 1, MAX_BATCH)
        for name in ("warmup", "holdout_every"):
            check_int(f"tweak_{name}", getattr(self, name), 0, MAX_STEPS)
        check_range("tweak_lr", self.lr, 0.0, low_open=True)
        if not isinstance(self.hidden, tuple):
            raise ValueError(f"tweak_hidden={self.hidden!r}, expected a tuple of widths")
        for h in self.hidden:
            check_int("tweak_hidden", h, 1, MAX_WIDTH)
        if self.precision not in PRECISIONS:
            raise ValueError(f"tweak_precision={self.precision!r}, expected one of {PRECISIONS}")
        if not isinstance(self.compile, bool):
            raise ValueError(f"tweak_compile={self.compile!r}, expected True or False")


class RewardTweaker(nn.Module):
    """State reward ``r~(s)``: MLP ``|s| -> 256 -> 256 -> 256 -> 1`` with ReLU (appendix).

    Parameters
    ----------
    obs_dim : ``|s|`` (including the time feature if any).
    hidden : hidden widths; ``()`` gives a linear ``r~(s) = w^T s + b``.
    """

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (256, 256, 256)) -> None:
        super().__init__()
        if obs_dim < 1:
            raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            if h < 1:
                raise ValueError(f"hidden widths must be >= 1, got hidden={hidden}")
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)
        self.obs_dim = obs_dim

    def forward(self, obs: Tensor) -> Tensor:
        """``obs`` (..., obs_dim) -> ``r~`` (...)."""
        return self.net(obs).squeeze(-1)


def _check_gamma(gamma: float) -> None:
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")


def discounted_suffix_sums(x: Tensor, mask: Tensor, gamma: float) -> Tensor:
    """Reverse discounted cumulative sums ``G[i, k] = sum_{t=k}^{len_i - 1} gamma^(t-k) x[i, t]``.

    Computed as one matmul ``G = (x * mask) @ W^T`` with the upper-triangular matrix of powers
    ``W[k, t] = gamma^(t - k)`` for ``t >= k`` (0 below the diagonal); no loop over ``t``.
    Numerical range: ``gamma`` in [0, 1] so every weight is in [0, 1]; no overflow, and
    ``gamma^(t-k)`` underflows to 0 only where its contribution is below the dtype's
    resolution (``0^0 = 1`` gives ``G = x`` at ``gamma = 0``).  Cost ``O(N L^2)``.

    Parameters
    ----------
    x : (N, L) values (any float dtype; differentiable).
    mask : (N, L) bool, True on real steps (a prefix of each row).
    gamma : discount in [0, 1].

    Returns
    -------
    G : (N, L), 0 where ``mask`` is False.
    """
    _check_gamma(gamma)
    if x.shape != mask.shape or x.dim() != 2:
        raise ValueError(
            f"x and mask must both be (N, L), got {tuple(x.shape)} and {tuple(mask.shape)}"
        )
    L = x.shape[1]
    t = torch.arange(L, device=x.device, dtype=x.dtype)
    lag = t[None, :] - t[:, None]  # lag[k, t] = t - k
    W = torch.where(lag >= 0, torch.pow(torch.tensor(gamma, dtype=x.dtype), lag.clamp(min=0)), 0.0)
    xm = torch.where(mask, x, torch.zeros((), dtype=x.dtype, device=x.device))
    return torch.where(mask, xm @ W.T, torch.zeros((), dtype=x.dtype, device=x.device))


def suffix_sums(x: Tensor, mask: Tensor) -> Tensor:
    """Undiscounted ``R[i, k] = sum_{t >= k} x[i, t]`` over real steps, in float64.

    A reverse ``cumsum`` (sequential from each row's end), so equal suffixes of rewards give
    bit-identical sums, which makes ties between them exact.  Shapes (N, L) -> (N, L).
    """
    xm = torch.where(
        mask, x.to(torch.float64), torch.zeros((), dtype=torch.float64, device=x.device)
    )
    return torch.flip(torch.cumsum(torch.flip(xm, dims=(1,)), dim=1), dims=(1,))


@dataclass
class RankingStats:
    """Diagnostics of one ranking-loss evaluation.

    Attributes
    ----------
    loss : mean ``softplus(-(U_win - U_lose))`` over non-tied pairs (0.0 when there are none).
    accuracy : fraction of non-tied pairs with ``U_win > U_lose`` (NaN when there are none).
    tie_fraction : fraction of drawn pairs with ``R_i == R_j`` (skipped).
    n_pairs : number of non-tied pairs that entered the loss.
    return_correlation : Pearson correlation of ``U`` and ``R`` over both ends of all drawn
        pairs (NaN when either is constant).
    constant_accuracy : on the same non-tied pairs, the accuracy of the best *constant* r~
        (``U`` grows with the suffix length for ``r~ = +1``, shrinks for ``-1``; equal lengths
        count as wrong): the baseline that ``accuracy`` must beat to show r~ ranks by more
        than "longer (or shorter) wins" (NaN when there are no non-tied pairs).
    equal_length_accuracy : ``accuracy`` on the non-tied pairs whose two suffixes have the
        same length, where a constant r~ cannot separate anything (NaN when there are none).
    equal_length_fraction : fraction of the non-tied pairs with equal suffix lengths.
    """

    loss: float
    accuracy: float
    tie_fraction: float
    n_pairs: int
    return_correlation: float
    constant_accuracy: float = math.nan
    equal_length_accuracy: float = math.nan
    equal_length_fraction: float = math.nan


def draw_pairs(mask: Tensor, n_pairs: int, generator: torch.Generator) -> Tensor:
    """Draw ``n_pairs`` pairs ``((i, n), (j, m))`` of sub-trajectories uniformly.

    Each end is drawn independently and uniformly among all valid (segment, offset)
    combinations ``{(i, n): mask[i, n]}`` (every offset, not only 0), with replacement.
    A pair may join two suffixes of the same segment; a pair of identical ends is a tie.

    Parameters
    ----------
    mask : (N, L) bool.
    n_pairs : number of pairs, >= 1.
    generator : CPU ``torch.Generator`` (the draws are made on the CPU).

    Returns
    -------
    pairs : (n_pairs, 4) int64 on ``mask.device``, columns ``(i, n, j, m)``.
    """
    if n_pairs < 1:
        raise ValueError(f"n_pairs must be >= 1, got {n_pairs}")
    valid = mask.detach().reshape(-1).cpu().nonzero().squeeze(1)  # flat indices (M,)
    if valid.numel() == 0:
        raise ValueError("mask has no real steps: cannot draw ranking pairs")
    L = mask.shape[1]
    k = torch.randint(valid.numel(), (2, n_pairs), generator=generator)
    flat = valid[k]  # (2, n_pairs)
    pairs = torch.stack([flat[0] // L, flat[0] % L, flat[1] // L, flat[1] % L], dim=1)
    return pairs.to(mask.device)


def _stats_from(U_a: Tensor, U_b: Tensor, R_a: Tensor, R_b: Tensor, loss: Tensor,
                len_a: Tensor | None = None, len_b: Tensor | None = None) -> RankingStats:
    """:class:`RankingStats` of drawn pairs; ``len_a``, ``len_b`` (P,) are the suffix lengths."""
    with torch.no_grad():
        sign = torch.sign(R_a - R_b)
        untied = sign != 0
        n_untied = int(untied.sum())
        n_total = sign.numel()
        margin = sign * (U_a - U_b).to(torch.float64)
        accuracy = float((margin[untied] > 0).double().mean()) if n_untied else math.nan
        const = eq_acc = eq_frac = math.nan
        if len_a is not None and n_untied:
            longer = torch.sign((len_a - len_b).to(torch.float64))[untied]
            s = sign[untied].to(torch.float64)
            const = max(float((longer * s > 0).double().mean()),
                        float((longer * s < 0).double().mean()))
            equal = longer == 0
            eq_frac = float(equal.double().mean())
            if bool(equal.any()):
                eq_acc = float((margin[untied][equal] > 0).double().mean())
        U = torch.cat([U_a, U_b]).to(torch.float64)
        R = torch.cat([R_a, R_b])
        Uc, Rc = U - U.mean(), R - R.mean()
        denom = torch.sqrt((Uc * Uc).sum() * (Rc * Rc).sum())
        corr = float((Uc * Rc).sum() / denom) if float(denom) > 0 else math.nan
        return RankingStats(
            loss=float(loss.detach()),
            accuracy=accuracy,
            tie_fraction=1.0 - n_untied / n_total,
            n_pairs=n_untied,
            return_correlation=corr,
            constant_accuracy=const,
            equal_length_accuracy=eq_acc,
            equal_length_fraction=eq_frac,
        )


def ranking_loss(
    r_tilde: Tensor,
    reward: Tensor,
    mask: Tensor,
    gamma: float,
    n_pairs: int,
    generator: torch.Generator | None,
    *,
    pairs: Tensor | None = None,
) -> tuple[Tensor, RankingStats]:
    """Ranking loss of eq. (loss) averaged over random pairs (eq. (diff objective)).

    ``R = suffix_sums(reward)`` (undiscounted, float64), ``U = discounted_suffix_sums(r_tilde,
    gamma)``; for each drawn pair with ``R_a != R_b`` the winner is the end with the larger
    ``R`` and the pair costs ``softplus(-(U_win - U_lose))`` (stable for any magnitude of U).
    Pairs with ``R_a == R_b`` (exactly) are skipped.  When every pair is tied the loss is an
    exact zero that is still connected to ``r_tilde``'s graph (backward gives zero gradients)
    and ``stats.n_pairs == 0``.

    Parameters
    ----------
    r_tilde : (N, L) ``r~(s_t)`` (differentiable; its dtype sets the loss dtype).
    reward : (N, L) true rewards.
    mask : (N, L) bool, True on real steps (a prefix of each row).
    gamma : discount in [0, 1].
    n_pairs : number of pairs drawn by :func:`draw_pairs` (ignored when ``pairs`` is given).
    generator : CPU generator for :func:`draw_pairs` (may be None when ``pairs`` is given).
    pairs : optional explicit (P, 4) int64 pairs ``(i, n, j, m)``.

    Returns
    -------
    loss : scalar tensor; stats : :class:`RankingStats`.
    """
    if not (r_tilde.shape == reward.shape == mask.shape) or r_tilde.dim() != 2:
        raise ValueError(
            f"r_tilde, reward, mask must all be (N, L), got {tuple(r_tilde.shape)}, "
            f"{tuple(reward.shape)}, {tuple(mask.shape)}"
        )
    if pairs is None:
        if generator is None:
            raise ValueError("generator is None: pass a torch.Generator or explicit pairs")
        pairs = draw_pairs(mask, n_pairs, generator)
    else:
        pairs = pairs.to(device=mask.device, dtype=torch.int64)
        if pairs.dim() != 2 or pairs.shape[1] != 4 or pairs.shape[0] < 1:
            raise ValueError(f"pairs must be (P >= 1, 4), got {tuple(pairs.shape)}")
        if not bool(mask[pairs[:, 0], pairs[:, 1]].all() and mask[pairs[:, 2], pairs[:, 3]].all()):
            raise ValueError("pairs reference padding steps (mask is False there)")
    R = suffix_sums(reward, mask)
    U = discounted_suffix_sums(r_tilde, mask, gamma)
    i, n, j, m = pairs.unbind(1)
    U_a, U_b = U[i, n], U[j, m]
    R_a, R_b = R[i, n], R[j, m]
    sign = torch.sign(R_a - R_b).to(U.dtype)  # +1: a wins, -1: b wins, 0: tie
    untied = sign != 0
    per_pair = F.softplus(-sign * (U_a - U_b))
    n_untied = untied.sum()
    loss = torch.where(untied, per_pair, torch.zeros_like(per_pair)).sum() / n_untied.clamp(min=1)
    lengths = mask.sum(dim=1)
    return loss, _stats_from(U_a.detach(), U_b.detach(), R_a, R_b, loss,
                             lengths[i] - n, lengths[j] - m)


def naive_ranking_loss(
    r_tilde: Tensor,
    reward: Tensor,
    mask: Tensor,
    gamma: float,
    pairs: Tensor,
) -> Tensor:
    """Readable per-pair reference of :func:`ranking_loss` (test oracle, speed baseline).

    Literally eq. (loss): for every pair ``(i, n, j, m)``, sum the true rewards and the
    discounted r~ along each suffix with Python loops, skip ties, and average
    ``-log(e^{U_win} / (e^{U_win} + e^{U_lose}))``.  Overflows for ``|U| > ~700`` (float64):
    use it on moderate values only.  Returns a scalar (0 when every pair is tied).
    """
    lengths = mask.sum(dim=1).tolist()
    total = r_tilde.new_zeros(())
    count = 0
    for i, n, j, m in pairs.tolist():
        R_a = sum(float(reward[i, t]) for t in range(n, lengths[i]))
        R_b = sum(float(reward[j, t]) for t in range(m, lengths[j]))
        if R_a == R_b:
            continue
        U_a = sum(gamma ** (t - n) * r_tilde[i, t] for t in range(n, lengths[i]))
        U_b = sum(gamma ** (t - m) * r_tilde[j, t] for t in range(m, lengths[j]))
        U_win, U_lose = (U_a, U_b) if R_a > R_b else (U_b, U_a)
        total = total - torch.log(torch.exp(U_win) / (torch.exp(U_win) + torch.exp(U_lose)))
        count += 1
    return total / max(count, 1)


def evaluate_on_segments(tweaker: RewardTweaker, segments: Segments) -> Tensor:
    """``r~`` on the real states of ``segments``: one forward pass over the packed states.

    Returns (N, Lmax) with 0 in padding.
    """
    mask = segments.mask
    r_packed = tweaker(segments.obs[mask])  # (M,)
    r_tilde = r_packed.new_zeros(mask.shape)
    return r_tilde.masked_scatter(mask, r_packed)


def tweaker_update(
    tweaker: RewardTweaker,
    optimizer: torch.optim.Optimizer,
    segments: Segments,
    gamma: float,
    n_pairs: int,
    generator: torch.Generator,
    *,
    evaluate: Callable[[RewardTweaker, Segments], Tensor] | None = None,
) -> RankingStats:
    """One gradient step of the ranking loss (Algorithm 1, "Minimize sum L(r~; ...)").

    Forward r~ over the packed real states, :func:`ranking_loss`, backward, ``optimizer.step``.
    When every drawn pair is tied (``stats.n_pairs == 0``) no step is taken.  ``evaluate``
    (default :func:`evaluate_on_segments`) computes r~ (N, Lmax) on the segments; the fast
    path (:mod:`rt.deep.fast_tweaker`) passes its bf16 evaluation here.
    """
    r_tilde = (evaluate or evaluate_on_segments)(tweaker, segments)
    loss, stats = ranking_loss(r_tilde, segments.reward, segments.mask, gamma, n_pairs, generator)
    if stats.n_pairs > 0:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return stats


@torch.no_grad()
def ranking_diagnostics(
    tweaker: RewardTweaker,
    segments: Segments,
    gamma: float,
    n_pairs: int,
    generator: torch.Generator,
) -> RankingStats:
    """:class:`RankingStats` of ``tweaker`` on (held-out) ``segments``, without gradients."""
    r_tilde = evaluate_on_segments(tweaker, segments)
    _, stats = ranking_loss(r_tilde, segments.reward, segments.mask, gamma, n_pairs, generator)
    return stats
