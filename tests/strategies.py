"""Hypothesis strategies for small random finite-horizon MDPs (shared by the test modules)."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rt.tabular.mdp import MDP


@st.composite
def transition_kernels(draw, S: int, A: int, deterministic: bool | None = None) -> np.ndarray:
    """P: (S, A, S), rows on the simplex; sparse-ish or deterministic when asked."""
    det = draw(st.booleans()) if deterministic is None else deterministic
    if det:
        nxt = draw(arrays(np.int64, (S, A), elements=st.integers(0, S - 1)))
        P = np.zeros((S, A, S))
        np.put_along_axis(P, nxt[..., None], 1.0, axis=2)
        return P
    weights = st.sampled_from([0.0, 0.25, 0.5, 1.0, 2.0, 3.0])
    w = draw(arrays(np.float64, (S, A, S), elements=weights))
    w[..., 0] += (w.sum(axis=2) == 0)  # no empty row
    return w / w.sum(axis=2, keepdims=True)


@st.composite
def mdps(
    draw,
    max_S: int = 3,
    max_A: int = 2,
    max_T: int = 3,
    time_dependent: bool | None = None,
    deterministic: bool | None = None,
    integer_rewards: bool = False,
) -> MDP:
    """Small random MDPs with state-action (optionally time-dependent) rewards."""
    S = draw(st.integers(1, max_S))
    A = draw(st.integers(1, max_A))
    T = draw(st.integers(1, max_T))
    P = draw(transition_kernels(S, A, deterministic))
    elems = (
        st.integers(-3, 3).map(float)
        if integer_rewards
        else st.floats(-2, 2, allow_nan=False, allow_infinity=False).map(lambda x: round(x, 3))
    )
    td = draw(st.booleans()) if time_dependent is None else time_dependent
    shape = (T, S, A) if td else (S, A)
    r = draw(arrays(np.float64, shape, elements=elems))
    r_T = draw(arrays(np.float64, (S,), elements=elems))
    mu = draw(arrays(np.float64, (S,), elements=st.sampled_from([0.0, 1.0, 2.0])))
    if mu.sum() == 0:
        mu[0] = 1.0
    return MDP.create(P, r, T, mu / mu.sum(), r_terminal=r_T,
                      reward_kind="time_state_action" if td else "state_action")


gammas = st.one_of(st.sampled_from([0.0, 1.0, 0.5]), st.floats(0.0, 1.0, allow_nan=False))
