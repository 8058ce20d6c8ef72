"""Theorem 1 (kappa-PI), Theorem 2 (r / gamma^t) and the scaling Lemma on random MDPs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from rt.tabular.mdp import MDP
from rt.tabular.solve import TIE_RTOL, backward_induction, evaluate
from rt.tabular.surrogate import (
    inverse_discount_reward,
    inverse_discount_surrogate,
    kappa_pi_reward,
    kappa_pi_surrogate,
    scale_reward,
)
from tests.strategies import mdps

# gamma in [0, 1] with the edge cases and tiny values drawn explicitly.
all_gammas = st.one_of(
    st.sampled_from([0.0, 1e-12, 1e-3, 0.5, 1.0]), st.floats(0.0, 1.0, allow_nan=False)
)
positive_gammas = st.one_of(
    st.sampled_from([1e-3, 0.1, 0.5, 1.0]), st.floats(1e-3, 1.0, allow_nan=False)
)


def state_reward(mdp: MDP) -> MDP:
    """Same MDP with the action-independent reward r_t(s) = R[t, s, 0] (the paper's setting)."""
    return mdp.with_reward(mdp.R[:, :, 0], r_terminal=mdp.R_T, reward_kind="time_state")


def min_positive_gap(sol) -> float:
    """Smallest action gap V - Q that the solver does not count as a tie (inf if none)."""
    gap = sol.V[:-1, :, None] - sol.Q
    pos = gap[~sol.optimal_actions()]
    return float(pos.min()) if pos.size else np.inf


# ----------------------------------------------------------------------------- Theorem 1
@given(mdps(integer_rewards=True), all_gammas)
def test_state_action_form_gives_Q_star_for_every_gamma(mdp, gamma):
    """Q~_gamma = Q*_1 and the optimal action sets coincide, gamma = 0 included."""
    star = backward_induction(mdp, 1.0)
    sol = backward_induction(kappa_pi_surrogate(mdp, gamma, "state_action"), gamma)
    np.testing.assert_allclose(sol.Q, star.Q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sol.V, star.V, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(sol.optimal_actions(), star.optimal_actions())
    # The myopic / short-horizon planner is total-reward optimal.
    np.testing.assert_allclose(evaluate(mdp, sol.policy, 1.0), star.V, atol=1e-9)


@given(mdps(), all_gammas, all_gammas)
def test_state_action_form_recovers_any_target_discount(mdp, gamma, target):
    """General Theorem 1 (gamma_1 -> gamma_2): Q~_gamma = Q*_{target} with (target - gamma)."""
    star = backward_induction(mdp, target)
    sol = backward_induction(kappa_pi_surrogate(mdp, gamma, target_gamma=target), gamma)
    np.testing.assert_allclose(sol.Q, star.Q, rtol=0, atol=1e-9)


@given(mdps(), all_gammas)
def test_state_form_values_and_action_gap(mdp, gamma):
    """State-only form: V~ = v*_1 and Q~ - V~ = gamma (Q* - v*) (the gap scales by gamma)."""
    mdp = state_reward(mdp)
    star = backward_induction(mdp, 1.0)
    sol = backward_induction(kappa_pi_surrogate(mdp, gamma, "state"), gamma)
    np.testing.assert_allclose(sol.V, star.V, rtol=0, atol=1e-9)
    gap = sol.Q - sol.V[:-1, :, None]
    np.testing.assert_allclose(gap, gamma * (star.Q - star.V[:-1, :, None]), rtol=0, atol=1e-9)


@given(mdps(integer_rewards=True), positive_gammas)
def test_state_form_action_sets_equal_total_optimal_sets(mdp, gamma):
    """For gamma in (0, 1]: gamma-optimal sets of the state-only r~ = total-optimal sets.

    The surrogate's smallest non-tied gap is gamma times the true one (previous test).  The
    comparison of *sets* is only meaningful when that gap is above the solver's relative tie
    tolerance, so instances where gamma * gap <= 1e3 * TIE_RTOL * scale are skipped; with
    integer rewards the true gaps are >= ~1e-5 and the skip only removes gamma below ~1e-2
    in rare instances.
    """
    mdp = state_reward(mdp)
    star = backward_induction(mdp, 1.0)
    scale = max(1.0, float(np.abs(star.Q).max()))
    assume(gamma * min_positive_gap(star) > 1e3 * TIE_RTOL * scale)
    surr = kappa_pi_surrogate(mdp, gamma, "state")
    sol = backward_induction(surr, gamma)
    np.testing.assert_array_equal(sol.optimal_actions(), star.optimal_actions())
    # Discounted r~-value of the gamma-optimal policy equals v*_1 at t = 0 ...
    np.testing.assert_allclose(sol.V[0], star.V[0], atol=1e-9)
    # ... and that policy is total-reward optimal on the true reward.
    np.testing.assert_allclose(evaluate(mdp, sol.policy, 1.0)[0], star.V[0], atol=1e-9)


@given(mdps())
def test_state_form_at_gamma_zero_every_action_ties(mdp):
    sol = backward_induction(kappa_pi_surrogate(state_reward(mdp), 0.0, "state"), 0.0)
    assert sol.optimal_actions().all()


def test_state_form_rejects_action_dependent_reward():
    P = np.zeros((1, 2, 1))
    P[..., 0] = 1.0
    mdp = MDP.create(P, np.array([[0.0, 1.0]]), T=2)
    with pytest.raises(ValueError, match=r"R\[t=0, s=0, a=1\].*state_action"):
        kappa_pi_reward(mdp, 0.5, "state")
    with pytest.raises(ValueError, match="form = 'x'"):
        kappa_pi_reward(mdp, 0.5, "x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="gamma = 1.5"):
        kappa_pi_reward(mdp, 1.5)


def test_paper_four_state_mdp_myopic_agent_goes_right():
    """Fig. 2 (left): r(a) = 0.5, r(b) = 0, r(c) = 2; at gamma = 0.2 < 1/3 the plain agent goes
    left, the kappa-PI agent goes right (state-action form at gamma = 0 too)."""
    P = np.zeros((4, 2, 4))  # states s, a, b, c; actions left, right
    P[0, 0, 1] = P[0, 1, 2] = 1.0
    P[1, :, 1] = P[2, :, 3] = P[3, :, 3] = 1.0
    mdp = MDP.create(P, np.array([0.0, 0.5, 0.0, 2.0]), T=2, mu=np.array([1.0, 0, 0, 0]))
    assert backward_induction(mdp, 0.2).policy[0, 0] == 0
    assert backward_induction(kappa_pi_surrogate(mdp, 0.2, "state"), 0.2).policy[0, 0] == 1
    assert backward_induction(kappa_pi_surrogate(mdp, 0.0), 0.0).policy[0, 0] == 1


# ----------------------------------------------------------------------------- Theorem 2
def trajectories(mdp: MDP, r: np.ndarray, r_T: np.ndarray, gamma: float):
    """Brute force on a deterministic MDP: (total reward, discounted r~-utility) of every
    (start state, action sequence)."""
    nxt = mdp.dense_P().argmax(axis=2)
    out = []
    for s0 in range(mdp.S):
        for acts in itertools.product(range(mdp.A), repeat=mdp.T):
            s, total, util = s0, 0.0, 0.0
            for t, a in enumerate(acts):
                total += mdp.R[t, s, a]
                util += gamma**t * r[t, s, a]
                s = nxt[s, a]
            out.append((total + mdp.R_T[s], util + gamma**mdp.T * r_T[s]))
    return np.array(out)


@given(mdps(deterministic=True, integer_rewards=True), positive_gammas)
def test_inverse_discount_utility_equals_total_reward(mdp, gamma):
    r, r_T = inverse_discount_reward(mdp, gamma)
    tot, util = trajectories(mdp, r, r_T, gamma).T
    np.testing.assert_allclose(util, tot, rtol=1e-12, atol=1e-9)
    # Integer totals: the order is preserved with strict inequalities, and ties stay ties.
    d_tot = tot[:, None] - tot[None, :]
    d_util = util[:, None] - util[None, :]
    assert np.all(d_util[d_tot >= 1] > 0.5)
    assert np.all(np.abs(d_util[d_tot == 0]) < 1e-9)


@given(mdps(), st.floats(1e-6, 1.0), st.integers(0, 2**32 - 1))
def test_inverse_discount_expected_values_equal_total_for_any_policy(mdp, gamma, seed):
    pi = np.random.default_rng(seed).dirichlet(np.ones(mdp.A), size=(mdp.T, mdp.S))
    surr = evaluate(inverse_discount_surrogate(mdp, gamma), pi, gamma)
    true = evaluate(mdp, pi, 1.0)
    # From step t the surrogate value is gamma^-t times the total reward-to-go.
    np.testing.assert_allclose(surr * gamma ** np.arange(mdp.T + 1)[:, None], true, atol=1e-8)


def test_inverse_discount_guards():
    P = np.ones((1, 1, 1))
    mdp = MDP.create(P, np.array([1.0]), T=100)
    with pytest.raises(ValueError, match=r"gamma = 0\.0"):
        inverse_discount_reward(mdp, 0.0)
    with pytest.raises(ValueError, match=r"gamma = 0\.001 and T = 101"):
        inverse_discount_reward(mdp.with_horizon(101), 1e-3)
    r, r_T = inverse_discount_reward(mdp, 1e-3)  # 10^300: still allowed and finite
    assert np.isfinite(r).all() and r_T[0] == pytest.approx(1e300)
    assert r[0, 0, 0] == 1.0 and r[1, 0, 0] == pytest.approx(1e3)


def test_inverse_discount_does_not_rank_subtrajectories_with_different_starts():
    """eq. (diff objective) compares tau_i^n with tau_j^m; r / gamma^t with the sub-trajectory
    discount gamma^(t - n) scales a suffix from step n by gamma^-n, so a worse suffix that
    starts later can outrank a better one that starts earlier."""
    gamma, R = 0.5, np.array([1.5, 1.0])  # total from n = 0 is 1.5, from m = 1 it is 1.0
    P = np.ones((1, 1, 1))
    mdp = MDP.create(P, np.array([[R[0]], [R[1]]]), T=2, r_terminal=np.zeros(1))
    r, _ = inverse_discount_reward(mdp, gamma)
    u_early, u_late = r[0, 0, 0], r[1, 0, 0]  # utilities of the two one-step suffixes
    assert R[0] > R[1] and u_late > u_early


# ----------------------------------------------------------------------------- Lemma
@given(
    mdps(integer_rewards=True),
    st.one_of(st.sampled_from([0.0, 0.5, 1.0]), st.floats(0.1, 1.0)),
    st.integers(-4, 4),
)
def test_positive_scaling_keeps_optimal_sets_and_scales_values(mdp, gamma, k):
    alpha = 2.0**k  # exact in floating point, so the tie rule sees exactly scaled gaps
    base = backward_induction(mdp, gamma)
    scaled = backward_induction(scale_reward(mdp, alpha), gamma)
    np.testing.assert_allclose(scaled.V, alpha * base.V, rtol=1e-12, atol=1e-12)
    gap = base.V[:-1, :, None] - base.Q
    clear = (gap < 1e-12) | (gap > 1e-6)  # no gap near the solver's tie tolerance
    assume(clear.all())
    np.testing.assert_array_equal(scaled.optimal_actions(), base.optimal_actions())
    np.testing.assert_array_equal(scaled.policy, base.policy)


@given(mdps(), st.floats(1e-3, 1e3), st.integers(0, 2**32 - 1))
def test_positive_scaling_scales_every_policy_value(mdp, alpha, seed):
    pi = np.random.default_rng(seed).dirichlet(np.ones(mdp.A), size=(mdp.T, mdp.S))
    np.testing.assert_allclose(
        evaluate(scale_reward(mdp, alpha), pi, 0.7), alpha * evaluate(mdp, pi, 0.7),
        rtol=1e-10, atol=1e-10,
    )


@pytest.mark.parametrize("alpha", [0.0, -1.0, float("inf"), float("nan")])
def test_scale_reward_rejects_non_positive(alpha):
    mdp = MDP.create(np.ones((1, 1, 1)), np.array([1.0]), T=1)
    with pytest.raises(ValueError, match="alpha = "):
        scale_reward(mdp, alpha)
