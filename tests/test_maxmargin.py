"""Max-margin LP / SOCP / QP, the logistic ranking loss, and the model-based LP."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from rt.tabular import counterexample
from rt.tabular.maxmargin import (
    MaxMarginError,
    build_design,
    fit_logistic,
    logistic_loss,
    max_margin,
    ranking_accuracy,
)
from rt.tabular.mdp import MDP
from rt.tabular.modelbased import achieved_gap, kappa_pi_comparison, max_gap_reward
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.trajectories import Trajectories, enumerate_trajectories, make_pairs
from rt.tabular.worlds import chain_mdp, four_state_mdp, puddle_world
from tests.strategies import mdps

PROP_PATHS = [[0, 1, 2], [0, 1, 3], [0, 4]]  # A->B->C, A->B->D, A->E
PROP_R = np.array([0.0, 0.0, 2.0, -1.0, 1.0])


def _prop():
    traj = Trajectories.from_paths(PROP_PATHS, 5, PROP_R)
    return traj, make_pairs(traj)


@pytest.mark.parametrize("gamma", [0.0, 1e-3, 0.1, 0.5, 0.9, 1.0])
def test_gamma_zero_proposition(gamma):
    traj, pairs = _prop()
    u = max_margin(traj, pairs, gamma)  # u-parametrization for gamma > 0
    r = max_margin(traj, pairs, gamma, parametrization="r")
    s = max_margin(traj, pairs, gamma, time_dependent=False)
    if gamma == 0:
        for res in (u, r, s):
            assert res.margin == pytest.approx(0.0, abs=1e-9) and not res.separable
            # the certificate: tau_1 and tau_2 (pair 0) are indistinguishable at gamma = 0
            assert 0 in res.conflicting_pairs
    else:
        assert u.separable and u.margin == pytest.approx(1.0, abs=1e-7)
        assert r.margin == pytest.approx(gamma**2, rel=1e-6, abs=1e-12)
        assert s.margin == pytest.approx(gamma**2, rel=1e-6, abs=1e-12)
        assert ranking_accuracy(traj, pairs, u.r_tilde, gamma) == 1.0
    # cross-check with the Proposition's own LP (rt.tabular.counterexample)
    for res, kw in ((r, {}), (s, {"reward": "stationary"})):
        ref = counterexample.proposition_margin(gamma, **kw)
        assert res.margin == pytest.approx(ref.margin, abs=1e-8)
    if gamma > 0:
        ref = counterexample.proposition_margin(gamma, parametrization="u")
        assert u.margin == pytest.approx(ref.margin, abs=1e-8)


def test_l2_socp_and_hard_margin_qp_agree():
    traj = enumerate_trajectories(chain_mdp(5, 6))
    pairs = make_pairs(traj)
    for td in (False, True):
        socp = max_margin(traj, pairs, 0.5, time_dependent=td, norm="l2")
        qp = max_margin(traj, pairs, 0.5, time_dependent=td, norm="l2_qp")
        assert socp.separable and qp.separable
        assert qp.margin == pytest.approx(socp.margin, rel=1e-5)
        cos = socp.w.ravel() @ qp.w.ravel() / (np.linalg.norm(socp.w) * np.linalg.norm(qp.w))
        assert cos > 1 - 1e-6
        assert np.linalg.norm(socp.w) <= 1 + 1e-6
        assert socp.min_gap == pytest.approx(socp.margin, rel=1e-5)


def _state_reward_mdp(mdp: MDP) -> MDP:
    return MDP.create(
        mdp.P, mdp.R[:, :, 0], mdp.T, mdp.mu, r_terminal=mdp.R_T, reward_kind="time_state"
    )


@given(
    mdp=mdps(max_S=3, max_A=2, max_T=3, time_dependent=True, integer_rewards=True),
    gamma=st.sampled_from([0.2, 0.5, 0.9]),
)
@settings(max_examples=30)
def test_lp_is_optimal_against_theorem2_point(mdp, gamma):
    m = _state_reward_mdp(mdp)
    traj = enumerate_trajectories(m)
    pairs = make_pairs(traj)
    if len(pairs) == 0:
        return
    res = max_margin(traj, pairs, gamma)
    # Theorem 2 in u: u = r, scaled into the box, is feasible; the LP can only do better
    u = np.concatenate([m.R[:, :, 0], m.R_T[None]], axis=0)
    u = u / max(np.abs(u).max(), 1e-300)
    des = build_design(traj, pairs, gamma)
    assert res.separable
    assert res.margin >= (des.D @ u.ravel()).min() - 1e-7
    assert np.abs(res.w).max() <= 1 + 1e-7
    assert res.min_gap >= res.margin - 1e-7


def _gordan_infeasible(D: np.ndarray) -> bool:
    """Oracle: no w has D w > 0 iff some lambda >= 0, sum 1, has D^T lambda = 0 (Gordan)."""
    P, d = D.shape
    A_eq = np.vstack([D.T, np.ones((1, P))])
    b_eq = np.r_[np.zeros(d), 1.0]
    res = scipy.optimize.linprog(
        np.zeros(P), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs"
    )
    return res.status == 0


def test_all_offsets_infeasibility_detected_with_certificate():
    rng = np.random.default_rng(0)
    found = 0
    for _ in range(30):
        S, A, T = 3, 2, 2
        P = rng.dirichlet(np.ones(S) * 0.5, size=(S, A))
        r = rng.integers(-2, 3, size=(T, S)).astype(float)
        mdp = MDP.create(
            P,
            r,
            T,
            np.eye(S)[0],
            r_terminal=rng.integers(-2, 3, S).astype(float),
            reward_kind="time_state",
        )
        traj = enumerate_trajectories(mdp)
        pairs = make_pairs(traj, offsets="all")
        if len(pairs) == 0:
            continue
        res = max_margin(traj, pairs, 0.5, parametrization="r")
        D = build_design(traj, pairs, 0.5, parametrization="r").D.toarray()
        assert (not res.separable) == _gordan_infeasible(D)
        if not res.separable:
            found += 1
            # the conflicting pairs alone are already unrankable
            assert _gordan_infeasible(D[res.conflicting_pairs])
        # same-start pairs of the same trajectories are always rankable (Theorem 2)
        assert max_margin(traj, make_pairs(traj), 0.5).separable
    assert found >= 2


def test_ties_equal_and_fixed_entries():
    traj = enumerate_trajectories(chain_mdp(4, 5))
    pairs = make_pairs(traj, ties="keep")
    assert pairs.tie.any()
    res = max_margin(traj, pairs, 0.5, ties="equal")
    des = build_design(traj, pairs, 0.5)
    assert res.n_ties == int(pairs.tie.sum())
    assert np.abs(des.E @ res.w.ravel()).max() < 1e-7
    assert res.separable
    mask = np.zeros((6, 4), dtype=bool)
    mask[5] = True
    fixed = max_margin(traj, pairs, 0.5, fixed_mask=mask, fixed_values=np.full((6, 4), -1.0))
    np.testing.assert_array_equal(fixed.w[5], -1.0)


def test_non_optimal_status_raises_and_bad_input():
    traj = enumerate_trajectories(chain_mdp(5, 6))
    pairs = make_pairs(traj)
    with pytest.raises(MaxMarginError, match="OSQP"), pytest.warns(UserWarning):
        max_margin(traj, pairs, 0.5, solver="OSQP", solver_options={"max_iter": 5})
    with pytest.raises(ValueError, match="norm = 'l1'"):
        max_margin(traj, pairs, 0.5, norm="l1")
    with pytest.raises(ValueError, match="parametrization = 'u' needs gamma > 0"):
        max_margin(traj, pairs, 0.0, parametrization="u")
    with pytest.raises(ValueError, match="0 rows"):
        max_margin(traj, pairs.subset(np.array([], dtype=int)), 0.5)
    with pytest.raises(ValueError, match="fixed_mask has shape"):
        max_margin(traj, pairs, 0.5, fixed_mask=np.zeros(3, bool))


def test_logistic_gradient_is_exact():
    traj = enumerate_trajectories(chain_mdp(4, 5))
    D = build_design(traj, make_pairs(traj), 0.7).D
    rng = np.random.default_rng(1)
    for _ in range(3):
        w = rng.normal(size=D.shape[1])
        err = scipy.optimize.check_grad(
            lambda x: logistic_loss(x, D)[0], lambda x: logistic_loss(x, D)[1], w
        )
        assert err < 1e-6 * max(1.0, np.linalg.norm(logistic_loss(w, D)[1]))


def test_logistic_direction_tends_to_l2_max_margin():
    """Implicit bias (Soudry et al.): w / ||w|| -> the L2 max-margin direction."""
    traj = enumerate_trajectories(chain_mdp(5, 6))
    pairs = make_pairs(traj)
    ref = max_margin(traj, pairs, 0.5, time_dependent=False, norm="l2")
    ref_dir = ref.w / np.linalg.norm(ref.w)
    cosines = []
    for it in (3, 10, 30, 100, 300):
        res = fit_logistic(traj, pairs, 0.5, time_dependent=False, maxiter=it, gtol=0.0)
        cosines.append(float(res.direction @ ref_dir))
    assert all(b >= a - 1e-12 for a, b in zip(cosines, cosines[1:], strict=False)), cosines
    assert cosines[0] < 0.9 and cosines[-1] > 0.99, cosines
    assert res.accuracy == 1.0


def _assert_total_optimal(mdp: MDP, sur: MDP, gamma: float) -> None:
    true_opt = backward_induction(mdp, 1.0)
    sol = backward_induction(sur, gamma)
    assert not (sol.optimal_actions() & ~true_opt.optimal_actions()).any()
    assert policy_value(mdp, sol.policy, 1.0) == pytest.approx(true_opt.value(mdp), abs=1e-9)


@given(mdp=mdps(max_S=3, max_A=2, max_T=3), gamma=st.sampled_from([0.0, 0.3, 0.8]))
@settings(max_examples=25)
def test_model_based_lp_makes_total_optimal_policy_gamma_optimal(mdp, gamma):
    res = max_gap_reward(mdp, gamma, form="time_state_action")
    sur = res.surrogate(mdp)
    if res.margin > 1e-7:
        # every gamma-optimal action of r~ is total-optimal (oracle: backward induction)
        _assert_total_optimal(mdp, sur, gamma)
        assert achieved_gap(mdp, sur, gamma) > 0
    if gamma > 0:
        cmp = kappa_pi_comparison(mdp, gamma)
        assert cmp["lp_margin"] >= cmp["kappa_margin"] - 1e-7


def test_model_based_lp_in_the_paper_worlds():
    puddle = puddle_world()
    for gamma in (0.3, 0.5):
        for form in ("time_state", "state"):
            res = max_gap_reward(puddle, gamma, form=form)
            assert res.margin > 0
            _assert_total_optimal(puddle, res.surrogate(puddle), gamma)
        cmp = kappa_pi_comparison(puddle, gamma)
        assert cmp["lp_margin"] > cmp["kappa_margin"] > 0
    # a state-only r~ cannot separate at gamma = 0 (every action ties), a state-action one can
    four = four_state_mdp()
    assert max_gap_reward(four, 0.0, form="time_state").margin == pytest.approx(0.0, abs=1e-9)
    assert max_gap_reward(four, 0.0, form="time_state_action").margin > 0
