"""How r~ is evaluated on the packed states of a tweaker update: once per distinct state, in
fp32 or bf16 (paper, Sec. 4; ``tweak_precision``, ``tweak_compile``).

Distinct states
---------------
On the testbeds every segment runs to its episode's end (``max_len`` = T), so the segments of
one episode share states: :func:`unique_states` finds the distinct rows and
:func:`evaluate_states` computes r~ once per row, gathering the results back.

Precision (:func:`forward_rows`)
--------------------------------
The same pairs are drawn from the same generator and the loss is the same float32
computation in every precision; what changes is how ``r~(s)`` is evaluated on the ``M``
distinct packed states of an update:

* ``fp32`` (the default of :func:`rt.deep.tweaker.tweaker_update`): the MLP as written
  (its speed comes from :func:`rt.deep.cpu.tune_allocator`, applied process-wide).
* ``bf16``: the MLP under ``torch.autocast(torch.bfloat16)`` (fp32 master weights, the
  caller's fp32 optimizer), its output cast to float32 before the loss; ``M`` is rounded up
  to a multiple of ``bucket`` with zero rows whose outputs are dropped (they get zero
  gradient): oneDNN builds one AMX kernel per matrix shape (about 1.4 ms per new shape per
  product) and a fresh ``M`` every update would rebuild all of them. ``"auto"`` is bf16 on
  AMX CPUs, fp32 elsewhere (bf16 without AMX is about 10x slower).
* ``compile=True`` (bf16 only): the autocast MLP ``torch.compile``-d with a dynamic row
  count (one graph for every bucket): Inductor fuses bias + ReLU (+ the casts) after each
  matmul (paper size: 65 -> 49 ms); the first call compiles (about 15 s with an empty
  inductor cache). fp32 is never compiled (it did not pay).

See ``docs/profile.md`` for where the time goes and ``docs/benchmarks.md`` for numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:
    from rt.deep.tweaker import RewardTweaker

__all__ = ["auto_bucket", "bucket_rows", "evaluate_states", "forward_rows", "unique_states"]


def _row_keys(packed: Tensor) -> Tensor:
    """(M,) int64 keys of the rows of float32 ``packed`` (M, d): the bits of each component
    (as int32) times odd 64-bit constants, summed with wrap-around. Equal rows have equal
    keys; unequal rows may collide, which :func:`unique_states` checks for. (Sorting the
    keys is about 15x cheaper than ``torch.unique(dim=0)``'s lexicographic sort of rows.)"""
    d = packed.shape[1]
    odd = torch.tensor([(0x9E3779B97F4A7C15 * (2 * j + 1)) % 2**64 - 2**63 for j in range(d)],
                       dtype=torch.int64, device=packed.device)
    return (packed.contiguous().view(torch.int32).long() * odd).sum(dim=1)


def unique_states(packed: Tensor) -> tuple[Tensor, Tensor | None]:
    """The distinct rows of ``packed`` (M, obs_dim) and where each row is among them.

    Segments share states: on the testbeds every segment runs to its episode's end
    (``max_len`` = T), so two segments of one episode hold the same suffix, and early in a
    run 256 segments fall in a few dozen episodes. r~ is then computed once per distinct
    state and gathered back (``r = r~(states)[inverse]``); autograd sums the gathered rows'
    gradients, so the loss and its gradient are those of the per-occurrence computation
    (up to the order of float additions: results are not bit-identical to it). Rows are
    equal when every component is (the relabelled remaining time included).

    Returns
    -------
    states : (U, obs_dim), U <= M; ``packed`` itself when no row repeats (or ``packed`` is
        not float32 (M, obs_dim)).
    inverse : (M,) int64 with ``states[inverse] == packed``, or None when no row repeats.
    """
    M = packed.shape[0]
    if M < 2 or packed.dtype != torch.float32 or packed.dim() != 2:
        return packed, None
    distinct, inverse = torch.unique(_row_keys(packed), return_inverse=True)
    if distinct.shape[0] == M:
        return packed, None  # no row repeats (no two keys are equal)
    first = torch.empty(distinct.shape[0], dtype=torch.int64, device=packed.device)
    first.scatter_(0, inverse, torch.arange(M, device=packed.device))
    states = packed[first]
    if not torch.equal(states[inverse], packed):  # two unequal rows share a key
        states, inverse = torch.unique(packed, dim=0, return_inverse=True)
        if states.shape[0] == M:
            return packed, None
    return states, inverse


def evaluate_states(tweaker: RewardTweaker, packed: Tensor,
                    forward: Callable[[RewardTweaker, Tensor], Tensor] | None = None
                    ) -> tuple[Tensor, int]:
    """``r~`` of every row of ``packed`` (M, obs_dim), computed once per distinct row
    (:func:`unique_states`) by ``forward(tweaker, rows)`` (default: the MLP in fp32).

    Returns ``(r, rows)``: r (M,) and the number of rows evaluated (forward and backward).
    """
    forward = forward or (lambda tw, x: tw(x))
    states, inverse = unique_states(packed)
    r = forward(tweaker, states)
    return (r if inverse is None else r[inverse]), int(states.shape[0])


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


def forward_rows(precision: str, device: torch.device, bucket: int | None, compile: bool, *,
                 capacity: int = 1) -> Callable[[RewardTweaker, Tensor], Tensor] | None:
    """How r~ runs on packed rows (:func:`evaluate_states`'s ``forward``).

    ``precision`` (``tweak_precision``): ``"fp32"`` (None: the MLP as written, the
    reference), ``"bf16"`` or ``"auto"`` (bf16 on AMX CPUs, else fp32:
    :func:`rt.deep.cpu.resolve_precision` on ``device``). In bf16 the MLP runs under
    ``torch.autocast`` (fp32 master weights, the caller's fp32 optimizer) on the rows padded
    with zeros to a multiple of ``bucket`` (their outputs dropped: oneDNN builds one AMX
    kernel per matrix shape), ``torch.compile``-d with a dynamic row count when ``compile``
    (no effect in fp32: it did not pay). ``bucket=None``: :func:`auto_bucket` of
    ``capacity``, the most packed states an update can have (``n_segments * max_len``). See
    the module docstring.
    """
    from rt.deep.cpu import resolve_precision

    if resolve_precision(precision, device) == "fp32":
        return None
    if bucket is None:
        bucket = auto_bucket(capacity)

    def bf16(tweaker: RewardTweaker, packed: Tensor) -> Tensor:
        m = packed.shape[0]
        rows = bucket_rows(m, bucket)
        if rows > m:
            packed = torch.cat([packed, packed.new_zeros(rows - m, packed.shape[1])])
        run = _compiled_forward_bf16() if compile else _forward_bf16
        return run(tweaker, packed)[:m]

    return bf16
