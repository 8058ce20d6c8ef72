"""CPU set-up for the deep path: bf16 (AMX) detection, allocator tuning, threads.

Why (measured, see ``docs/profile.md``): on one core the tweaker update at the paper's size
moves activations of 25600 x 256 floats; glibc returns such blocks to the OS after every
free (they are above its mmap threshold), so every update page-faults them in again.
Raising malloc's mmap and trim thresholds keeps them in the heap.  bf16 matrix products run
on AMX tiles where the CPU has them (about 20x the fp32 rate on the (25600 x 256) x
(256 x 256) product); without AMX, bf16 is emulated and slower than fp32, so ``"auto"``
picks bf16 only when AMX is present.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
from pathlib import Path
from typing import Literal

import torch

__all__ = [
    "PRECISIONS",
    "Precision",
    "cpu_flags",
    "has_amx_bf16",
    "resolve_precision",
    "tune_allocator",
    "release_free_memory",
    "setup_cpu",
]

Precision = Literal["auto", "fp32", "bf16"]
PRECISIONS: tuple[str, ...] = ("auto", "fp32", "bf16")

# glibc mallopt parameter numbers (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# Largest values glibc accepts: mmap threshold <= HEAP_MAX/2 (32 MiB on 64-bit), trim any int.
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024
_TRIM_THRESHOLD = 2**31 - 1


@functools.lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The ``flags`` of the first processor in ``/proc/cpuinfo`` (empty set if unreadable)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def has_amx_bf16() -> bool:
    """True when the CPU has AMX bf16 tiles and this torch's oneDNN can use them.

    Both the kernel's view (``amx_bf16`` and ``amx_tile`` in ``/proc/cpuinfo``, which also
    means the OS enabled the tile state) and torch's (``torch.backends.mkldnn`` available)
    must agree.  ``ONEDNN_MAX_CPU_ISA`` set below AMX (e.g. ``AVX512_CORE``) disables it.
    """
    flags = cpu_flags()
    if not {"amx_bf16", "amx_tile"} <= flags:
        return False
    if not torch.backends.mkldnn.is_available():
        return False
    isa = os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper()
    return not (isa and "AMX" not in isa and isa != "ALL" and isa != "DEFAULT")


def resolve_precision(precision: str, device: torch.device | str | None = None
                      ) -> Literal["fp32", "bf16"]:
    """``"auto"`` -> ``"bf16"`` where bf16 is fast, else ``"fp32"``; others pass through.

    On the CPU (``device`` None or a CPU device) bf16 is fast with AMX
    (:func:`has_amx_bf16`); on CUDA where ``torch.cuda.is_bf16_supported()`` (Ampere and
    later; untested here, no GPU). Raises ``ValueError`` for anything but ``"auto"``,
    ``"fp32"``, ``"bf16"``.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r}, expected one of {PRECISIONS}")
    if precision == "auto":
        if device is not None and torch.device(device).type == "cuda":
            return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
        return "bf16" if has_amx_bf16() else "fp32"
    return precision  # type: ignore[return-value]


@functools.lru_cache(maxsize=1)
def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        lib = ctypes.CDLL(name)
        lib.mallopt  # noqa: B018 -- glibc only (musl has no mallopt)
    except (OSError, AttributeError):
        return None
    return lib


def tune_allocator(
    mmap_threshold: int = _MMAP_THRESHOLD_MAX, trim_threshold: int = _TRIM_THRESHOLD
) -> bool:
    """Raise glibc malloc's mmap and trim thresholds for this process (``mallopt``).

    Blocks below ``mmap_threshold`` bytes come from the heap and freed memory is returned
    to the OS only above ``trim_threshold`` bytes of free top, so the big activation
    buffers of an update are reused instead of page-faulted in on every call.  The same
    effect at start-up: ``GLIBC_TUNABLES=glibc.malloc.mmap_threshold=33554432:``
    ``glibc.malloc.trim_threshold=2147483647``.  Affects later allocations only.

    Returns True if both calls succeeded (False on a non-glibc libc: nothing changed).
    """
    if not 0 < mmap_threshold <= _MMAP_THRESHOLD_MAX:
        raise ValueError(
            f"mmap_threshold={mmap_threshold}, expected in (0, {_MMAP_THRESHOLD_MAX}]"
        )
    if not 0 < trim_threshold <= _TRIM_THRESHOLD:
        raise ValueError(f"trim_threshold={trim_threshold}, expected in (0, {_TRIM_THRESHOLD}]")
    lib = _libc()
    if lib is None:
        return False
    ok_mmap = lib.mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold)) == 1
    ok_trim = lib.mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)) == 1
    return ok_mmap and ok_trim


def release_free_memory() -> bool:
    """Give the heap's free pages back to the OS now (glibc ``malloc_trim(0)``).

    With :func:`tune_allocator`'s trim threshold glibc never does so by itself, so RSS keeps
    the high-water mark of every one-off peak: a checkpoint copies the stored transitions
    about four times (state dict, ``torch.save`` bytes, the file written from them), and
    each checkpoint's peak stayed resident, ~250 B per stored transition on the testbed.
    Call this after such a peak; the hot path's blocks fault in again once. Returns True
    if it ran, False on a non-glibc libc (nothing tuned there, nothing to do).
    """
    lib = _libc()
    if lib is None or not hasattr(lib, "malloc_trim"):
        return False
    lib.malloc_trim(0)
    return True


def setup_cpu(threads: int = 1, *, allocator: bool = True) -> dict[str, object]:
    """Process set-up for training/benchmarks: torch threads, allocator, precision report.

    Parameters
    ----------
    threads : ``torch.set_num_threads`` (the project uses 1; two threads on two shared
        cores were 2-15x slower whenever another process ran).
    allocator : apply :func:`tune_allocator`.

    Returns
    -------
    dict with ``threads``, ``allocator_tuned``, ``amx_bf16`` and ``auto_precision``.
    """
    if threads < 1:
        raise ValueError(f"threads={threads}, expected >= 1")
    torch.set_num_threads(threads)
    tuned = tune_allocator() if allocator else False
    return {
        "threads": threads,
        "allocator_tuned": tuned,
        "amx_bf16": has_amx_bf16(),
        "auto_precision": resolve_precision("auto"),
    }
