"""Where the deep path computes: ``--device auto|cpu|cuda`` (issue 13).

* :func:`resolve_device`: the option's value -> a ``torch.device`` (``"auto"``: CUDA when
  ``torch.cuda.is_available()``, else the CPU).
* :func:`to_device`: a replay :class:`rt.deep.buffer.Batch` (or
  :class:`rt.deep.buffer.Segments`) with every tensor moved, for
  :meth:`rt.deep.td3.TD3Agent.update` on an agent that lives on another device.

On the CPU nothing moves: ``tensor.to(cpu)`` of a CPU tensor is the tensor itself, so the
CPU numbers are those of earlier versions bit for bit (``tests/test_device.py``). What is
expected on CUDA (not testable on the CPU-only machines of this project): the same fp32
algorithm on CUDA kernels (equal up to float rounding, not bit for bit, to the CPU), bf16
via ``torch.autocast("cuda", dtype=torch.bfloat16)`` with fp32 master weights and Adam, and
``torch.compile`` with inductor's CUDA code generation. Random draws stay on the CPU (the
run's ``torch.Generator`` is a CPU generator; the target-policy noise is drawn there and
then moved), so the random streams do not depend on the device.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    import torch

__all__ = ["DEVICES", "resolve_device", "to_device"]

#: The values of ``--device``.
DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")

B = TypeVar("B")


def resolve_device(name: str) -> torch.device:
    """``"auto"`` -> ``cuda`` if ``torch.cuda.is_available()`` else ``cpu``; ``"cpu"``;
    ``"cuda"`` (also ``"cuda:<index>"``).

    Raises
    ------
    ValueError
        ``device='cuda'`` (or ``'cuda:<i>'``) where ``torch.cuda.is_available()`` is False or
        the index is out of range; anything else than :data:`DEVICES` or ``cuda:<i>``.
    """
    import torch

    if not isinstance(name, str):
        raise ValueError(f"device={name!r}, expected one of {DEVICES}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or (name.startswith("cuda:") and name[5:].isdigit()):
        if not torch.cuda.is_available():
            raise ValueError(f"device={name!r}, but torch.cuda.is_available() is False "
                             "(no CUDA device or a CPU-only torch): use --device cpu or auto")
        dev = torch.device(name)
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device={name!r}, but torch.cuda.device_count() is "
                             f"{torch.cuda.device_count()}")
        return dev
    raise ValueError(f"device={name!r}, expected one of {DEVICES} (or 'cuda:<index>')")


def to_device(batch: B, device: torch.device | str) -> B:
    """A copy of the dataclass ``batch`` with every tensor field on ``device``.

    For :class:`rt.deep.buffer.Batch` and :class:`rt.deep.buffer.Segments` (any dataclass of
    tensors; non-tensor fields are kept). Tensors already there are kept as they are (no
    copy), so on the CPU this changes nothing.
    """
    import torch

    if not dataclasses.is_dataclass(batch) or isinstance(batch, type):
        raise ValueError(f"batch={type(batch).__name__}, expected a dataclass of tensors "
                         "(rt.deep.buffer.Batch or Segments)")
    dev = torch.device(device)
    moved = {f.name: (v.to(dev) if isinstance(v := getattr(batch, f.name), torch.Tensor)
                      else v) for f in dataclasses.fields(batch)}
    return dataclasses.replace(batch, **moved)
