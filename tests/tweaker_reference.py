"""Test oracle: eq. (loss) of the paper, literally, one pair at a time (Python loops).

A second, independent definition of the ranking loss that ``rt.deep.tweaker.ranking_loss``
computes with matrices; the tests compare the two. Not for production use.
"""

from __future__ import annotations

import torch
from torch import Tensor


def naive_ranking_loss(
    r_tilde: Tensor,
    reward: Tensor,
    mask: Tensor,
    gamma: float,
    pairs: Tensor,
) -> Tensor:
    """Readable per-pair reference of :func:`rt.deep.tweaker.ranking_loss` (test oracle).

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
