"""The exact existence LP for a stationary r~ (rt.tabular.existence).

The checks here are independent of the module's own: backward induction written out below,
a second LP (scipy's linprog) built from the value matrices ``V^pi = M r~``, and random r~.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

import rt.tabular.existence as ex
from rt.cli import main
from rt.tabular.existence import (
    ExistenceCheckError,
    ExistenceError,
    existence_set,
    stationary_reward_exists,
)
from rt.tabular.mdp import MDP
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.worlds import make_world
from tests.strategies import mdps

small_gammas = st.sampled_from([0.0, 0.2, 0.5, 0.8, 0.95])


# ------------------------------------------------------------------ independent helpers
def _bi_Q(mdp: MDP, r: np.ndarray, gamma: float) -> np.ndarray:
    """Q~* (T, S, A) of the state reward r (S,) (terminal r(s_T) included), written out."""
    P = mdp.dense_P()
    V = r.astype(float).copy()
    Q = np.empty((mdp.T, mdp.S, mdp.A))
    for t in range(mdp.T - 1, -1, -1):
        Q[t] = r[:, None] + gamma * P @ V
        V = Q[t].max(axis=1)
    return Q


def _reach(mdp: MDP, pi: np.ndarray) -> np.ndarray:
    P = mdp.dense_P()
    out = np.zeros((mdp.T, mdp.S), bool)
    d = mdp.mu.copy()
    for t in range(mdp.T):
        out[t] = d > 0
        d = np.einsum("s,sk->k", d, P[np.arange(mdp.S), pi[t]])
    return out


def _rows(mdp: MDP, pi: np.ndarray, where: np.ndarray) -> np.ndarray:
    """(T, S, A) the (t, s, a) to separate: a != pi, not identical (same P row and reward)."""
    P = mdp.dense_P()
    out = np.zeros((mdp.T, mdp.S, mdp.A), bool)
    for t in range(mdp.T):
        for s in range(mdp.S):
            if not where[t, s]:
                continue
            b = pi[t, s]
            for a in range(mdp.A):
                same = np.array_equal(P[s, a], P[s, b]) and mdp.R[t, s, a] == mdp.R[t, s, b]
                out[t, s, a] = a != b and not same
    return out


def _margin(mdp, r, gamma, pi, rows) -> float:
    Q = _bi_Q(mdp, r, gamma)
    gap = np.take_along_axis(Q, pi[:, :, None], 2) - Q
    return float(gap[rows].min()) if rows.any() else np.inf


def _linprog_all(mdp: MDP, gamma: float, pi: np.ndarray) -> float:
    """max m s.t. gamma (P[s, pi] - P[s, a]) M_{t+1} r >= m at every (t, s), |r| <= 1."""
    P = mdp.dense_P()
    S = mdp.S
    M = [None] * (mdp.T + 1)
    M[mdp.T] = np.eye(S)
    for t in range(mdp.T - 1, -1, -1):
        M[t] = np.eye(S) + gamma * P[np.arange(S), pi[t]] @ M[t + 1]
    rows = _rows(mdp, pi, np.ones((mdp.T, S), bool))
    A_ub = []
    for t, s, a in zip(*np.nonzero(rows), strict=True):
        A_ub.append(np.append(-gamma * (P[s, pi[t, s]] - P[s, a]) @ M[t + 1], 1.0))
    if not A_ub:
        return np.inf
    c = np.zeros(S + 1)
    c[-1] = -1.0
    res = scipy.optimize.linprog(c, A_ub=np.array(A_ub), b_ub=np.zeros(len(A_ub)),
                                 bounds=[(-1, 1)] * S + [(None, None)], method="highs")
    assert res.status == 0, res.message
    return float(res.x[-1])


# ------------------------------------------------------------------ (a) exact check
@settings(max_examples=40)
@given(mdp=mdps(max_S=3, max_A=2, max_T=3), gamma=small_gammas,
       states=st.sampled_from(["reachable", "all"]))
def test_positive_answer_is_optimal_by_backward_induction(mdp, gamma, states):
    res = stationary_reward_exists(mdp, gamma, states=states)
    pi = backward_induction(mdp, 1.0).policy
    where = _reach(mdp, pi) if states == "reachable" else np.ones((mdp.T, mdp.S), bool)
    rows = _rows(mdp, pi, where)
    assert res.n_constraints == int(rows.sum())
    if not res.exists:
        assert res.r_tilde is None and res.B_min == np.inf
        return
    r = res.r_tilde
    assert r.shape == (mdp.S,)
    if rows.any():
        assert _margin(mdp, r, gamma, pi, rows) == pytest.approx(1.0, rel=1e-5)
    # the gamma-agent planning with r~ earns the optimal total reward
    agent = backward_induction(mdp.with_reward(r, reward_kind="state"), gamma).policy
    v_star = backward_induction(mdp, 1.0).value()
    assert policy_value(mdp, agent, 1.0) == pytest.approx(v_star, abs=1e-9)
    assert res.verified


# ------------------------------------------------------------------ (b) oracles
@settings(max_examples=30)
@given(mdp=mdps(max_S=3, max_A=2, max_T=3), gamma=small_gammas)
def test_all_states_agrees_with_linprog(mdp, gamma):
    pi = backward_induction(mdp, 1.0).policy
    res = stationary_reward_exists(mdp, gamma, states="all")
    m = _linprog_all(mdp, gamma, pi)
    if np.isinf(m):
        assert res.status == "trivial" and res.exists
        return
    assert res.exists == (m > ex.MARGIN_TOL)
    assert res.margin == pytest.approx(max(m, 0.0), abs=1e-7)
    # reachable is weaker: its margin is at least as large
    assert stationary_reward_exists(mdp, gamma).margin >= res.margin - 1e-7


@settings(max_examples=30)
@given(mdp=mdps(max_S=3, max_A=2, max_T=3), gamma=small_gammas,
       states=st.sampled_from(["reachable", "all"]), seed=st.integers(0, 2**16))
def test_random_r_tilde_never_beats_the_lp(mdp, gamma, states, seed):
    res = stationary_reward_exists(mdp, gamma, states=states)
    pi = backward_induction(mdp, 1.0).policy
    where = _reach(mdp, pi) if states == "reachable" else np.ones((mdp.T, mdp.S), bool)
    rows = _rows(mdp, pi, where)
    if not rows.any():
        return
    rng = np.random.default_rng(seed)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * mdp.S)).reshape(mdp.S, -1).T
    for r in np.vstack([corners, rng.uniform(-1, 1, (100, mdp.S))]):
        m = _margin(mdp, r / np.abs(r).max(), gamma, pi, rows)
        assert m <= res.margin + 1e-7  # the LP's margin is the maximum over |r~| <= 1
        if not res.exists:
            assert m <= ex.MARGIN_TOL  # no separating r~ when the LP says none exists


# ------------------------------------------------------------------ (c) gamma = 0
@pytest.mark.parametrize("world", ["four-state", "chain", "puddle"])
def test_gamma_zero_is_infeasible_for_state_rewards(world):
    mdp = make_world(world)
    for states in ("reachable", "all"):
        res = stationary_reward_exists(mdp, 0.0, states=states)
        assert res.n_constraints > 0 and not res.exists and res.status == "optimal"
        assert res.margin == 0.0 and res.B_min == np.inf and res.r_tilde is None


@settings(max_examples=30)
@given(mdp=mdps(max_S=3, max_A=2, max_T=3))
def test_gamma_zero_never_exists_with_rows(mdp):
    res = stationary_reward_exists(mdp, 0.0)
    assert res.exists == (res.n_constraints == 0)


def test_state_action_variant_separates_at_gamma_zero():
    res = stationary_reward_exists(make_world("four-state"), 0.0, form="state_action")
    assert res.exists and res.r_tilde.shape == (4, 2) and res.verified


# ------------------------------------------------------------------ (d) B_min
def test_four_state_closed_form_and_scaling():
    # reachable: only t = 0 at s; gap gamma (r(b) + gamma r(c) - (1 + gamma) r(a)) <= 2 gamma
    # (1 + gamma) with |r~| <= 1, so B_min = 1 / (2 gamma (1 + gamma)) for every gamma > 0
    mdp = make_world("four-state")
    for g in (0.05, 0.2, 1 / 3, 0.9):
        res = stationary_reward_exists(mdp, g)
        assert res.exists and res.margin == pytest.approx(2 * g * (1 + g), rel=1e-7)
        assert res.B_min == pytest.approx(1 / (2 * g * (1 + g)), rel=1e-7)


@pytest.mark.parametrize("world", ["four-state", "chain", "puddle"])
@pytest.mark.parametrize("gamma", [0.1, 0.5])  # below gamma_crit of puddle and four-state
def test_returned_r_tilde_has_margin_one_in_box_B_min(world, gamma):
    mdp = make_world(world)
    pi = backward_induction(mdp, 1.0).policy
    rows = _rows(mdp, pi, _reach(mdp, pi))
    res = stationary_reward_exists(mdp, gamma, bound=30.0)
    assert res.exists and res.verified
    assert np.abs(res.r_tilde).max() == pytest.approx(res.B_min, rel=1e-9)
    assert _margin(mdp, res.r_tilde, gamma, pi, rows) == pytest.approx(1.0, rel=1e-6)
    agent = backward_induction(mdp.with_reward(res.r_tilde, reward_kind="state"), gamma).policy
    assert policy_value(mdp, agent, 1.0) == pytest.approx(res.v_star, abs=1e-9)
    assert res.within_bound is True
    small = stationary_reward_exists(mdp, gamma, bound=0.99 * res.B_min)
    assert small.within_bound is False and small.exists  # a box too small is a flag


def test_existence_set_and_all_states_on_puddle():
    mdp = make_world("puddle")
    out = existence_set(mdp, [0.0, 0.3, 0.9])
    assert [r.exists for r in out] == [False, True, True]
    assert out[1].B_min > out[2].B_min
    # pi* fixed at every (t, s): no stationary r~ separates it from every other action
    assert not stationary_reward_exists(mdp, 0.9, states="all").exists
    assert stationary_reward_exists(mdp, 0.9, states="all", separate="suboptimal").exists


# ------------------------------------------------------------------ (e) bad input
def test_bad_input_names_the_field():
    mdp = make_world("four-state")
    for g in (1.0, -0.1, float("nan"), True):
        with pytest.raises(ValueError, match="gamma"):
            stationary_reward_exists(mdp, g)
    with pytest.raises(ValueError, match="policy has shape"):
        stationary_reward_exists(mdp, 0.5, np.zeros((3, 4), dtype=int))
    with pytest.raises(ValueError, match="not total-reward optimal"):
        stationary_reward_exists(mdp, 0.5, np.zeros((2, 4), dtype=int))  # left: total 1 < 2
    with pytest.raises(ValueError, match=r"policy\[t=0, s=0\] = 5"):
        stationary_reward_exists(mdp, 0.5, np.full((2, 4), 5))
    for kw, name in (({"states": "some"}, "states"), ({"form": "x"}, "form"),
                     ({"margin_tol": -1.0}, "margin_tol"), ({"bound": 0.0}, "bound"),
                     ({"bound": float("inf")}, "bound"), ({"separate": "x"}, "separate"),
                     ({"separate": "suboptimal"}, "separate")):
        with pytest.raises(ValueError, match=name):
            stationary_reward_exists(mdp, 0.5, **kw)
    with pytest.raises(ValueError, match="gammas is empty"):
        existence_set(mdp, [])


def test_solver_failure_and_inconsistent_answer_raise(monkeypatch):
    mdp = make_world("four-state")

    def fail(self, *a, **k):
        raise cp.error.SolverError("boom")

    with monkeypatch.context() as m:
        m.setattr(cp.Problem, "solve", fail)
        with pytest.raises(ExistenceError,
                           match="solver HIGHS returned status 'solver_error'.*boom"):
            stationary_reward_exists(mdp, 0.5)
    with monkeypatch.context() as m:
        m.setattr(ex, "exact_margin", lambda *a, **k: (-1.0, None))
        with pytest.raises(ExistenceCheckError, match="inconsistent"):
            stationary_reward_exists(mdp, 0.5)


def test_trivial_single_action():
    P = np.ones((1, 1, 1))
    res = stationary_reward_exists(MDP.create(P, np.zeros(1), 2), 0.3)
    assert res.status == "trivial" and res.exists and res.B_min == 0.0


def test_cli(capsys):
    assert main(["tabular", "existence", "--world", "four-state", "--gammas", "0", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "gamma_crit = 0.333333333333333" in out and "exists at gamma in {0.5}" in out
