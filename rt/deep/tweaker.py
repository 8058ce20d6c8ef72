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

Calibration options (issue 14; each default is the paper's)
-----------------------------------------------------------
``pairing`` (:class:`rt.deep.pairs.PairSampler`): which pairs ``(i, n), (j, m)`` are drawn
-- all (paper), equal suffix lengths, the same start time, or whole segments (the authors'
code);
``bound`` (:class:`RewardTweaker`): ``r~ = B tanh(f / B)``; ``weight_decay``: the tweaker's
Adam weight decay; ``time_labels`` (:meth:`rt.deep.buffer.EpisodeReplayBuffer.sample_segments`):
the paper's relabelled remaining time or the stored one; ``standardize``, ``combine``,
``beta`` (:func:`reward_as_used`): how r~ enters the critic's reward.

How the MLP runs (``tweak_precision``, ``tweak_compile``) and why r~ is computed once per
distinct state: :mod:`rt.deep.rows`.

See ``docs/profile.md`` for where the time goes and ``docs/benchmarks.md`` for numbers.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rt.deep.buffer import Segments
from rt.deep.config import COMBINES
from rt.deep.pairs import PAPER, PairSampler, draw_pairs
from rt.deep.rows import evaluate_states, forward_rows
from rt.deep.stats import pearson

__all__ = [
    "RewardTweaker",
    "RankingStats",
    "discounted_suffix_sums",
    "suffix_sums",
    "ranking_loss",
    "tweaker_update",
    "ranking_diagnostics",
    "subsample_states",
    "flops_per_row",
    "evaluate_on_segments",
    "standardization",
    "reward_as_used",
]


class RewardTweaker(nn.Module):
    """State reward ``r~(s)``: MLP ``|s| -> 256 -> 256 -> 256 -> 1`` with ReLU (appendix).

    Parameters
    ----------
    obs_dim : ``|s|`` (including the time feature if any).
    hidden : hidden widths; ``()`` gives a linear ``r~(s) = w^T s + b``.
    bound : ``B``.  0 (paper): ``r~(s) = f(s)``, the MLP's output.  ``B > 0``:
        ``r~(s) = B tanh(f(s) / B)``, so ``|r~| <= B`` (= B where float32 tanh
        saturates); ``B tanh(x / B) = x + O(x^3 / B^2)``, so a small initial ``f`` is
        hardly changed and ``B -> inf`` recovers the paper's r~ (``B tanh(f)`` would
        instead rescale the initial output by ``B``).  The bound is part of the function
        class: the ranking loss trains the bounded r~.
    """

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (256, 256, 256),
                 bound: float = 0.0) -> None:
        super().__init__()
        if obs_dim < 1:
            raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
        if not (math.isfinite(bound) and bound >= 0.0):
            raise ValueError(f"bound must be finite and >= 0 (0: unbounded), got {bound}")
        self.bound = float(bound)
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
        f = self.net(obs).squeeze(-1)
        if self.bound:
            return self.bound * torch.tanh(f / self.bound)
        return f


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
    return_correlation : Pearson correlation (:func:`rt.deep.stats.pearson`) of ``U`` and
        ``R`` over both ends of all drawn pairs (NaN when either is constant).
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
    #: states r~ was evaluated on (forward and backward) for this step
    rows: int = 0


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
        corr = pearson(torch.cat([U_a, U_b]).to(torch.float64).cpu().numpy(),
                       torch.cat([R_a, R_b]).to(torch.float64).cpu().numpy())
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
    n_pairs : number of pairs of the paper's pairing drawn by
        :func:`rt.deep.pairs.draw_pairs` (ignored when ``pairs`` is given).
    generator : CPU generator of the draw (may be None when ``pairs`` is given).
    pairs : optional explicit (P, 4) int64 pairs ``(i, n, j, m)``, e.g. drawn by a
        :class:`rt.deep.pairs.PairSampler` of another pairing.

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


def flops_per_row(obs_dim: int, hidden: tuple[int, ...]) -> int:
    """FLOPs of one state in a tweaker update, forward and backward: ``6 sum in * out`` over
    the MLP's layers (``obs_dim -> hidden... -> 1``; 2 per multiply-add forward, 4 backward
    for the input and weight gradients); biases and activations left out."""
    widths = [int(obs_dim), *map(int, hidden), 1]
    return 6 * sum(a * b for a, b in zip(widths, widths[1:], strict=False))


def subsample_states(mask: Tensor, m: int, generator: torch.Generator
                     ) -> tuple[Tensor, Tensor]:
    """A uniform subsample of ``m`` states of each segment, and its Horvitz-Thompson weights.

    Segment ``i`` (``L_i = mask[i].sum()`` real states) keeps ``min(m, L_i)`` of them, drawn
    uniformly without replacement, each with weight ``w_i = L_i / min(m, L_i)``. With
    ``y_t = gamma^(t - n) r~(s_t)`` for ``t >= n`` (0 before), the suffix sum
    ``U(tau_i^n) = sum_t y_t`` of eq. (loss) is estimated by ``U^ = w_i sum_{t in S_i} y_t``:
    every state is kept with probability ``m / L_i``, so ``E[U^] = U`` for every offset ``n``
    at once (the segment sum of the issue, ``(L/m)`` times the kept states' sum, is the
    case ``n = 0``, ``gamma = 1``).

    Variance: ``Var(U^) = L_i^2 (1 - m / L_i) S^2 / m``, with ``S^2`` the (n - 1) variance of
    the ``y_t`` over the segment's ``L_i`` states: zero for ``m = L_i``, about ``L_i / m``
    times ``L_i S^2`` for ``m << L_i``. The gradient of the ranking loss is
    ``sigmoid(-(U_win - U_lose)) (dU_win - dU_lose)``: the ``dU^`` are unbiased too, but the
    sigmoid is taken at the noisy ``U^``, so the step is the exact gradient of
    ``E_S[softplus(-(U^_win - U^_lose))]``, a smoothed version of the loss, not an unbiased
    gradient of eq. (loss) itself; its noise grows like ``L / m - 1`` on top of that of the
    pair draw. The true returns ``R`` stay exact (rewards are stored).

    Parameters
    ----------
    mask : (N, L) bool, True on real steps (a prefix of each row).
    m : states per segment, >= 1.
    generator : CPU ``torch.Generator`` (the draw is made on the CPU).

    Returns
    -------
    keep : (N, L) bool, the kept states (a subset of ``mask``).
    weight : (N,) float32, ``L_i / min(m, L_i)``.
    """
    if m < 1:
        raise ValueError(f"m={m}, expected >= 1")
    cpu_mask = mask.detach().cpu()
    keys = torch.rand(cpu_mask.shape, generator=generator)
    keys[~cpu_mask] = 2.0  # padding last
    k = min(m, cpu_mask.shape[1])
    idx = keys.topk(k, dim=1, largest=False).indices
    keep = torch.zeros_like(cpu_mask).scatter_(1, idx, True) & cpu_mask
    lengths = cpu_mask.sum(dim=1)
    weight = lengths.float() / lengths.clamp(max=m).clamp(min=1).float()
    return keep.to(mask.device), weight.to(mask.device)


def evaluate_on_segments(tweaker: RewardTweaker, segments: Segments, *,
                         precision: str = "fp32", bucket: int | None = None,
                         compile: bool = False) -> Tensor:
    """``r~`` on the real states of ``segments``: one forward pass over their distinct
    packed states (:func:`evaluate_states`), as float32 (N, Lmax) with 0 in padding.

    ``precision``, ``bucket``, ``compile``: how the MLP runs (:func:`forward_rows`); the
    default, fp32, is the readable computation. Differentiable with respect to the
    tweaker's parameters.
    """
    mask = segments.mask
    forward = forward_rows(precision, next(tweaker.parameters()).device, bucket, compile,
                           capacity=mask.numel())
    r_packed, _ = evaluate_states(tweaker, segments.obs[mask], forward)  # (M,)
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
    sampler: PairSampler = PAPER,
    subsample: int = 0,
    precision: str = "fp32",
    bucket: int | None = None,
    compile: bool = False,
) -> RankingStats:
    """One gradient step of the ranking loss (Algorithm 1, "Minimize sum L(r~; ...)").

    Forward r~ over the distinct packed real states (:func:`evaluate_states`),
    :func:`ranking_loss`, backward, ``optimizer.step``. When every drawn pair is tied
    (``stats.n_pairs == 0``) no step is taken. ``precision`` / ``bucket`` / ``compile``: how
    the MLP runs (:func:`forward_rows`; the default fp32 is the reference; ``"auto"`` is
    bf16 on AMX CPUs); the pairs and the loss are the same in every precision (the loss and
    U in float32 from the bf16 r~). ``stats.rows`` counts the distinct rows evaluated.
    ``sampler``: which pairs (:class:`rt.deep.pairs.PairSampler`, built once from
    ``tweak_pairing``; the paper's by default), drawn after the subsample.
    ``subsample`` m > 0: r~ on m states of each segment only, weighted so that every suffix
    sum stays unbiased (:func:`subsample_states`, drawn from ``generator`` before the pairs);
    0: every state (the paper; the same draws as before the option existed).
    """
    if subsample:
        keep, weight = subsample_states(segments.mask, subsample, generator)
    else:
        keep, weight = segments.mask, None
    forward = forward_rows(precision, keep.device, bucket, compile, capacity=keep.numel())
    r_packed, rows = evaluate_states(tweaker, segments.obs[keep], forward)
    r_tilde = r_packed.new_zeros(keep.shape).masked_scatter(keep, r_packed)
    if weight is not None:
        r_tilde = r_tilde * weight[:, None]
    loss, stats = ranking_loss(r_tilde, segments.reward, segments.mask, gamma, n_pairs, None,
                               pairs=sampler.draw(segments, n_pairs, generator))
    if stats.n_pairs > 0:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return dataclasses.replace(stats, rows=rows)


@torch.no_grad()
def ranking_diagnostics(
    tweaker: RewardTweaker,
    segments: Segments,
    gamma: float,
    n_pairs: int,
    generator: torch.Generator,
    *,
    sampler: PairSampler = PAPER,
) -> RankingStats:
    """:class:`RankingStats` of ``tweaker`` on (held-out) ``segments``, without gradients,
    on ``n_pairs`` pairs of ``sampler`` (the paper's by default)."""
    r_tilde = evaluate_on_segments(tweaker, segments)
    _, stats = ranking_loss(r_tilde, segments.reward, segments.mask, gamma, n_pairs, None,
                            pairs=sampler.draw(segments, n_pairs, generator))
    return stats


def standardization(r_tilde: Tensor, reward: Tensor) -> tuple[float, float]:
    """``(a, b)`` with ``a r~ + b = (r~ - mean r~) / std r~ * std r + mean r`` on a batch.

    Means and (population) standard deviations over the batch, in float64.  Where
    ``std r~ = 0`` (a constant r~ on the batch) ``a = 0``: the result is the batch mean of
    r (r~ carries no ranking information there); where ``std r = 0``, ``a = 0`` as well.
    """
    rt_, r = r_tilde.detach().double(), reward.detach().double()
    s_t, s_r = float(rt_.std(unbiased=False)), float(r.std(unbiased=False))
    a = s_r / s_t if s_t > 0 else 0.0
    return a, float(r.mean()) - a * float(rt_.mean())


def reward_as_used(r_tilde: Tensor, reward: Tensor, *, combine: str = "replace",
                   beta: float = 1.0, standardize: bool = False,
                   affine: tuple[float, float] | None = None
                   ) -> tuple[Tensor, tuple[float, float] | None]:
    """The critic's reward from ``r~(s_t)`` and ``r_t`` (Algorithm 1, TD3 step; issue 14).

    The one transformation used everywhere r~ is used (the critic target in
    :meth:`rt.deep.train.Trainer.learn`, :meth:`rt.deep.load.LearnedRewardFn.used`,
    :class:`rt.deep.wrappers.LearnedReward`):

    1. ``standardize``: ``x = a r~ + b`` with ``affine = (a, b)``, by default
       :func:`standardization` of this batch (``affine`` given: those numbers, e.g. the
       ones of the last TD3 batch stored with a checkpoint); else ``x = r~``;
    2. ``combine="replace"`` (paper): ``x``; ``"add"``: ``r + beta x``.

    The bound ``B tanh(f / B)`` is inside :class:`RewardTweaker` itself.  Returns the
    reward, same dtype and shape as ``r_tilde``, and the affine map used (None without
    standardization).
    """
    x = r_tilde
    if standardize:
        if affine is None:
            affine = standardization(r_tilde, reward)
        x = r_tilde * affine[0] + affine[1]
    else:
        affine = None
    if combine == "add":
        x = reward.to(x.dtype) + beta * x
    elif combine != "replace":
        raise ValueError(f"combine={combine!r}, expected one of {COMBINES}")
    return x, affine
