"""Every malformed input raises ValueError naming the offending field (never another error)."""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from rt.tabular.mdp import MDP
from rt.tabular.solve import (
    backward_induction,
    evaluate,
    policy_value,
    total_reward_of_gamma_optimal,
    total_reward_range_of_gamma_optimal,
)

BAD_NUMBERS = st.sampled_from([np.nan, np.inf, -np.inf])


@st.composite
def valid_inputs(draw) -> dict:
    """Keyword arguments of a valid MDP.create call (dense P, state-action reward)."""
    S, A, T = draw(st.integers(1, 3)), draw(st.integers(1, 3)), draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    P = rng.dirichlet(np.ones(S), size=(S, A))
    return dict(P=P, r=rng.normal(size=(S, A)), T=T, mu=np.full(S, 1.0 / S),
                reward_kind="state_action")


Case = tuple[str, Callable[[], object]]  # (field named in the message, call that must raise)


KINDS = [
        "P_shape", "P_nonsquare", "P_negative", "P_nan", "P_sum", "P_sparse_shape",
        "P_sparse_negative", "P_sparse_nan", "P_sparse_sum", "n_actions_missing",
        "n_actions_mismatch", "r_shape", "r_nan", "r_terminal_nan", "r_terminal_shape",
        "reward_kind", "T_small", "T_float", "T_bool", "T_str", "mu_shape", "mu_negative",
        "mu_sum", "mu_nan", "terminal_dtype", "terminal_shape", "terminal_not_absorbing",
        "gamma", "policy_range", "policy_shape", "policy_float_indices", "policy_negative",
        "policy_nan", "policy_inf", "policy_sum",
]


@st.composite
def malformed(draw, kind: str) -> Case:
    kw = draw(valid_inputs())
    P, S, A, T = kw["P"], kw["P"].shape[0], kw["P"].shape[1], kw["T"]
    s, a = draw(st.integers(0, S - 1)), draw(st.integers(0, A - 1))

    def create(**over):
        return lambda: MDP.create(**{**kw, **over})

    if kind == "P_shape":
        bad = draw(st.sampled_from([P[0], P[..., None], P.reshape(-1)]))
        return "P", create(P=bad)
    if kind == "P_nonsquare":
        return "P", create(P=np.concatenate([P, P[:, :, :1]], axis=2))
    if kind == "P_negative":
        Q = P.copy()
        Q[s, a, 0] -= 1.5
        return "P", create(P=Q)
    if kind == "P_nan":
        Q = P.copy()
        Q[s, a, 0] = draw(BAD_NUMBERS)
        return "P", create(P=Q)
    if kind == "P_sum":
        return "P", create(P=P * draw(st.sampled_from([0.7, 1.1, 0.0])))
    flat = P.reshape(S * A, S)
    if kind == "P_sparse_shape":
        return "P", create(P=sp.csr_array(flat[:-1] if S * A > 1 else flat.T[:, :0]),
                           n_actions=A)
    if kind in ("P_sparse_negative", "P_sparse_nan", "P_sparse_sum"):
        Q = flat.copy()
        Q[s * A + a, 0] = {"P_sparse_negative": -1.0, "P_sparse_nan": np.nan,
                           "P_sparse_sum": Q[s * A + a, 0] + 0.5}[kind]
        return "P", create(P=sp.csr_array(Q), n_actions=A)
    if kind == "n_actions_missing":
        return "n_actions", create(P=sp.csr_array(flat))
    if kind == "n_actions_mismatch":
        return "n_actions", create(n_actions=A + 1)
    if kind == "r_shape":
        return "r", create(r=np.zeros((S + 1, A + 2)))
    if kind == "r_nan":
        r = kw["r"].copy()
        r[s, a] = draw(BAD_NUMBERS)
        return "r", create(r=r)
    if kind == "r_terminal_nan":
        rt = np.zeros(S)
        rt[s] = draw(BAD_NUMBERS)
        return "r_terminal", create(r_terminal=rt)
    if kind == "r_terminal_shape":
        return "r_terminal", create(r_terminal=np.zeros(S + 1))
    if kind == "reward_kind":
        return "reward_kind", create(reward_kind="per_state")
    if kind == "T_small":
        return "T", create(T=draw(st.integers(-3, 0)))
    if kind == "T_float":
        return "T", create(T=draw(st.sampled_from([2.5, 1.0, np.float64(2.0)])))
    if kind == "T_bool":
        return "T", create(T=True)
    if kind == "T_str":
        return "T", create(T="3")
    if kind == "mu_shape":
        return "mu", create(mu=np.full(S + 1, 1.0 / (S + 1)))
    if kind == "mu_negative":
        mu = np.zeros(S)
        mu[(s + 1) % S] = 2.0
        mu[s] -= 1.0 if S > 1 else 3.0  # sums to 1 when S > 1
        return "mu", create(mu=mu)
    if kind == "mu_sum":
        return "mu", create(mu=np.full(S, draw(st.sampled_from([0.0, 0.5, 2.0])) / S))
    if kind == "mu_nan":
        mu = kw["mu"].copy()
        mu[s] = draw(BAD_NUMBERS)
        return "mu", create(mu=mu)
    if kind == "terminal_dtype":
        return "terminal", create(terminal=np.zeros(S, dtype=int))
    if kind == "terminal_shape":
        return "terminal", create(terminal=np.zeros(S + 1, dtype=bool))
    if kind == "terminal_not_absorbing":
        if S == 1:  # a one-state kernel is always absorbing: use two states
            kw = dict(kw, P=np.full((2, A, 2), 0.5), r=np.zeros((2, A)), mu=np.full(2, 0.5))
            P, S, s = kw["P"], 2, 0
        Q = P.copy()
        Q[s, a] = np.eye(S)[(s + 1) % S]  # action a leaves the "terminal" state
        return "terminal", create(P=Q, terminal=np.eye(S, dtype=bool)[s])

    mdp = MDP.create(**kw)
    if kind == "gamma":
        g = draw(st.sampled_from([-0.1, 1.5, np.nan, np.inf, -np.inf, None, "0.5x", 1 + 1e-9]))
        fn = draw(st.sampled_from([
            lambda g: backward_induction(mdp, g),
            lambda g: evaluate(mdp, np.zeros((T, S), dtype=int), g),
            lambda g: policy_value(mdp, np.zeros((T, S), dtype=int), g),
            lambda g: total_reward_of_gamma_optimal(mdp, g),
            lambda g: total_reward_range_of_gamma_optimal(mdp, g),
        ]))
        return "gamma", lambda: fn(g)
    pol_int = np.zeros((T, S), dtype=np.int64)
    pol_prob = np.full((T, S, A), 1.0 / A)
    t = draw(st.integers(0, T - 1))
    if kind == "policy_range":
        pol_int[t, s] = draw(st.sampled_from([A, -1, A + 5]))
        bad = pol_int
    elif kind == "policy_shape":
        bad = draw(st.sampled_from([np.zeros((T + 1, S), int), np.zeros((T, S, A + 1)),
                                    np.zeros((S + 1,), int), np.zeros(())]))
    elif kind == "policy_float_indices":
        bad = pol_int.astype(float)
    elif kind == "policy_negative":
        pol_prob[t, s, a] = -0.5
        bad = pol_prob
    elif kind == "policy_nan":
        pol_prob[t, s, a] = np.nan
        bad = pol_prob
    elif kind == "policy_inf":
        pol_prob[t, s, a] = np.inf
        bad = pol_prob
    else:  # policy_sum
        bad = pol_prob * 0.5
    return "policy", lambda: evaluate(mdp, bad, 0.5)


def names(field: str) -> re.Pattern:
    return re.compile(rf"(?<![A-Za-z_]){re.escape(field)}(?![A-Za-z_])")


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=12)
@given(data=st.data())
def test_malformed_input_raises_value_error_naming_the_field(kind, data):
    field, call = data.draw(malformed(kind))
    with pytest.raises(ValueError) as info:
        call()
    msg = str(info.value)
    assert names(field).search(msg), f"{field!r} not named in: {msg}"
    if field == "r":
        assert msg.startswith("r"), msg


def test_messages_give_index_and_value():
    P = np.zeros((2, 1, 2))
    P[:, :, 0] = 1.0
    P[1, 0] = [0.5, 0.2]
    with pytest.raises(ValueError, match=r"P\[s=1, a=0\] sums to 0\.7, expected 1"):
        MDP.create(P, np.zeros(2), 2)
    P[1, 0] = [1.0, 0.0]
    mdp = MDP.create(P, np.zeros(2), 2)
    with pytest.raises(ValueError, match=r"policy\[t=1, s=0, a=0\] = inf, expected a finite"):
        evaluate(mdp, np.array([[[1.0]] * 2, [[np.inf], [1.0]]]), 1.0)
    with pytest.raises(ValueError, match=r"gamma = nan"):
        backward_induction(mdp, float("nan"))
    with pytest.raises(ValueError, match=r"^r\[1, 0\] is nan, expected a finite number"):
        MDP.create(P, np.array([[0.0], [np.nan]]), 2)
