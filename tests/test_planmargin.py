"""The plan losses (rt.tabular.planmargin), the exploration options of Algorithm 1 and the
roll-out storage fix (issue 30).

Every success claim is checked by exact backward induction of the true MDP
(``rt.tabular.solve``), independent of the learner; margins against the existence LP of
``rt.tabular.existence``.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt.tabular.existence import ExistenceError, stationary_reward_exists
from rt.tabular.maxmargin import MaxMarginError
from rt.tabular.mdp import MDP
from rt.tabular.planmargin import (
    data_plan,
    fit_plan_logistic,
    fit_plan_margin,
    plan_pairs,
)
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.surrogate import gamma_optimal_policy
from rt.tabular.trajectories import sample_trajectories
from rt.tabular.tweak import (
    TweakConfig,
    epsilon_at,
    frontier_policy,
    reachable_times,
    reward_tweaking,
    visit_counts,
)
from rt.tabular.worlds import chain_mdp, large_puddle_world, puddle_world, random_mdp
from tests.strategies import transition_kernels
from tests.test_maxmargin import UNPACK, _fake_solve

FAST = dict(n_iterations=4, trajectories_per_iteration=5, max_cuts=2, n_holdout=10, patience=0)


@st.composite
def state_reward_mdps(draw):
    """Deterministic MDPs, 3-5 states, 2-3 actions, horizon 2-5, integer state rewards,
    start 0 (the setting of the plan losses)."""
    S, A, T = draw(st.integers(3, 5)), draw(st.integers(2, 3)), draw(st.integers(2, 5))
    P = draw(transition_kernels(S, A, deterministic=True))
    r = np.array(draw(st.lists(st.integers(-3, 3), min_size=S, max_size=S)), float)
    return MDP.create(P, r, T, np.eye(S)[0], reward_kind="state")


def _planner(r, T):
    return np.broadcast_to(r, (T + 1, r.shape[-1])).copy() if r.ndim == 1 else r


def _optimal_buffer(mdp, seed=0, n_random=5):
    """One trajectory of the total-optimal policy, then random ones: pi*'s is the best in the
    data (the first of the best on ties)."""
    rng = np.random.default_rng(seed)
    opt = sample_trajectories(mdp, backward_induction(mdp, 1.0).policy, 1, rng)
    return opt.concat(sample_trajectories(mdp, np.full((mdp.T, mdp.S, mdp.A), 1 / mdp.A),
                                          n_random, rng))


# ------------------------------------------------------------------ the plan-margin LP
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mdp=state_reward_mdps(), gamma=st.sampled_from([0.1, 0.4, 0.8]),
       param=st.sampled_from(["stationary", "time"]))
def test_plan_margin_on_the_optimal_trajectory_is_the_existence_lp(mdp, gamma, param):
    """With pi*'s trajectory the best in the data, the plan-margin LP is the existence LP on
    pi*'s reachable set (deterministic, one start): the same m*.  A positive margin makes the
    gamma-agent earn v_1^* (exact backward induction), and the reported margin is the exact
    action gap of the surrogate."""
    plan = data_plan(_optimal_buffer(mdp), mdp.T, mdp.S)
    fit = fit_plan_margin(mdp, gamma, plan, param)
    ex = stationary_reward_exists(mdp, gamma, form="state" if param == "stationary" else "time")
    if np.isfinite(ex.margin):
        assert fit.solver_margin == pytest.approx(ex.margin, abs=1e-7)
    assert np.abs(fit.r).max() <= 1.0
    v_star = backward_induction(mdp, 1.0).value(mdp)
    if fit.margin > 1e-6:
        total = policy_value(mdp, gamma_optimal_policy(mdp, _planner(fit.r, mdp.T), gamma), 1.0)
        assert total == pytest.approx(v_star, abs=1e-9)
        assert fit.status == "optimal"
        assert fit.margin == pytest.approx(fit.solver_margin, abs=1e-7)


@pytest.mark.parametrize("gamma", [0.1, 0.5, 0.9])
def test_puddle_plan_fits_make_the_optimal_trajectory_gamma_optimal(gamma):
    """Puddle world: the LP's margin equals the existence LP's m* (0.043 at gamma 0.1) and
    both fits, LP and soft, make the stationary gamma-agent earn -6.5."""
    mdp = puddle_world()
    plan = data_plan(_optimal_buffer(mdp, n_random=20), mdp.T, mdp.S)
    ex = stationary_reward_exists(mdp, gamma)
    lp = fit_plan_margin(mdp, gamma, plan, "stationary")
    assert lp.solver_margin == pytest.approx(ex.margin, rel=1e-6)
    soft = fit_plan_logistic(mdp, gamma, plan, "stationary", maxiter=100)
    for fit in (lp, soft):
        pol = gamma_optimal_policy(mdp, _planner(fit.r, mdp.T), gamma)
        assert fit.margin > 0 and policy_value(mdp, pol, 1.0) == -6.5


def test_chain_time_plan_exists_and_stationary_does_not():
    """Chain with positive steps: no stationary r~ exists (existence LP, margin 0), so the
    stationary plan fit is flagged; a time r~ exists and the time plan fit earns 19."""
    mdp = chain_mdp(N=12, T=16, step_reward=1.0, goal_reward=3.0)
    plan = data_plan(_optimal_buffer(mdp), mdp.T, mdp.S)
    assert not stationary_reward_exists(mdp, 0.5).exists
    assert stationary_reward_exists(mdp, 0.5, form="time").exists
    assert fit_plan_margin(mdp, 0.5, plan, "stationary").status == "not_separable"
    fit = fit_plan_margin(mdp, 0.5, plan, "time")
    pol = gamma_optimal_policy(mdp, fit.r, 0.5)
    assert fit.status == "optimal" and policy_value(mdp, pol, 1.0) == 19.0


def test_plan_pairs_bound_the_action_gaps_from_above():
    """Each soft-fit pair's utility difference under r~ is >= the exact action gap, with
    equality when the continuation is the planner's own (module docstring)."""
    mdp, gamma = puddle_world(), 0.5
    plan = data_plan(_optimal_buffer(mdp, n_random=20), mdp.T, mdp.S)
    r = fit_plan_margin(mdp, gamma, plan, "stationary").r
    greedy = gamma_optimal_policy(mdp, _planner(r, mdp.T), gamma)
    other = np.zeros_like(greedy)
    own, arbitrary = plan_pairs(mdp, gamma, plan, greedy, "stationary"), plan_pairs(
        mdp, gamma, plan, other, "stationary")
    sur = mdp.with_reward(r, reward_kind="state")
    Q = backward_induction(sur, gamma).Q
    from rt.tabular.existence import _separate_mask

    sep = _separate_mask(mdp, plan.policy, plan.where, use_reward=False)
    q_pi = np.take_along_axis(Q, plan.policy[:, :, None], axis=2)
    gaps = (q_pi - Q)[sep]
    np.testing.assert_allclose(own @ r, gaps, atol=1e-9)
    assert np.all(arbitrary @ r >= gaps - 1e-9)


def test_plan_losses_refuse_stochastic_dynamics_and_theorem2():
    with pytest.raises(ValueError, match=r"mdp.P\[s=.*not one-hot.*plan-margin"):
        reward_tweaking(puddle_world(slip=0.1), 0.5, TweakConfig(loss="plan-margin", **FAST))
    with pytest.raises(ValueError, match="param = 'theorem2' with loss = 'plan-logistic'"):
        TweakConfig(param="theorem2", loss="plan-logistic")


# ------------------------------------------------------------------ solver statuses
STATUSES = [
    (UNPACK, "UNKNOWN"),
    (cp.error.SolverError("Solver 'X' failed."), "solver_error"),
    (cp.OPTIMAL_INACCURATE, "optimal_inaccurate"),
    (cp.USER_LIMIT, "user_limit"),
    (cp.UNBOUNDED, "unbounded"),
    (cp.INFEASIBLE, "infeasible"),
    (cp.INFEASIBLE_INACCURATE, "infeasible_inaccurate"),
    ("infeasible_or_unbounded", "infeasible_or_unbounded"),
]


@pytest.mark.parametrize("outcome, status", STATUSES)
def test_every_non_optimal_status_of_the_plan_lp_is_a_max_margin_error(monkeypatch, outcome,
                                                                       status):
    """Each solver outcome but optimal, mocked: the plan-margin LP raises MaxMarginError and
    the existence LP ExistenceError, both naming HIGHS and the status (a HiGHS UNKNOWN used to
    escape the existence LP as a plain ValueError)."""
    mdp = puddle_world()
    plan = data_plan(_optimal_buffer(mdp), mdp.T, mdp.S)
    monkeypatch.setattr(cp.Problem, "solve", _fake_solve(outcome))
    with pytest.raises(MaxMarginError, match=rf"solver HIGHS .*'{status}'.*plan-margin LP"):
        fit_plan_margin(mdp, 0.5, plan, "stationary")
    with pytest.raises(ExistenceError, match=rf"solver HIGHS .*'{status}'.*existence LP"):
        stationary_reward_exists(mdp, 0.5)
    with pytest.raises(MaxMarginError, match=rf"'{status}'"):
        reward_tweaking(mdp, 0.5, TweakConfig(loss="plan-margin", **FAST))


# ------------------------------------------------------------------ Algorithm 1
@pytest.mark.parametrize("loss, explore", [("lp", "optimistic"), ("plan-margin", "frontier"),
                                           ("logistic", "count")])
def test_every_roll_out_is_stored(loss, explore):
    """Every episode counted is in the buffer: behaviour episodes and every greedy roll-out,
    also one not worse than the buffer's best (at gamma 0.9 the plain agent is optimal, so
    its roll-outs tie with the best; the old code counted them but dropped them)."""
    cfg = TweakConfig(loss=loss, explore=explore, **{**FAST, "max_cuts": 10})
    res = reward_tweaking(puddle_world(), 0.9, cfg)
    assert res.buffer.K == res.log[-1].n_trajectories
    n_cuts = sum(r.n_cuts for r in res.log)
    assert res.buffer.K > 4 * 5 + n_cuts  # some roll-outs were not cuts, and were stored


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mdp=state_reward_mdps(), seed=st.integers(0, 10**6),
       loss=st.sampled_from(["lp", "plan-margin"]))
def test_every_roll_out_is_stored_on_random_mdps(mdp, seed, loss):
    res = reward_tweaking(mdp, 0.5, TweakConfig(loss=loss, seed=seed, **FAST))
    assert res.buffer.K == res.log[-1].n_trajectories
    counts = visit_counts(res.buffer)
    assert counts.sum() == res.buffer.K * (mdp.T + 1)


@pytest.mark.parametrize("param", ["stationary", "time"])
@pytest.mark.parametrize("gamma", [0.1, 0.5])
def test_frontier_exploration_and_plan_margin_reach_the_puddle_optimum(param, gamma):
    """Algorithm 1 with the directed exploration and the plan-margin LP: the final
    gamma-agent earns v_1^* = -6.5 (exact backward induction of the true reward), with
    margin; no early stop at the known optimum."""
    cfg = TweakConfig(param=param, loss="plan-margin", explore="frontier", n_iterations=25,
                      patience=0, n_holdout=10, seed=0)
    res = reward_tweaking(puddle_world(), gamma, cfg)
    r = res.r_tilde / np.abs(res.r_tilde).max()
    assert policy_value(puddle_world(), gamma_optimal_policy(puddle_world(), r, gamma),
                        1.0) == -6.5
    assert res.reached_optimum and res.log[-1].fit_status == "optimal"
    assert len(res.log) == 25 and res.log[-1].margin > 0


def test_plan_margin_box_is_a_scale():
    """A box of 1e-6 or 1e6 gives the unit box's policy and totals, the margin times B (the
    LP runs in units of the box: solver tolerances scale with it)."""
    runs = {B: reward_tweaking(puddle_world(), 0.5, TweakConfig(
        loss="plan-margin", explore="frontier", bound=B, **FAST)) for B in (1e-6, 1.0, 1e6)}
    for B, res in runs.items():
        np.testing.assert_array_equal(res.totals, runs[1.0].totals)
        np.testing.assert_array_equal(res.policy, runs[1.0].policy)
        assert res.log[-1].margin == pytest.approx(B * runs[1.0].log[-1].margin, rel=1e-9)


def test_epsilon_schedules_and_validation():
    lin = TweakConfig(epsilon=0.5, epsilon_schedule="linear", epsilon_final=0.1, n_iterations=5)
    assert [epsilon_at(lin, i) for i in range(5)] == pytest.approx([0.5, 0.4, 0.3, 0.2, 0.1])
    exp = TweakConfig(epsilon=0.4, epsilon_schedule="exponential", epsilon_final=0.1,
                      n_iterations=3)
    assert [epsilon_at(exp, i) for i in range(3)] == pytest.approx([0.4, 0.2, 0.1])
    assert epsilon_at(TweakConfig(epsilon=0.3), 7) == 0.3
    with pytest.raises(ValueError, match="epsilon_final = 1.5"):
        TweakConfig(epsilon_final=1.5)
    with pytest.raises(ValueError, match="exponential schedule needs both > 0"):
        TweakConfig(epsilon_schedule="exponential", epsilon_final=0.0)
    with pytest.raises(ValueError, match="bonus = -1"):
        TweakConfig(bonus=-1)
    with pytest.raises(ValueError, match="explore = 'bold'"):
        TweakConfig(explore="bold")
    with pytest.raises(ValueError, match="plan_candidates = 0"):
        TweakConfig(plan_candidates=0)


def test_frontier_policy_reaches_its_target_and_directed_schemes_cover_more():
    """The frontier policy is in its target at its time (deterministic P); with epsilon 0,
    the directed schemes visit more distinct (t, s) than the pessimistic greedy one."""
    mdp = puddle_world()
    rng = np.random.default_rng(0)
    reach = reachable_times(mdp)
    after = backward_induction(mdp, 0.5).policy
    for t, s in np.argwhere(reach)[rng.choice(int(reach.sum()), 20, replace=False)]:
        pol = frontier_policy(mdp, (int(t), int(s)), after, rng)
        traj = sample_trajectories(mdp, pol, 1, rng)
        assert traj.states[0, t] == s
    seen = {}
    for explore in ("pessimistic", "count", "frontier"):
        res = reward_tweaking(mdp, 0.5, TweakConfig(loss="plan-margin", explore=explore,
                                                    epsilon=0.0, **FAST))
        seen[explore] = int(res.buffer.visited().sum())
    assert seen["count"] > seen["pessimistic"] and seen["frontier"] > seen["pessimistic"]


def test_generators_are_seeded_and_validated():
    a, b = random_mdp(S=30, A=3, T=8, seed=4), random_mdp(S=30, A=3, T=8, seed=4)
    np.testing.assert_array_equal(a.dense_P(), b.dense_P())
    np.testing.assert_array_equal(a.R, b.R)
    assert not np.array_equal(a.R, random_mdp(S=30, A=3, T=8, seed=5).R)
    assert np.all(a.dense_P().max(axis=2) == 1.0)  # deterministic
    with pytest.raises(ValueError, match="S"):
        random_mdp(S=1)
    with pytest.raises(ValueError, match="jackpot_fraction"):
        random_mdp(jackpot_fraction=2.0)
    big = large_puddle_world()
    assert (big.S, big.T) == (256, 40) and backward_induction(big, 1.0).value(big) == -11.5
