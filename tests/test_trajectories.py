"""Trajectories, occupancy features and ranked pairs (rt.tabular.trajectories)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt.tabular.mdp import MDP
from rt.tabular.solve import evaluate, policy_value
from rt.tabular.trajectories import (
    Trajectories,
    discounted_utility,
    enumerate_trajectories,
    make_pairs,
    occupancy_features,
    pair_differences,
    sample_trajectories,
    valid_starts,
)
from rt.tabular.worlds import chain_mdp, puddle_world
from tests.strategies import gammas, mdps


def _random_policy(mdp: MDP, seed: int) -> np.ndarray:
    w = np.random.default_rng(seed).random((mdp.T, mdp.S, mdp.A)) + 0.05
    return w / w.sum(axis=2, keepdims=True)


@given(mdp=mdps(max_S=3, max_A=2, max_T=3), gamma=gammas, seed=st.integers(0, 2**16))
def test_features_times_reward_equal_direct_discounted_sum(mdp, gamma, seed):
    rng = np.random.default_rng(seed)
    traj = sample_trajectories(mdp, _random_policy(mdp, seed), 7, rng)
    n = rng.integers(0, mdp.T + 1, size=traj.K)
    for r in (rng.normal(size=mdp.S), rng.normal(size=(mdp.T + 1, mdp.S))):
        phi = occupancy_features(traj, gamma, n, time_dependent=r.ndim == 2)
        lhs = phi.reshape(traj.K, -1) @ r.ravel()
        # direct: sum_{t>=n} gamma^(t-n) r~(s_t[, t]) written out as a double loop
        direct = np.zeros(traj.K)
        for k in range(traj.K):
            for t in range(n[k], mdp.T + 1):
                s = traj.states[k, t]
                direct[k] += gamma ** (t - n[k]) * (r[s] if r.ndim == 1 else r[t, s])
        np.testing.assert_allclose(lhs, direct, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(discounted_utility(traj, r, gamma, n), direct, atol=1e-12)


@given(mdp=mdps(max_S=3, max_A=2, max_T=3), gamma=gammas, seed=st.integers(0, 2**16))
def test_enumeration_matches_policy_evaluation(mdp, gamma, seed):
    pi = _random_policy(mdp, seed)
    traj = enumerate_trajectories(mdp, pi)
    p = traj.probabilities
    assert p.sum() == pytest.approx(1.0, abs=1e-12)
    # total reward: expectation over the enumeration equals exact policy evaluation
    assert p @ traj.returns()[:, 0] == pytest.approx(policy_value(mdp, pi, 1.0), abs=1e-9)
    # discounted r~-utility of a time-dependent r~ from t = 0 equals its policy value
    r_tilde = np.random.default_rng(seed).normal(size=(mdp.T + 1, mdp.S))
    sur = mdp.with_reward(r_tilde, reward_kind="time_state")
    phi = occupancy_features(traj, gamma, 0, time_dependent=True).reshape(traj.K, -1)
    assert p @ (phi @ r_tilde.ravel()) == pytest.approx(policy_value(sur, pi, gamma), abs=1e-9)


def test_sampling_is_seeded_and_unbiased():
    mdp = puddle_world(slip=0.2)
    pi = np.full((mdp.T, mdp.S, mdp.A), 0.25)
    a = sample_trajectories(mdp, pi, 4000, np.random.default_rng(3))
    b = sample_trajectories(mdp, pi, 4000, np.random.default_rng(3))
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.actions, b.actions)
    G = a.returns()[:, 0]
    truth = policy_value(mdp, pi, 1.0)
    assert abs(G.mean() - truth) < 4 * G.std() / np.sqrt(len(G))
    # value from step n of each trajectory: E[R(tau^n) | s_n] = V[n, s_n]
    V = evaluate(mdp, pi, 1.0)
    n = 5
    err = a.returns()[:, n] - V[n, a.states[:, n]]
    assert abs(err.mean()) < 4 * err.std() / np.sqrt(len(err))


def test_episode_lengths_end_at_terminal_states():
    mdp = chain_mdp(4, 6)
    traj = sample_trajectories(mdp, np.zeros((6, 4), dtype=np.int64), 3, np.random.default_rng(0))
    # always forward: S_1 -> S_4 in 3 steps, then absorbed; rewards -1 per step outside S_N
    np.testing.assert_array_equal(traj.lengths, [3, 3, 3])
    np.testing.assert_array_equal(traj.states[0], [0, 1, 2, 3, 3, 3, 3])
    assert traj.returns()[0, 0] == -3.0
    k, n = valid_starts(traj)
    assert set(n.tolist()) == {0, 1, 2}


@given(
    mdp=mdps(max_S=3, max_A=2, max_T=3, time_dependent=True, integer_rewards=True),
    gamma=st.floats(0.05, 1.0),
)
@settings(max_examples=40)
def test_theorem2_reward_ranks_every_same_start_pair(mdp, gamma):
    # a state (time-dependent) reward: R[t, s, a] = r_t(s); Theorem 2: r~(s, t) = r_t(s)/gamma^t
    r = mdp.R[:, :, 0]
    m = MDP.create(mdp.P, r, mdp.T, mdp.mu, r_terminal=mdp.R_T, reward_kind="time_state")
    traj = enumerate_trajectories(m)
    pairs = make_pairs(traj)
    if len(pairs) == 0:
        return
    r_full = np.concatenate([r, m.R_T[None]], axis=0)
    r_tilde = r_full / gamma ** np.arange(m.T + 1)[:, None]
    D = pair_differences(traj, pairs, gamma, time_dependent=True)
    gaps = D @ r_tilde.ravel()
    # phi(tau^n)^T r~ = gamma^-n R(tau^n): the gap is gamma^-n (R_i - R_j) > 0
    expected = (pairs.R_i - pairs.R_j) * gamma ** -pairs.n.astype(float)
    np.testing.assert_allclose(gaps, expected, rtol=1e-9, atol=1e-9)
    assert (gaps > 0).all()


@given(mdp=mdps(max_S=3, max_A=2, max_T=3, integer_rewards=True), seed=st.integers(0, 99))
@settings(max_examples=30)
def test_pairs_are_ranked_and_grouped(mdp, seed):
    traj = sample_trajectories(mdp, _random_policy(mdp, seed), 8, np.random.default_rng(seed))
    G = traj.returns()
    for pairing in ("all", "best"):
        p = make_pairs(traj, pairing=pairing)
        assert (p.n == p.m).all()
        np.testing.assert_array_equal(traj.states[p.i, p.n], traj.states[p.j, p.m])
        assert (p.R_i > p.R_j).all() and not p.tie.any()
        np.testing.assert_array_equal(p.R_i, G[p.i, p.n])
    # brute-force count of the "all" pairs
    k, n = valid_starts(traj)
    count = sum(
        1
        for a in range(len(k))
        for b in range(a + 1, len(k))
        if n[a] == n[b]
        and traj.states[k[a], n[a]] == traj.states[k[b], n[b]]
        and abs(G[k[a], n[a]] - G[k[b], n[b]]) > 1e-9
    )
    assert len(make_pairs(traj, pairing="all")) == count
    allp = make_pairs(traj, offsets="all", ties="keep")
    assert len(allp) == len(k) * (len(k) - 1) // 2


def test_from_paths_and_validation():
    traj = Trajectories.from_paths([[0, 1, 2], [0, 4]], 5, np.array([0, 0, 2, -1, 1.0]))
    np.testing.assert_array_equal(traj.states[1], [0, 4, -1])
    np.testing.assert_array_equal(traj.returns()[:, 0], [2.0, 1.0])
    np.testing.assert_array_equal(traj.lengths, [2, 1])
    with pytest.raises(ValueError, match="paths\\[1\\] has 1 state"):
        Trajectories.from_paths([[0, 1], [0]], 5, np.zeros(5))
    with pytest.raises(ValueError, match="state_reward has shape"):
        Trajectories.from_paths([[0, 1]], 5, np.zeros(4))
    mdp = chain_mdp(3, 2)
    with pytest.raises(ValueError, match="n_trajectories = 0"):
        sample_trajectories(mdp, np.zeros((2, 3), dtype=np.int64), 0, np.random.default_rng())
    with pytest.raises(ValueError, match="rng = 1"):
        sample_trajectories(mdp, np.zeros((2, 3), dtype=np.int64), 1, 1)
    with pytest.raises(ValueError, match="offsets = 'some'"):
        make_pairs(traj, offsets="some")
    with pytest.raises(ValueError, match="max_trajectories = 3"):
        enumerate_trajectories(chain_mdp(5, 4), max_trajectories=3)


def test_all_offset_pairs_are_drawn_when_too_many_to_list():
    """offsets='all', pairing='all', max_pairs small: index pairs are drawn (distinct, never a
    sub-trajectory with itself), oriented R_i >= R_j, ties dropped, at most max_pairs."""
    from rt.tabular.worlds import puddle_world

    mdp = puddle_world()
    rng = np.random.default_rng(0)
    traj = sample_trajectories(mdp, np.full((mdp.T, mdp.S, mdp.A), 0.25), 60, rng)
    p = make_pairs(traj, offsets="all", pairing="all", max_pairs=200, rng=rng)
    assert 0 < len(p) <= 200
    assert np.all(p.R_i > p.R_j) and not p.tie.any()
    assert np.all((p.i != p.j) | (p.n != p.m))
    G = traj.returns()
    np.testing.assert_array_equal(p.R_i, G[p.i, p.n])
    np.testing.assert_array_equal(p.R_j, G[p.j, p.m])
    assert (p.n != p.m).any()  # different start times are compared
    keys = set(zip(p.i, p.n, p.j, p.m, strict=True))
    assert len(keys) == len(p)
    with pytest.raises(ValueError, match="needs rng"):
        make_pairs(traj, offsets="all", pairing="all", max_pairs=200)
