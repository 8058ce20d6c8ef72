"""Max-margin LP / SOCP / QP, the logistic ranking loss, and the model-based LP."""

from __future__ import annotations

import functools

import cvxpy as cp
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
    solve_box_qp,
    solve_max_margin,
)
from rt.tabular.mdp import MDP
from rt.tabular.modelbased import achieved_gap, kappa_pi_comparison, max_gap_reward
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.trajectories import (
    Trajectories,
    enumerate_trajectories,
    make_pairs,
    sample_trajectories,
)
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


# ------------------------------------------------------------------ scale of the bound, statuses
@functools.cache
def _puddle_pairs():
    """Random-policy puddle trajectories (seeded) and their same-start pairs: separable with
    a time r~ at gamma = 0.5, margin about 7e-3 in units of the box."""
    mdp = puddle_world()
    traj = sample_trajectories(mdp, np.full((mdp.T, mdp.S, mdp.A), 1 / mdp.A), 30,
                               np.random.default_rng(0))
    return traj, make_pairs(traj)


@functools.cache
def _solved_at(norm, fixed, bound):
    """``max_margin`` of :func:`_puddle_pairs` (time r~, gamma = 0.5) with box ``bound``;
    ``fixed``: the last three rows held at ``bound`` times their free optimum at B = 1, so
    that the fixed entries contribute a constant ``c = D w != 0``."""
    traj, pairs = _puddle_pairs()
    kw = {}
    if fixed:
        free = _solved_at(norm, False, 1.0)
        mask = np.zeros(free.w.shape, bool)
        mask[-3:] = True
        kw = dict(fixed_mask=mask, fixed_values=bound * free.w)
    return max_margin(traj, pairs, 0.5, norm=norm, bound=bound, parametrization="r", **kw)


@pytest.mark.parametrize("norm, fixed", [("linf", False), ("linf", True), ("l2", False),
                                         ("l2", True), ("l2_qp", False)])
@pytest.mark.parametrize("bound", [1e-300, 1e-12, 1e-6, 1e6, 1e15, 1e300])
def test_max_margin_is_scale_invariant_in_the_bound(norm, fixed, bound):
    """``w(B) = B w(1)`` and the same separability verdict at any box: the solvers'
    tolerances are absolute, so the problem is solved in units of the bound (before, the LP
    said 'not separable' at B = 1e-6, and 'unbounded' or a plain ValueError above 1e15)."""
    ref, res = _solved_at(norm, fixed, 1.0), _solved_at(norm, fixed, bound)
    assert ref.separable and ref.margin > 1e-3
    assert res.separable and res.status == ref.status == "optimal"
    assert res.bound == bound
    if not fixed:  # the very same problem in units of B: the same solution
        np.testing.assert_allclose(res.w / bound, ref.w, rtol=1e-9, atol=1e-12)
        assert res.margin / bound == pytest.approx(ref.margin, rel=1e-9)
        assert res.min_gap / bound == pytest.approx(ref.min_gap, rel=1e-9)
    else:  # c = D_fixed w / B rounds differently: the same optimum, an LP may pick another w
        mask = np.zeros(ref.w.shape, bool)
        mask[-3:] = True
        np.testing.assert_array_equal(res.w[mask], bound * _solved_at(norm, False, 1.0).w[mask])
        assert res.margin / bound == pytest.approx(ref.margin, rel=1e-6)
        assert res.min_gap / bound == pytest.approx(ref.min_gap, rel=1e-6)
    if norm == "linf":
        assert np.abs(res.w).max() <= bound * (1 + 1e-9)  # HiGHS's feasibility tolerance


def test_separability_is_judged_relative_to_the_bound():
    """``margin_tol`` is in units of the box: the same verdict at every B."""
    D = np.array([[1.0, 0.0], [-1.0, 1e-6]])  # max margin 5e-7 B, at w = (5e-7, 1) B
    for bound in (1e-12, 1e-6, 1.0, 1e12):
        w, info = solve_max_margin(D, bound=bound)
        assert info["separable"] and info["min_gap"] == pytest.approx(5e-7 * bound, rel=1e-6)
        assert not solve_max_margin(D, bound=bound, margin_tol=1e-6)[1]["separable"]
        assert not solve_max_margin(D[[0, 0]] * [[1], [-1]], bound=bound)[1]["separable"]


def _fake_solve(outcome):
    """A ``cp.Problem.solve`` that raises ``outcome`` or sets the status ``outcome``."""

    def solve(self, *args, **kwargs):
        if isinstance(outcome, BaseException):
            raise outcome
        self._status = outcome

    return solve


UNPACK = ValueError("Cannot unpack invalid solution: Solution(status=UNKNOWN, opt_val=None, "
                    "primal_vars={}, dual_vars={}, attr={})")


@pytest.mark.parametrize("outcome, status", [
    (UNPACK, "UNKNOWN"),  # what cvxpy raises on HiGHS's kUnknown
    (cp.error.SolverError("Solver 'X' failed."), "solver_error"),
    (cp.OPTIMAL_INACCURATE, "optimal_inaccurate"),
    (cp.USER_LIMIT, "user_limit"),
    (cp.UNBOUNDED, "unbounded"),
    (cp.INFEASIBLE, "infeasible"),
    ("infeasible_or_unbounded", "infeasible_or_unbounded"),
])
def test_every_solver_failure_is_a_max_margin_error_naming_solver_and_status(
        monkeypatch, outcome, status):
    D = np.array([[1.0, 0.0], [0.0, 1.0]])
    monkeypatch.setattr(cp.Problem, "solve", _fake_solve(outcome))
    for norm, solver in (("linf", "HIGHS"), ("l2", "CLARABEL"), ("l2_qp", "CLARABEL")):
        if norm == "l2_qp" and status == "infeasible":
            continue  # the hard-margin QP being infeasible is the not-separable flag
        with pytest.raises(MaxMarginError, match=rf"solver {solver} .*'{status}'"):
            solve_max_margin(D, norm=norm)
    if status != "infeasible":  # infeasible is the QP's not-separable flag
        with pytest.raises(MaxMarginError, match=rf"solver CLARABEL .*'{status}'"):
            solve_box_qp(D, bound=1.0)
    # with a soft fallback, a failed hard QP is the 'inaccurate' flag, but the soft QP failing
    # the same way (it is always feasible) is an error
    with pytest.raises(MaxMarginError, match=rf"solver CLARABEL .*'{status}'"):
        solve_box_qp(D, bound=1.0, soft=1e3)


@pytest.mark.parametrize("time_dependent", [False, True])
def test_a_box_far_above_the_qp_solution_changes_nothing(time_dependent):
    """Boxes of 1e12 and 1e15 made Clarabel fail ('solver_error', 'infeasible') on a QP whose
    solution has |w| ~ 300; a box that does not bind is now left out."""
    traj, pairs = _puddle_pairs()
    D = build_design(traj, pairs, 0.5, time_dependent=time_dependent).D
    D = D[:, np.flatnonzero(abs(D).sum(axis=0) > 0)]
    w0, info0 = solve_box_qp(D, soft=1e3)
    assert info0["status"] == ("optimal" if time_dependent else "not_separable")
    for bound in (1e3, 1e6, 1e12, 1e15, 1e100, 1e300):
        w, info = solve_box_qp(D, bound=bound, soft=1e3)
        assert info["status"] == info0["status"]
        np.testing.assert_allclose(w, w0, rtol=1e-9, atol=1e-12)
    if time_dependent:  # a box that binds: the QP is solved within it
        small = 0.99 * float(np.abs(w0).max())
        w, info = solve_box_qp(D, bound=small)
        assert info["status"] == "optimal" and np.abs(w).max() <= small
        assert (D @ w).min() >= 1 - 1e-6 and np.linalg.norm(w) > np.linalg.norm(w0)
        assert solve_box_qp(D, bound=small / 10)[1]["status"] == "box_too_small"
