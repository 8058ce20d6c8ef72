"""Fast tweaker update: :func:`rt.deep.tweaker.tweaker_update` with bf16 on AMX CPUs.

Same semantics as the reference (paper Sec. 4, eq. (loss), Algorithm 1 "Minimize
sum L(r~; ...)"): the same ranking pairs are drawn from the same ``generator`` (the draw is
:func:`rt.deep.tweaker.draw_pairs` inside :func:`rt.deep.tweaker.ranking_loss`), the loss is
the same float32 computation, the optimizer is the caller's.  What changes is how
``r~(s)`` is evaluated on the packed real states of the segments (``M`` rows):

* ``fp32``: the reference computation, unchanged (bit-identical results; its speed comes
  from :func:`rt.deep.cpu.tune_allocator`, applied process-wide).
* ``bf16``: the MLP runs under ``torch.autocast("cpu", torch.bfloat16)`` (fp32 master
  weights, the caller's fp32 optimizer); its output is cast to float32 before the ranking
  loss.  The packed row count ``M`` is rounded up to a multiple of ``bucket`` with zero rows
  whose outputs are dropped (they get zero gradient): oneDNN builds one AMX kernel per
  matrix shape (about 1.4 ms per new shape per product) and a fresh ``M`` every update
  would rebuild all of them.

* ``compile=True`` (bf16 only): the autocast MLP is ``torch.compile``-d with a dynamic row
  count (one graph for every bucket; a new row count costs no recompilation).  Inductor
  fuses bias + ReLU (+ the bf16 casts) into one pass after each matmul and ReLU backward
  with the bias-gradient reduction, the element-wise half of the eager bf16 update (paper
  size: 65 -> 49 ms).  The first call compiles (a fresh process: about 15 s with an empty
  inductor cache, 4 s with a warm one).  fp32 is never compiled (it did not pay).

See ``docs/profile.md`` for where the time goes and ``docs/benchmarks.md`` for numbers.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from rt.deep.buffer import Segments
from rt.deep.cpu import resolve_precision
from rt.deep.tweaker import (
    RankingStats,
    RewardTweaker,
    evaluate_on_segments,
    evaluate_states,
    tweaker_update,
)

__all__ = ["auto_bucket", "bucket_rows", "evaluate_packed", "fast_tweaker_update"]


def auto_bucket(capacity: int) -> int:
    """Row bucket for at most ``capacity`` packed states (``n_segments * max_len``).

    A multiple of 256 such that at most about 32 distinct bucketed row counts occur, so the
    oneDNN primitives stay in its cache (1024 entries by default): 256 up to 8192 rows,
    1024 at the paper's 25600.
    """
    if capacity < 1:
        raise ValueError(f"capacity={capacity}, expected >= 1")
    return 256 * max(1, math.ceil(capacity / (256 * 32)))


def bucket_rows(m: int, bucket: int) -> int:
    """``m`` rounded up to a multiple of ``bucket`` (``bucket = 1``: ``m`` itself)."""
    if bucket < 1:
        raise ValueError(f"bucket={bucket}, expected >= 1")
    if m < 1:
        raise ValueError(f"m={m}, expected >= 1")
    return -(-m // bucket) * bucket


def _forward_bf16(tweaker: RewardTweaker, x: Tensor) -> Tensor:
    with torch.autocast(x.device.type, dtype=torch.bfloat16):
        return tweaker(x).float()


_COMPILED: dict[str, object] = {}


def _compiled_forward_bf16():
    """The process-wide compiled :func:`_forward_bf16` (created on first use)."""
    if "bf16" not in _COMPILED:
        _COMPILED["bf16"] = torch.compile(_forward_bf16, dynamic=True)
    return _COMPILED["bf16"]


def evaluate_packed(
    tweaker: RewardTweaker,
    segments: Segments,
    *,
    precision: str = "auto",
    bucket: int | None = None,
    compile: bool = False,
) -> Tensor:
    """``r~`` on the real states of ``segments``, as float32 (N, Lmax) with 0 in padding.

    ``precision="fp32"`` is exactly :func:`rt.deep.tweaker.evaluate_on_segments`.
    ``"bf16"`` runs the MLP under autocast on ``bucket_rows(M, bucket)`` rows (``bucket``
    defaults to :func:`auto_bucket` of ``N * Lmax``); ``"auto"`` picks bf16 on AMX CPUs.
    ``compile`` uses the compiled bf16 MLP (ignored in fp32).  Differentiable with respect
    to the tweaker's parameters.
    """
    if resolve_precision(precision, next(tweaker.parameters()).device) == "fp32":
        return evaluate_on_segments(tweaker, segments)
    mask = segments.mask
    forward = forward_rows(precision, auto_bucket(mask.numel()) if bucket is None else bucket,
                           compile)
    r_packed, _ = evaluate_states(tweaker, segments.obs[mask], forward)
    r_tilde = r_packed.new_zeros(mask.shape)
    return r_tilde.masked_scatter(mask, r_packed)


def forward_rows(precision: str, bucket: int, compile: bool):
    """``forward(tweaker, rows) -> r~ (M,)`` of :func:`rt.deep.tweaker.evaluate_states` for
    ``precision``: None (the fp32 MLP) when it resolves to fp32, else the bf16 MLP on the
    rows padded to a multiple of ``bucket`` (the padding's outputs are dropped)."""
    def bf16(tweaker: RewardTweaker, packed: Tensor) -> Tensor:
        if resolve_precision(precision, packed.device) == "fp32":
            return tweaker(packed)
        m = packed.shape[0]
        rows = bucket_rows(m, bucket)
        if rows > m:
            packed = torch.cat([packed, packed.new_zeros(rows - m, packed.shape[1])])
        run = _compiled_forward_bf16() if compile else _forward_bf16
        return run(tweaker, packed)[:m]

    return bf16


def fast_tweaker_update(
    tweaker: RewardTweaker,
    optimizer: torch.optim.Optimizer,
    segments: Segments,
    gamma: float,
    n_pairs: int,
    generator: torch.Generator,
    *,
    precision: str = "auto",
    bucket: int | None = None,
    compile: bool = False,
    pairing: str = "paper",
    subsample: int = 0,
) -> RankingStats:
    """One ranking step, as :func:`rt.deep.tweaker.tweaker_update` (same pairs, same loss).

    Parameters
    ----------
    tweaker, optimizer, segments, gamma, n_pairs, generator : as the reference.
    precision : ``"auto"`` (bf16 on AMX CPUs, else fp32), ``"fp32"`` (bit-identical to the
        reference) or ``"bf16"`` (forced; slow on CPUs without AMX).
    bucket : row bucket of the bf16 path (None: :func:`auto_bucket`).
    compile : ``torch.compile`` the bf16 MLP (forward and backward); no effect in fp32.
    pairing : which pairs are drawn, as the reference (:func:`rt.deep.tweaker.pair_key`).
    subsample : states per segment r~ is evaluated on (0: all), as the reference
        (:func:`rt.deep.tweaker.subsample_states`).

    Returns
    -------
    :class:`rt.deep.tweaker.RankingStats` (loss and U in float32 from the bf16 r~).
    """
    capacity = segments.mask.numel()
    forward = forward_rows(precision, auto_bucket(capacity) if bucket is None else bucket,
                           compile)
    return tweaker_update(tweaker, optimizer, segments, gamma, n_pairs, generator,
                          forward=forward, pairing=pairing, subsample=subsample)
