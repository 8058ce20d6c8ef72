"""The gamma = 0 Proposition: max-margin LPs on the paper's three trajectories (few solves)."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rt.tabular import counterexample as ce

GAMMAS = [0.0, 1e-3, 1e-2, 0.1, 0.5, 0.9, 1.0]


def test_paper_order_and_pairs():
    tot = ce.total_rewards()
    np.testing.assert_array_equal(tot, [2.0, -1.0, 1.0])  # tau_1 > tau_3 > tau_2
    assert {tuple(p) for p in ce.ranked_pairs(tot)} == {(0, 1), (0, 2), (2, 1)}


@given(arrays(np.float64, (3, 5), elements=st.floats(-10, 10)))
def test_at_gamma_zero_every_reward_ties_tau1_and_tau2(r_tilde):
    """The proof's argument, for every r~(s, t): U(tau_1) = U(tau_2) at gamma = 0 (and with A
    counted at t = 0, all three utilities equal r~(A, 0))."""
    u = ce.utilities(r_tilde, 0.0)
    assert u[0] == u[1] == u[2] == r_tilde[0, 0]
    u_paper = ce.utilities(r_tilde, 0.0, include_start=False)
    assert u_paper[0] == u_paper[1]


@pytest.mark.parametrize("include_start", [True, False])
@pytest.mark.parametrize("gamma", GAMMAS)
def test_box_margin_has_closed_form(gamma, include_start):
    """|r~| <= 1: margin gamma^2 (A at t = 0), gamma (the proof's indexing); 0 at gamma = 0."""
    res = ce.proposition_margin(gamma, include_start=include_start)
    expected = gamma**2 if include_start else gamma
    assert ce.closed_form_margin(gamma, "r", include_start) == expected
    assert res.margin == pytest.approx(expected, rel=1e-6, abs=1e-12)
    # The returned r~ is in the box and realises the margin on every ranked pair.
    assert np.abs(res.r_tilde).max() <= 1 + 1e-9
    U = ce.utilities(res.r_tilde, gamma, include_start)
    np.testing.assert_allclose(U, res.utilities)
    assert U[0] - U[2] >= expected - 1e-9 and U[2] - U[1] >= expected - 1e-9
    # Upper bound, independently: (U1 - U3) + (U3 - U2) = gamma^d (r~_C - r~_D) <= 2 gamma^d.
    d = 2 if include_start else 1
    assert (U[0] - U[2]) + (U[2] - U[1]) <= 2 * gamma**d + 1e-12


@pytest.mark.parametrize("gamma", GAMMAS)
def test_u_substitution_margin_is_one_for_every_positive_gamma(gamma):
    res = ce.proposition_margin(gamma, parametrization="u")
    assert res.margin == pytest.approx(ce.closed_form_margin(gamma, "u"), abs=1e-9)
    if gamma > 0:  # r~ = u / gamma^t ranks the trajectories strictly, with margin 1
        np.testing.assert_allclose(res.u, res.r_tilde * gamma ** np.arange(3)[:, None], atol=1e-9)
        U = ce.utilities(res.r_tilde, gamma)
        assert U[0] - U[2] >= 1 - 1e-6 and U[2] - U[1] >= 1 - 1e-6
    else:
        np.testing.assert_array_equal(res.u[1:], 0.0)


@pytest.mark.parametrize("gamma", [0.0, 1e-3, 0.5, 1.0])
def test_stationary_reward_has_the_same_margin(gamma):
    """Every state of the three trajectories is visited at a single time, so r~(s) does as well
    as r~(s, t) here."""
    res = ce.proposition_margin(gamma, reward="stationary")
    assert res.r_tilde.shape == (5,)
    assert res.margin == pytest.approx(gamma**2, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize(
    ("reward", "parametrization"), [("time", "r"), ("time", "u"), ("stationary", "r")]
)
def test_strict_order_infeasible_exactly_at_gamma_zero(reward, parametrization):
    kw = {"reward": reward, "parametrization": parametrization}
    assert not ce.strict_order_feasible(0.0, **kw)
    assert not ce.strict_order_feasible(0.0, include_start=False, **kw)
    assert ce.strict_order_feasible(1e-3, **kw)
    assert ce.strict_order_feasible(1.0, **kw)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="parametrization = 'v'"):
        ce.proposition_margin(0.5, parametrization="v")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="needs reward = 'time'"):
        ce.proposition_margin(0.5, reward="stationary", parametrization="u")
    with pytest.raises(ValueError, match="bound = 0"):
        ce.proposition_margin(0.5, bound=0)
    with pytest.raises(ValueError, match="gamma = -0.1"):
        ce.proposition_margin(-0.1)
    with pytest.raises(ValueError, match=r"r_tilde has shape \(2,\)"):
        ce.utilities(np.zeros(2), 0.5)


def test_non_optimal_status_becomes_solver_failure(monkeypatch):
    def fake_solve(self, *args, **kwargs):
        self._status = cp.USER_LIMIT

    monkeypatch.setattr(cp.Problem, "solve", fake_solve)
    with pytest.raises(ce.PropositionLPFailure, match="status 'user_limit'"):
        ce.proposition_margin(0.5)
    with pytest.raises(ce.PropositionLPFailure, match="status 'user_limit'"):
        ce.strict_order_feasible(0.5)


def test_theory_command_passes_its_checks(capsys):
    from rt.tabular.commands import theory

    assert theory.run(theory.Config(gamma=(0.0, 0.5), n_perturbations=2)) == 0
    out = capsys.readouterr().out
    assert "all checks passed" in out and "FAIL" not in out
    assert "infeasible" in out and "VIOLATED" in out  # gamma = 0 row; the pinned counterexample


def test_renamed_lp_does_not_shadow_maxmargin():
    """The Proposition's LP is an independent check of rt.tabular.maxmargin: its own names,
    none of maxmargin's public names in its namespace."""
    from rt.tabular import maxmargin

    shared = {n for n in vars(ce) if not n.startswith("_")} & set(vars(maxmargin))
    assert not shared & {"max_margin", "MarginResult", "SolverFailure"}
    for old in ("max_margin", "MarginResult", "SolverFailure"):
        assert not hasattr(ce, old)
