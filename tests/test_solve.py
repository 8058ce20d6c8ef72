"""Backward induction and policy evaluation against brute-force oracles written here."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rt.tabular.mdp import MDP
from rt.tabular.solve import (
    backward_induction,
    evaluate,
    policy_value,
    total_reward_of_gamma_optimal,
    total_reward_range_of_gamma_optimal,
)
from tests.strategies import gammas, mdps


# ----------------------------------------------------------------------------- oracles
def all_policies(mdp: MDP) -> np.ndarray:
    """Every deterministic non-stationary policy: (A^(T S), T, S)."""
    T, S, A = mdp.T, mdp.S, mdp.A
    return np.array(list(itertools.product(range(A), repeat=T * S))).reshape(-1, T, S)


def brute_values(mdp: MDP, pols: np.ndarray, gamma: float) -> np.ndarray:
    """W[n, t0, s]: value of policy n started in s at time t0, by *forward* propagation.

    W[n, t0, s] = sum_{k=t0}^{T-1} gamma^(k-t0) E[R_k] + gamma^(T-t0) E[R_T], with the state
    distribution pushed forward from the point mass at s; 0^0 = 1.
    """
    P, T, S = mdp.dense_P(), mdp.T, mdp.S
    N = pols.shape[0]
    s_idx = np.arange(S)
    P_pi = P[s_idx[None, None, :], pols]  # (N, T, S, S'): row s under pols[n, t, s]
    R_pi = mdp.R[np.arange(T)[None, :, None], s_idx[None, None, :], pols]  # (N, T, S)
    W = np.zeros((N, T + 1, S))
    W[:, T] = mdp.R_T
    for t0 in range(T):
        d = np.broadcast_to(np.eye(S), (N, S, S)).copy()  # d[n, start, state]
        total = np.zeros((N, S))
        for k in range(t0, T):
            w = 1.0 if k == t0 else gamma ** (k - t0)
            total += w * np.einsum("nix,nx->ni", d, R_pi[:, k])
            d = np.einsum("nix,nxy->niy", d, P_pi[:, k])
        total += gamma ** (T - t0) * (d @ mdp.R_T)
        W[:, t0] = total
    return W


def trajectory_values(mdp: MDP, pi: np.ndarray, gamma: float) -> np.ndarray:
    """V[0, s] of a stochastic policy pi (T, S, A) by summing over every trajectory."""
    P, T, S, A = mdp.dense_P(), mdp.T, mdp.S, mdp.A
    out = np.zeros(S)
    for s0 in range(S):
        for acts in itertools.product(range(A), repeat=T):
            for states in itertools.product(range(S), repeat=T):
                path = (s0, *states)
                prob, ret = 1.0, 0.0
                for t in range(T):
                    s, a, s2 = path[t], acts[t], path[t + 1]
                    prob *= pi[t, s, a] * P[s, a, s2]
                    if prob == 0.0:
                        break
                    ret += gamma**t * mdp.R[t, s, a]
                else:
                    ret += gamma**T * mdp.R_T[path[T]]
                    out[s0] += prob * ret
    return out


def assert_close(a, b, scale=1.0):
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * max(1.0, scale))


# ----------------------------------------------------------------------------- theorems
@given(mdp=mdps(max_S=3, max_A=2, max_T=3), gamma=gammas)
def test_backward_induction_equals_enumeration_of_all_policies(mdp, gamma):
    pols = all_policies(mdp)
    for g in (0.0, 1.0, gamma):
        sol = backward_induction(mdp, g)
        W = brute_values(mdp, pols, g)  # (N, T+1, S)
        scale = float(np.abs(W).max())
        assert_close(sol.V, W.max(axis=0), scale)  # every t, every state
        assert_close(sol.value(mdp), (W[:, 0] @ mdp.mu).max(), scale)  # mu-value
        # Q[t, s, a] = best value over policies that play a at (t, s)
        for a in range(mdp.A):
            plays_a = pols == a  # (N, T, S)
            best = np.where(plays_a, W[:, :-1], -np.inf).max(axis=0)
            assert_close(sol.Q[..., a], best, scale)
        # the greedy policy attains V from every (t, s)
        assert_close(evaluate(mdp, sol.policy, g), sol.V, scale)


@st.composite
def mdp_and_stochastic_policy(draw):
    mdp = draw(mdps(max_S=3, max_A=2, max_T=3))
    weights = st.sampled_from([0.0, 1.0, 2.0, 5.0])
    w = draw(arrays(np.float64, (mdp.T, mdp.S, mdp.A), elements=weights))
    w[..., 0] += w.sum(axis=2) == 0
    return mdp, w / w.sum(axis=2, keepdims=True)


@settings(max_examples=30)
@given(case=mdp_and_stochastic_policy(), gamma=gammas)
def test_evaluate_stochastic_policy_equals_trajectory_sum(case, gamma):
    mdp, pi = case
    for g in (0.0, 1.0, gamma):
        V = evaluate(mdp, pi, g)
        scale = float(np.abs(mdp.R).max() + np.abs(mdp.R_T).max()) * (mdp.T + 1)
        assert_close(V[0], trajectory_values(mdp, pi, g), scale)
        assert_close(policy_value(mdp, pi, g), mdp.mu @ V[0], scale)


@given(mdp=mdps(max_S=3, max_A=2, max_T=3, integer_rewards=True),
       gamma=st.sampled_from([0.0, 0.125, 0.25, 0.5, 0.75, 1.0]))
def test_total_reward_of_gamma_optimal_against_enumeration(mdp, gamma):
    # Exact gamma-optimal set: policies optimal from every (t, s). Integer rewards and dyadic
    # gammas keep genuine ties at float round-off and real gaps >= ~1e-3.
    pols = all_policies(mdp)
    W = brute_values(mdp, pols, gamma)
    opt = np.all(W >= W.max(axis=0) - 1e-9, axis=(1, 2))
    totals = brute_values(mdp, pols[opt], 1.0)[:, 0] @ mdp.mu
    lo, hi = total_reward_range_of_gamma_optimal(mdp, gamma)
    assert lo == pytest.approx(totals.min(), abs=1e-9)
    assert hi == pytest.approx(totals.max(), abs=1e-9)
    v = total_reward_of_gamma_optimal(mdp, gamma)
    assert np.any(np.abs(totals - v) <= 1e-9)
    # the greedy policy is one of the gamma-optimal ones
    greedy = backward_induction(mdp, gamma).policy
    assert np.any(np.all(pols[opt] == greedy, axis=(1, 2)))


def to_sparse(mdp: MDP) -> MDP:
    P = sp.csr_array(mdp.dense_P().reshape(mdp.S * mdp.A, mdp.S))
    return MDP.create(P, mdp.R, mdp.T, mdp.mu, r_terminal=mdp.R_T,
                      reward_kind="time_state_action", n_actions=mdp.A,
                      terminal=mdp.terminal)


@given(mdp=mdps(max_S=4, max_A=3, max_T=4), gamma=gammas)
def test_sparse_P_gives_the_same_values(mdp, gamma):
    smdp = to_sparse(mdp)
    assert smdp.is_sparse and not mdp.is_sparse
    a, b = backward_induction(mdp, gamma), backward_induction(smdp, gamma)
    assert_close(a.V, b.V, float(np.abs(a.V).max()))
    assert_close(a.Q, b.Q, float(np.abs(a.Q).max()))
    pol = np.zeros((mdp.T, mdp.S), dtype=np.int64)
    assert_close(evaluate(mdp, pol, gamma), evaluate(smdp, pol, gamma), float(np.abs(a.V).max()))


@settings(max_examples=30)
@given(mdp=mdps(max_S=4, max_A=3, max_T=4, time_dependent=False),
       gamma=st.one_of(st.sampled_from([1.0, 0.5]), st.floats(1e-3, 1.0)))
def test_from_pymdptoolbox_agrees_with_finite_horizon(mdp, gamma):
    mdptoolbox = pytest.importorskip("mdptoolbox.mdp")
    P_tb = np.transpose(mdp.dense_P(), (1, 0, 2)).copy()  # (A, S, S)
    R_tb = np.array(mdp.R[0])  # (S, A), time-independent
    fh = mdptoolbox.FiniteHorizon(P_tb, R_tb, gamma, mdp.T)  # refuses gamma = 0
    fh.run()
    ours = backward_induction(MDP.from_pymdptoolbox(P_tb, R_tb, mdp.T, mdp.mu), gamma)
    # pymdptoolbox: V (S, N + 1), V[:, n] = value with N - n stages to go, V[:, N] = 0
    assert fh.V.shape == (mdp.S, mdp.T + 1)
    assert_close(ours.V, fh.V.T, float(np.abs(fh.V).max()))


def test_from_pymdptoolbox_state_reward_layout():
    pytest.importorskip("mdptoolbox")
    from mdptoolbox import example
    from mdptoolbox import mdp as tb

    P, R = example.forest()  # P (A, S, S), R (S, A)
    for layout in (R, R[:, 0]):
        fh = tb.FiniteHorizon(P, layout, 0.9, 3)
        fh.run()
        ours = backward_induction(MDP.from_pymdptoolbox(P, layout, 3), 0.9)
        assert_close(ours.V, fh.V.T, 10.0)


# ----------------------------------------------------------------------------- large sparse
def ring_mdp(S: int, T: int, K: int) -> MDP:
    """Banded ring: action a moves by a - 1 (w.p. 0.8), stays (0.1) or moves by +1 (0.1);
    reward depends on s mod K, so the ring projects exactly onto a ring of K states."""
    A = 4
    s = np.arange(S)
    rows, cols, vals = [], [], []
    for a in range(A):
        for step, p in ((a - 1, 0.8), (0, 0.1), (1, 0.1)):
            rows.append(s * A + a)
            cols.append((s + step) % S)
            vals.append(np.full(S, p))
    P = sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                     shape=(S * A, S))
    base = np.sin(np.arange(K) * 1.3)[:, None] + 0.1 * np.arange(A)[None] - 0.05 * np.arange(A) ** 2
    r = base[s % K]
    return MDP.create(P, r, T, n_actions=A,
                      r_terminal=np.cos(s % K), reward_kind="state_action")


def test_large_sparse_ring_matches_small_copy():
    K, T = 10, 100
    big = ring_mdp(100_000, T, K)
    small = ring_mdp(K, T, K)
    small_dense = MDP.create(small.dense_P(), small.R, T, r_terminal=small.R_T,
                             reward_kind="time_state_action")
    gamma = 0.95
    vb = backward_induction(big, gamma).V
    vs = backward_induction(small_dense, gamma).V
    assert vb.shape == (T + 1, 100_000)
    idx = np.r_[0:50, 49_990:50_010, 99_950:100_000]
    np.testing.assert_allclose(vb[:, idx], vs[:, idx % K], rtol=0, atol=1e-9)
    assert np.ptp(vb[0]) > 0.1  # values depend on the state: a real check


def test_total_reward_of_a_surrogates_gamma_optimal_policy_uses_the_true_reward():
    from rt.tabular.surrogate import kappa_pi_surrogate
    from rt.tabular.worlds import four_state_mdp, puddle_world

    m = four_state_mdp()
    sur = kappa_pi_surrogate(m, 0.2)
    assert total_reward_of_gamma_optimal(m, 0.2) == 1.0
    assert total_reward_of_gamma_optimal(m, 0.2, surrogate=sur) == 2.0
    p = puddle_world()
    assert total_reward_of_gamma_optimal(p, 0.5, kappa_pi_surrogate(p, 0.5, form="state")) == -6.5
    with pytest.raises(ValueError, match="surrogate"):
        total_reward_of_gamma_optimal(m, 0.2, surrogate=p)
