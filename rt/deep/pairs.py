"""Which ranking pairs the tweaker's loss compares (paper, Sec. 4, eq. (loss); ``tweak_pairing``).

A pair joins two sub-trajectories ``tau_i^n`` and ``tau_j^m`` (segment ``i`` from offset
``n`` to its end). :func:`draw_pairs` draws them from a mask of real steps;
:class:`PairSampler` is one pairing, resolved once from its name when a run (or an SB3
model) starts, and draws the pairs of every update from a batch of segments:

* ``"paper"``: any ``(i, n)`` against any ``(j, m)``, as eq. (loss);
* ``"equal-length"``: only suffixes of equal length (``length_i - n``), so a constant r~
  cannot rank them (its U grows with the length);
* ``"same-time"``: only suffixes that start at the same time step of the episode: equal
  remaining-time feature (the states' last component) at the start state ``s_n``. With
  ``tweak_time_labels="relabel"`` that feature is ``(length_i - n) / T``, so this equals
  equal-length; with ``"true"`` it is the stored ``(T - t) / T`` (lengths may then differ
  where a segment ended early, by a termination or the newest data);
* ``"start"``: whole segments only (offset 0), as the authors' code (TD3.py, ``train``: the
  offsets loop ``for i in [0]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from rt.deep.buffer import Segments
from rt.deep.config import PAIRINGS

__all__ = ["PAPER", "PairSampler", "draw_pairs"]


def draw_pairs(mask: Tensor, n_pairs: int, generator: torch.Generator, *,
               key: Tensor | None = None, start_only: bool = False) -> Tensor:
    """Draw ``n_pairs`` pairs ``((i, n), (j, m))`` of sub-trajectories.

    Paper pairing (``key=None``, ``start_only=False``): each end is drawn independently and
    uniformly among all valid (segment, offset) combinations ``{(i, n): mask[i, n]}`` (every
    offset, not only 0), with replacement.  A pair may join two suffixes of the same
    segment; a pair of identical ends is a tie.

    ``start_only``: only offset 0 (whole segments).

    ``key`` (N, L): restricted pairing.  The first end is drawn uniformly among all valid
    ends, the second uniformly among the valid ends with the same ``key`` value (exact
    equality; possibly the first end itself, a tie).  Every sub-trajectory is thus the first
    end equally often, as in the paper pairing.

    Parameters
    ----------
    mask : (N, L) bool.
    n_pairs : number of pairs, >= 1.
    generator : CPU ``torch.Generator`` (the draws are made on the CPU).
    key : optional (N, L) values; pairs join ends of equal key only.
    start_only : draw offsets 0 only.

    Returns
    -------
    pairs : (n_pairs, 4) int64 on ``mask.device``, columns ``(i, n, j, m)``.
    """
    if n_pairs < 1:
        raise ValueError(f"n_pairs must be >= 1, got {n_pairs}")
    valid = mask.detach().reshape(-1).cpu().nonzero().squeeze(1)  # flat indices (M,)
    L = mask.shape[1]
    if start_only:
        valid = valid[valid % L == 0]
    if valid.numel() == 0:
        raise ValueError("mask has no real steps: cannot draw ranking pairs")
    if key is None:
        k = torch.randint(valid.numel(), (2, n_pairs), generator=generator)
        flat = valid[k]  # (2, n_pairs)
    else:
        if key.shape != mask.shape:
            raise ValueError(f"key has shape {tuple(key.shape)}, expected {tuple(mask.shape)}")
        kv = key.detach().reshape(-1).cpu()[valid]
        order = torch.argsort(kv, stable=True)
        _, counts = torch.unique_consecutive(kv[order], return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        group = torch.repeat_interleave(torch.arange(counts.numel()), counts)  # per sorted
        first = torch.randint(valid.numel(), (n_pairs,), generator=generator)
        g = group[first]
        u = torch.rand(n_pairs, generator=generator, dtype=torch.float64)
        second = starts[g] + torch.minimum((u * counts[g]).long(), counts[g] - 1)
        flat = torch.stack([valid[order[first]], valid[order[second]]])
    pairs = torch.stack([flat[0] // L, flat[0] % L, flat[1] // L, flat[1] % L], dim=1)
    return pairs.to(mask.device)


@dataclass(frozen=True)
class PairSampler:
    """One pairing (``tweak_pairing``, see the module docstring), resolved once.

    ``PairSampler("paper")`` draws the pairs of eq. (loss); the others restrict them
    (:func:`draw_pairs`'s ``key`` / ``start_only``). An unknown name raises ``ValueError``
    naming ``tweak_pairing`` and the choices.
    """

    pairing: str = "paper"

    def __post_init__(self) -> None:
        if self.pairing not in PAIRINGS:
            raise ValueError(f"tweak_pairing={self.pairing!r}, expected one of {PAIRINGS}")

    @property
    def is_paper(self) -> bool:
        return self.pairing == "paper"

    @property
    def needs_time(self) -> bool:
        """Whether the pairs depend on the remaining-time feature (``"same-time"``)."""
        return self.pairing == "same-time"

    def __call__(self, mask: Tensor, n_pairs: int, generator: torch.Generator, *,
                 time: Tensor | None = None) -> Tensor:
        """(n_pairs, 4) pairs ``(i, n, j, m)`` on ``mask`` (N, L); ``time`` (N, L), the
        states' remaining-time feature, is needed by ``"same-time"`` only."""
        if self.pairing == "start":
            return draw_pairs(mask, n_pairs, generator, start_only=True)
        if self.pairing == "equal-length":
            lengths = mask.sum(dim=1)
            key = lengths[:, None] - torch.arange(mask.shape[1], device=mask.device)
            return draw_pairs(mask, n_pairs, generator, key=key)
        if self.pairing == "same-time":
            if time is None:
                raise ValueError("tweak_pairing='same-time' needs the remaining-time feature "
                                 "of the states (time=...)")
            return draw_pairs(mask, n_pairs, generator, key=time)
        return draw_pairs(mask, n_pairs, generator)

    def draw(self, segments: Segments, n_pairs: int, generator: torch.Generator) -> Tensor:
        """The pairs of an update on ``segments`` (the remaining time read from the last
        observation component where the pairing needs it)."""
        time = segments.obs[..., -1] if self.needs_time else None
        return self(segments.mask, n_pairs, generator, time=time)


#: The paper's pairing, the default of every function that draws pairs.
PAPER = PairSampler("paper")
