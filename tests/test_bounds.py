"""Simulation-lemma Propositions: pinned counterexamples to the printed bound, and the
corrected bounds on random MDPs with random and adversarial model errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt.tabular import bounds as b
from rt.tabular.mdp import MDP
from rt.tabular.solve import backward_induction, evaluate
from rt.tabular.surrogate import kappa_pi_reward
from tests.strategies import gammas, mdps

eps_values = st.one_of(st.sampled_from([0.0, 0.1, 2.0]), st.floats(0.0, 2.0))
modes = st.sampled_from(["random", "adversarial"])
norms = st.sampled_from(["l1", "max"])


def two_state(R_T, P_hat_row):
    """S = 2, A = 1, T = 1, both states go to state 0; reward only at the end."""
    P = np.array([[[1.0, 0.0]], [[1.0, 0.0]]])
    mdp = MDP.create(P, np.zeros((2, 1)), T=1, mu=np.array([1.0, 0.0]),
                     r_terminal=np.array(R_T, dtype=float), reward_kind="state_action")
    P_hat = np.array([[P_hat_row], [P_hat_row]], dtype=float)
    return mdp, P_hat, np.zeros((1, 2), dtype=np.int64)


# ----------------------------------------------------------------------------- counterexamples
# Found by a hypothesis search over mdps(max_S=3, max_A=2, max_T=3), gamma in
# {0.1, ..., 0.9}, eps in {0.1, 0.2, 0.5}, random and adversarial kernels; shrunk and pinned.
def test_printed_bound_fails_with_max_abs_reward():
    mdp, P_hat, pi = two_state([1.0, -1.0], [0.95, 0.05])
    gamma, eps = 0.1, 0.1
    dev = b.value_deviation(mdp, P_hat, pi, gamma)
    assert dev.l1 == pytest.approx(eps) and dev.on_support == pytest.approx(0.01)
    R = b.reward_scale(mdp.R, mdp.R_T, "max_abs")  # 1
    assert dev.on_support > 1.5 * b.paper_simulation_bound(gamma, 1, R, eps)  # 0.01 > 0.0056
    # The span (2) repairs it; the corrected bound is attained exactly here (T = 1).
    W = b.reward_scale(mdp.R, mdp.R_T, "span")
    assert dev.on_support <= b.paper_simulation_bound(gamma, 1, W, eps)
    assert dev.on_support == pytest.approx(b.simulation_bound(gamma, 1, W, eps), rel=1e-9)


def test_printed_bound_fails_with_max_reward():
    """``R~max = max r~`` is 0 for a non-positive reward: the bound says 0."""
    mdp, P_hat, pi = two_state([0.0, -1.0], [0.95, 0.05])
    dev = b.value_deviation(mdp, P_hat, pi, 0.1)
    assert b.paper_simulation_bound(0.1, 1, b.reward_scale(mdp.R, mdp.R_T, "max"), 0.1) == 0.0
    assert dev.on_support == pytest.approx(0.005)


def test_printed_bound_fails_with_entrywise_max_norm():
    """Entrywise ``|P^ - P| <= 0.1`` allows ``||P^ - P||_1 = 0.2``: twice the assumed radius."""
    mdp, P_hat, pi = two_state([0.0, 1.0], [0.9, 0.1])
    gamma, eps = 0.1, 0.1
    dev = b.value_deviation(mdp, P_hat, pi, gamma)
    assert dev.max_entry == pytest.approx(eps) and dev.l1 == pytest.approx(2 * eps)
    W = b.reward_scale(mdp.R, mdp.R_T, "span")
    assert dev.on_support == pytest.approx(0.01)
    assert dev.on_support > 1.5 * b.paper_simulation_bound(gamma, 1, W, eps)
    assert dev.on_support <= b.simulation_bound(gamma, 1, W, b.l1_radius(eps, 2, "max")) + 1e-15


def test_horizon_exponent_counts_transitions():
    """With T transitions (rewards at t = 0..T) the exponent T is needed: T - 1 gives 0 at T = 1
    although the error is positive."""
    mdp, P_hat, pi = two_state([1.0, -1.0], [0.95, 0.05])
    dev = b.value_deviation(mdp, P_hat, pi, 0.5)
    assert dev.on_support > 0 == b.paper_simulation_bound(0.5, 0, 2.0, 0.1)
    assert dev.on_support <= b.paper_simulation_bound(0.5, 1, 2.0, 0.1)


# ----------------------------------------------------------------------------- corrected bounds
@given(mdps(), gammas, eps_values, norms, modes, st.integers(0, 2**32 - 1), st.booleans())
def test_corrected_bound_holds(mdp, gamma, eps, norm, mode, seed, surrogate):
    """For any policy (random or, with the kappa-PI r~, the surrogate-optimal one) and every t:
    max_s |v^_t - v_t| <= simulation_bound(gamma, T - t, span, L1 radius) <= printed bound."""
    rng = np.random.default_rng(seed)
    if surrogate:
        r, r_T = kappa_pi_reward(mdp, gamma)
        mdp = mdp.with_reward(r, r_terminal=r_T, reward_kind="time_state_action")
        pi = backward_induction(mdp, gamma).policy
    else:
        pi = rng.dirichlet(np.ones(mdp.A), size=(mdp.T, mdp.S))
    dev = b.simulation_check(mdp, pi, gamma, eps, rng, norm=norm, mode=mode)
    assert (dev.l1 if norm == "l1" else dev.max_entry) <= eps + 1e-12
    radius = b.l1_radius(eps, mdp.S, norm)
    assert dev.l1 <= radius + 1e-12
    W = b.reward_scale(mdp.R, mdp.R_T, "span")
    for t in range(mdp.T + 1):
        bound = b.simulation_bound(gamma, mdp.T - t, W, radius)
        assert dev.per_t[t] <= bound * (1 + 1e-9) + 1e-12
    assert b.simulation_bound(gamma, mdp.T, W, radius) <= (
        b.paper_simulation_bound(gamma, mdp.T, W, radius) * (1 + 1e-12) + 1e-15
    )


@given(
    mdps(max_S=2, max_A=2, max_T=3), gammas, eps_values, modes, st.integers(0, 2**32 - 1),
    st.data(),
)
def test_end_concentrated_bound_holds_on_unrolled_mdp(mdp, gamma, eps, mode, seed, data):
    """Errors only on states reachable at t >= T - L (the Proposition's factorization, built
    by unrolling time): the start-state error is <= gamma^(T-L) * bound(L) <= the printed one."""
    L = data.draw(st.integers(0, mdp.T), label="L")
    rng = np.random.default_rng(seed)
    big = b.unroll(mdp)
    pi = rng.dirichlet(np.ones(mdp.A), size=(mdp.T, mdp.S))
    pi_big = np.tile(pi, (1, mdp.T + 1, 1))  # same action rule at (t, s) in every layer
    # v of (t, s) at its own step t: the adversary sees the true next-layer values.
    V = evaluate(mdp, pi, gamma)
    P_hat = b.perturb_kernel(big.dense_P(), eps, rng, mode=mode, values=V.ravel(),
                             rows=b.layers_from(mdp.T, mdp.S, mdp.T - L))
    dev = b.value_deviation(big, P_hat, pi_big, gamma)
    np.testing.assert_allclose(evaluate(big, pi_big, gamma)[0, : mdp.S], V[0], atol=1e-12)
    W = b.reward_scale(big.R, big.R_T, "span")
    bound = b.end_simulation_bound(gamma, mdp.T, L, W, eps)
    assert dev.on_support <= bound * (1 + 1e-9) + 1e-12
    assert bound <= b.paper_end_bound(gamma, mdp.T, L, W, eps) * (1 + 1e-12) + 1e-15


@given(st.floats(0.0, 0.95), st.integers(1, 60), st.floats(0.0, 3.0), st.floats(0.0, 2.0))
def test_corrected_bound_closed_form_and_order(gamma, T, W, eps):
    closed = eps * W / 2 * gamma * (1 - gamma**T - T * gamma**T * (1 - gamma)) / (1 - gamma) ** 2
    got = b.simulation_bound(gamma, T, W, eps)
    assert got == pytest.approx(closed, rel=1e-8, abs=1e-12)
    assert got <= b.paper_simulation_bound(gamma, T, W, eps) * (1 + 1e-12) + 1e-15


@pytest.mark.parametrize("T", [1, 2, 7, 100])
def test_gamma_one_limits(T):
    assert b.simulation_bound(1.0, T, 2.0, 0.1) == pytest.approx(0.1 * 2.0 * T * (T + 1) / 4)
    assert b.simulation_bound(1 - 1e-9, T, 2.0, 0.1) == pytest.approx(0.1 * 2.0 * T * (T + 1) / 4)
    assert b.paper_simulation_bound(1.0, T, 2.0, 0.1) == np.inf
    assert b.paper_simulation_bound(1.0, T, 2.0, 0.0) == 0.0
    assert b.paper_end_bound(1.0, T, 1, 2.0, 0.1) == np.inf
    assert b.end_simulation_bound(1.0, T, 1, 2.0, 0.1) == pytest.approx(0.1 * 2.0 / 2)


# ----------------------------------------------------------------------------- perturbations
@given(mdps(), eps_values, norms, modes, st.integers(0, 2**32 - 1))
def test_perturb_kernel_stays_on_simplex_within_radius(mdp, eps, norm, mode, seed):
    P = mdp.dense_P()
    rows = np.random.default_rng(seed).random(mdp.S) < 0.5
    values = np.arange(mdp.S, dtype=float)[::-1]
    kw = {"norm": norm, "mode": mode, "values": values, "rows": rows}
    P_hat = b.perturb_kernel(P, eps, np.random.default_rng(seed), **kw)
    assert (P_hat >= 0).all()
    np.testing.assert_allclose(P_hat.sum(axis=2), 1.0, atol=1e-12)
    assert b.kernel_distance(P_hat, P, norm) <= eps + 1e-12
    np.testing.assert_array_equal(P_hat[~rows], P[~rows])
    again = b.perturb_kernel(P, eps, np.random.default_rng(seed), **kw)
    np.testing.assert_array_equal(P_hat, again)
    if mode == "adversarial" and norm == "l1":  # all the budget goes to the worst state
        worst = mdp.S - 1
        moved = np.minimum(eps, 2 * (1 - P[rows, :, worst]))
        np.testing.assert_allclose(np.abs(P_hat - P)[rows].sum(axis=2), moved, atol=1e-12)


def test_bad_inputs_raise():
    P = np.array([[[0.5, 0.5]], [[1.0, 0.0]]])
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="eps_P = -0.1"):
        b.perturb_kernel(P, -0.1, rng)
    with pytest.raises(ValueError, match="norm = 'l2'"):
        b.perturb_kernel(P, 0.1, rng, norm="l2")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="values is None"):
        b.perturb_kernel(P, 0.1, rng, mode="adversarial")
    with pytest.raises(ValueError, match="rows has shape"):
        b.perturb_kernel(P, 0.1, rng, rows=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="L = 3, expected 0 <= L <= T = 2"):
        b.end_simulation_bound(0.5, 2, 3, 1.0, 0.1)
    with pytest.raises(ValueError, match="gamma = 2"):
        b.simulation_bound(2, 2, 1.0, 0.1)
    with pytest.raises(ValueError, match="span = -1"):
        b.simulation_bound(0.5, 2, -1, 0.1)
    with pytest.raises(ValueError, match="kind = 'min'"):
        b.reward_scale(np.zeros((1, 1, 1)), np.zeros(1), "min")  # type: ignore[arg-type]
