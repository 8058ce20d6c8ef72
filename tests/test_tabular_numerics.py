"""Issue "Nothing lost and nothing silently wrong", tabular items: every input that used to give
a silent wrong answer (nan, a misread policy, a mismatched MDP, an unbounded allocation, a
solver banner) now gives a ``ValueError`` naming the field and value, or the right answer."""

from __future__ import annotations

import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rt.tabular.critical import CriticalPrecisionError, critical_discount
from rt.tabular.maxmargin import solve_logistic, solve_max_margin
from rt.tabular.mdp import MDP
from rt.tabular.solve import (
    backward_induction,
    evaluate,
    policy_value,
    total_reward_of_gamma_optimal,
    total_reward_range_of_gamma_optimal,
)
from tests.strategies import mdps


def stay(S: int = 2, A: int = 1) -> np.ndarray:
    P = np.zeros((S, A, S))
    P[..., 0] = 1.0
    return P


# ----------------------------------------------------------------------------- MDP.create
def test_huge_rewards_raise_an_overflow_error_instead_of_nan():
    mdp = MDP.create(stay(), np.array([1e308, 1e308]), 5)
    with pytest.raises(ValueError, match=r"values overflow float64: \|r\| \* T = 1e\+308 \* 5"):
        backward_induction(mdp, 1.0)
    with pytest.raises(ValueError, match="values overflow float64"):
        evaluate(mdp, np.zeros((5, 2), dtype=np.int64))
    with pytest.raises(ValueError, match="values overflow float64"):
        total_reward_range_of_gamma_optimal(mdp, 0.5)
    # the bound discounts: 1e307 per step is fine at gamma = 0 (one step), not at gamma = 1
    big = MDP.create(stay(), np.array([1e307, -1e307]), 5)
    assert backward_induction(big, 0.0).V[0].tolist() == [1e307, -1e307]
    with pytest.raises(ValueError, match=r"bounds \|V\| by 6e\+307 at gamma = 1\.0"):
        backward_induction(big, 1.0)


@pytest.mark.parametrize("atol", [float("nan"), -1.0, float("inf"), True, "1e-8"])
def test_atol_must_be_a_finite_number_at_least_zero(atol):
    P = stay()
    P[0, 0, 0] = 0.8  # a row summing to 0.8, accepted by atol = nan before
    with pytest.raises(ValueError, match=r"atol = .*expected a finite number >= 0"):
        MDP.create(P, np.zeros(2), 1, atol=atol)


def test_row_sums_off_by_less_than_six_digits_show_all_digits():
    P = stay()
    P[0, 0, 0] = 1 + 1e-9
    with pytest.raises(ValueError, match=r"P\[s=0, a=0\] sums to 1\.000000001, expected 1"):
        MDP.create(P, np.zeros(2), 1, atol=1e-12)


def test_sparse_P_with_no_states_is_rejected():
    with pytest.raises(ValueError, match=r"sparse P has shape \(0, 0\), expected .* S >= 1"):
        MDP.create(sp.csr_array((0, 0)), np.zeros(0), 1, n_actions=1)


@pytest.mark.parametrize("field", ["P", "r", "mu", "r_terminal"])
def test_complex_input_is_rejected_naming_the_field(field):
    args = dict(P=stay(), r=np.zeros(2), mu=np.array([0.5, 0.5]), r_terminal=np.zeros(2))
    args[field] = args[field].astype(complex)
    with pytest.raises(ValueError, match=f"^{field} has complex dtype complex128"):
        MDP.create(args["P"], args["r"], 1, args["mu"], r_terminal=args["r_terminal"])


def test_complex_sparse_P_is_rejected():
    P = sp.csr_array(stay().reshape(2, 2).astype(complex))
    with pytest.raises(ValueError, match="P has complex dtype"):
        MDP.create(P, np.zeros(2), 1, n_actions=1)


@pytest.mark.parametrize("gamma", [True, False, np.bool_(True)])
def test_bool_gamma_is_rejected(gamma):
    mdp = MDP.create(stay(), np.ones(2), 2)
    with pytest.raises(ValueError, match=r"gamma = (np\.)?(True|False)_? is a bool"):
        backward_induction(mdp, gamma)


# ----------------------------------------------------------------------------- policies
def square() -> MDP:
    """T = S = A = 2: a float (T, S) policy has the shape of (S, A) probabilities."""
    P = np.zeros((2, 2, 2))
    P[:, 0, 0] = P[:, 1, 1] = 1.0
    return MDP.create(P, np.array([[0.0, 1.0], [3.0, 0.0]]), 2, np.array([1.0, 0.0]),
                      reward_kind="state_action")


def test_float_policy_that_reads_as_actions_and_probabilities_is_ambiguous():
    mdp = square()
    pol = np.array([[1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match=r"ambiguous between \(T, S\) actions and \(S, A\)"):
        policy_value(mdp, pol)
    as_actions = policy_value(mdp, pol, kind="actions")
    assert as_actions == policy_value(mdp, pol.astype(np.int64)) == 1.0
    assert policy_value(mdp, pol, kind="probabilities") == 0.0  # pi(s0) = action 0, twice
    # genuine probabilities are not ambiguous: 0.5 is no action index
    assert policy_value(mdp, np.full((2, 2), 0.5)) == pytest.approx(1.5)


def test_policy_kind_is_validated():
    mdp = square()
    with pytest.raises(ValueError, match="kind = 'index'"):
        evaluate(mdp, np.zeros((2, 2), dtype=np.int64), kind="index")
    with pytest.raises(ValueError, match=r"policy\[0, 1\] = 0\.5, expected an integer action"):
        evaluate(mdp, np.array([[0.0, 0.5], [0.0, 0.0]]), kind="actions")
    with pytest.raises(ValueError, match="expected .* probabilities"):
        evaluate(mdp, np.zeros((2,), dtype=np.int64), kind="probabilities")


@settings(max_examples=30)
@given(mdp=mdps(max_S=3, max_A=3, max_T=3), seed=st.integers(0, 2**16))
def test_every_reading_of_a_policy_gives_the_same_value(mdp, seed):
    pol = np.random.default_rng(seed).integers(0, mdp.A, (mdp.T, mdp.S))
    one_hot = np.eye(mdp.A)[pol]  # (T, S, A)
    v = evaluate(mdp, pol, 0.7)
    np.testing.assert_array_equal(evaluate(mdp, pol.astype(float), 0.7, kind="actions"), v)
    np.testing.assert_allclose(evaluate(mdp, one_hot, 0.7), v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(evaluate(mdp, one_hot, 0.7, kind="probabilities"), v,
                               rtol=0, atol=1e-12)
    if mdp.T == mdp.S == mdp.A:  # a float (T, S) array is then also (S, A)-shaped
        with pytest.raises(ValueError, match="ambiguous"):
            evaluate(mdp, pol.astype(float), 0.7)
    else:
        with pytest.raises(ValueError, match="expected"):
            evaluate(mdp, pol.astype(float), 0.7)


# ----------------------------------------------------------------------------- MDP identity
def four_state() -> MDP:
    from rt.tabular.worlds import four_state_mdp

    return four_state_mdp()


def test_surrogate_with_other_dynamics_is_rejected_naming_what_differs():
    m = four_state()
    other_mu = MDP.create(m.P, np.zeros((4, 2)), m.T, np.full(4, 0.25), reward_kind="state_action")
    with pytest.raises(ValueError, match=r"surrogate differs from mdp: mu differs"):
        total_reward_of_gamma_optimal(m, 0.2, surrogate=other_mu)
    P2 = np.array(m.P)
    P2[0] = P2[0, ::-1]  # swap the actions of the start state
    other_P = MDP.create(P2, np.zeros((4, 2)), m.T, m.mu, reward_kind="state_action")
    with pytest.raises(ValueError, match=r"surrogate differs from mdp: P differs"):
        total_reward_of_gamma_optimal(m, 0.2, surrogate=other_P)
    with pytest.raises(ValueError, match=r"T = 3 \(expected 2\)"):
        total_reward_of_gamma_optimal(m, 0.2, surrogate=m.with_horizon(3))
    # the same dynamics, rebuilt as new arrays, are accepted
    same = MDP.create(np.array(m.P), np.zeros((4, 2)), m.T, np.array(m.mu),
                      reward_kind="state_action")
    assert total_reward_of_gamma_optimal(m, 0.2, surrogate=same) == 1.0


def test_solution_value_checks_the_mdp():
    m = four_state()
    sol = backward_induction(m, 0.5)
    assert sol.value() == sol.value(m) == pytest.approx(float(m.mu @ sol.V[0]))
    moved = MDP.create(m.P, m.R[0], m.T, np.full(4, 0.25), r_terminal=m.R_T,
                       reward_kind="state_action")
    with pytest.raises(ValueError, match="not the MDP this Solution solved: mu differs"):
        sol.value(moved)
    with pytest.raises(ValueError, match="R differs"):
        sol.value(m.with_reward(2 * m.R[0], reward_kind="state_action"))


# ----------------------------------------------------------------------------- memory guard
def test_huge_horizon_is_refused_before_allocating():
    mdp = MDP.create(stay(100, 4), np.zeros(100), 1).with_horizon(1_000_000)  # R: a view
    with pytest.raises(ValueError, match=r"backward induction with T = 1000000, S = 100, A = 4 "
                                         r"would allocate 4\.47 GiB"):
        backward_induction(mdp, 0.9)
    with pytest.raises(ValueError, match=r"policy evaluation with T = 1000000"):
        evaluate(mdp, np.zeros(100, dtype=np.int64))
    with pytest.raises(ValueError, match=r"max_bytes"):
        total_reward_range_of_gamma_optimal(mdp, 0.9)
    small = MDP.create(stay(3, 2), np.zeros(3), 4)
    with pytest.raises(ValueError, match="above max_bytes"):
        backward_induction(small, 0.5, max_bytes=100)
    assert backward_induction(small, 0.5, max_bytes=None).V.shape == (5, 3)


# ----------------------------------------------------------------------------- max margin
def test_nan_fixed_values_are_rejected():
    D = np.array([[1.0, 0.0]])
    with pytest.raises(ValueError, match=r"fixed_values\[1\] is nan, expected a finite number"):
        solve_max_margin(D, fixed_mask=np.array([False, True]),
                         fixed_values=np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match=r"fixed_values\[0\] is inf"):
        solve_max_margin(D, fixed_mask=np.array([True, False]),
                         fixed_values=np.array([np.inf, 0.0]))


@pytest.mark.parametrize("field", ["D", "w0", "c"])
def test_logistic_rejects_non_finite_data(field):
    args = dict(D=np.array([[1.0, -1.0], [0.5, 2.0]]), w0=np.zeros(2), c=np.zeros(2))
    args[field] = args[field].copy()
    args[field].flat[1] = np.nan
    with pytest.raises(ValueError, match=rf"^{field}\[.*\] is nan, expected a finite number"):
        solve_logistic(args["D"], w0=args["w0"], c=args["c"])


def test_max_margin_rejects_non_finite_rows():
    with pytest.raises(ValueError, match=r"D\[0, 1\] is inf"):
        solve_max_margin(np.array([[1.0, np.inf]]))


def test_highs_prints_nothing_on_stdout(capfd):
    # The banner is printed once per process, so check a fresh one as well as this one.
    code = ("import numpy as np\n"
            "from rt.tabular.maxmargin import solve_max_margin\n"
            "w, info = solve_max_margin(np.array([[1.0, -1.0], [1.0, 0.5]]))\n"
            "print('margin', round(info['margin'], 6))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out == "margin 1.0\n"
    w, info = solve_max_margin(np.array([[1.0, -1.0], [1.0, 0.5]]))
    assert info["margin"] == pytest.approx(1.0)
    assert capfd.readouterr().out == ""


# ----------------------------------------------------------------------------- critical
def exact_good(mdp: MDP, gamma: float, over: str = "mu") -> bool:
    """Independent oracle: exact rational backward induction at the rational ``gamma``.

    Optimal actions are the exact maximisers; gamma is good iff the least total reward over
    the policies choosing among them equals the optimal total reward (from mu, or from every
    state for ``over="all"``).
    """
    g = Fraction(gamma)
    S, A, T = mdp.S, mdp.A, mdp.T
    Pd = mdp.dense_P()
    nxt = [[[(s2, Fraction(float(Pd[s, a, s2]))) for s2 in np.flatnonzero(Pd[s, a])]
            for a in range(A)] for s in range(S)]
    R = [[[Fraction(float(mdp.R[t, s, a])) for a in range(A)] for s in range(S)]
         for t in range(T)]
    RT = [Fraction(float(x)) for x in mdp.R_T]

    def ev(v: list, s: int, a: int) -> Fraction:
        return sum((p * v[s2] for s2, p in nxt[s][a]), Fraction(0))

    V, allowed = RT, [None] * T
    for t in range(T - 1, -1, -1):
        Q = [[R[t][s][a] + g * ev(V, s, a) for a in range(A)] for s in range(S)]
        V = [max(q) for q in Q]
        allowed[t] = [[Q[s][a] == V[s] for a in range(A)] for s in range(S)]
    lo, v1 = list(RT), list(RT)
    for t in range(T - 1, -1, -1):
        lo = [min(R[t][s][a] + ev(lo, s, a) for a in range(A) if allowed[t][s][a])
              for s in range(S)]
        v1 = [max(R[t][s][a] + ev(v1, s, a) for a in range(A)) for s in range(S)]
    if over == "all":
        return lo == v1
    mu = [Fraction(float(x)) for x in mdp.mu]
    return sum(m * x for m, x in zip(mu, lo, strict=True)) == sum(
        m * x for m, x in zip(mu, v1, strict=True))


def check_against_exact(mdp: MDP, over: str = "mu") -> int:
    """Every open piece's claim at points on both sides of its breakpoints (kept 1e-12 away,
    the documented breakpoint resolution ROOT_SNAP) against :func:`exact_good`."""
    try:
        res = critical_discount(mdp, over=over)
    except CriticalPrecisionError as exc:  # documented: says what to do
        assert "smaller horizon T" in str(exc)
        return 0
    checked = 0
    for p in res.pieces:
        lo, hi = p.interval.lo, p.interval.hi
        if lo == hi:
            continue
        pts = [lo + (hi - lo) * f for f in (0.25, 0.5, 0.75)]
        if hi - lo > 4e-12:
            pts += [lo + 1e-12, hi - 1e-12]
        for g in pts:
            assert exact_good(mdp, g, over) == p.good, (
                f"piece {p.interval} claims good = {p.good}, exact at gamma = {g!r} says not")
            checked += 1
    return checked


def issue_mdp(T: int) -> MDP:
    nxt = np.array([[0, 2], [3, 0], [1, 1], [1, 0]])
    P = np.zeros((4, 2, 4))
    np.put_along_axis(P, nxt[..., None], 1.0, axis=2)
    r = np.array([[0.0, -1.0], [2.0, 0.0], [1.0, -1.0], [2.0, 1.0]])
    return MDP.create(P, r, T, np.eye(4)[0], reward_kind="state_action")


@pytest.mark.parametrize("T", [20, 26, 27, 40, 64])
def test_critical_discount_exact_for_breakpoints_accumulating_at_sqrt2_minus_1(T):
    # Breakpoints approach sqrt(2) - 1 geometrically; from T = 27 the old code raised
    # "no stable gamma-optimal policy found", and at T = 26 it silently called good pieces bad.
    mdp = issue_mdp(T)
    res = critical_discount(mdp)
    assert check_against_exact(mdp) >= 3 * (len(res.pieces) // 2)
    assert np.sqrt(2) - 1 - 1e-15 <= res.gamma_crit < 0.4143
    assert exact_good(mdp, res.gamma_crit + 1e-12) and not exact_good(mdp, 0.41421356)


def random_large_T(seed: int) -> MDP:
    """Deterministic dynamics and integer rewards, T in 20..64 (the issue's setting).

    Deterministic, so that the value polynomials have small integer coefficients and the
    float MDP *is* the exact one: with probabilities such as 0.4 the exact oracle would
    also see differences of 1e-17 that the float tie conventions (T1.6) call ties.
    """
    rng = np.random.default_rng(seed)
    S, A, T = int(rng.integers(2, 6)), int(rng.integers(2, 4)), int(rng.integers(20, 65))
    P = np.eye(S)[rng.integers(0, S, (S, A))]
    r = rng.integers(-3, 4, (S, A)).astype(float)
    return MDP.create(P, r, T, np.eye(S)[0], r_terminal=rng.integers(-3, 4, S).astype(float),
                      reward_kind="state_action")


@settings(max_examples=6, deadline=None)
@given(mdp=st.integers(0, 2**32 - 1).map(random_large_T), over=st.sampled_from(["mu", "all"]))
@example(mdp=random_large_T(18), over="all")  # old code: a bad piece claimed good, silently
@example(mdp=random_large_T(14), over="mu")  # old code: "no stable gamma-optimal policy found"
def test_critical_discount_large_T_against_exact_arithmetic(mdp, over):
    check_against_exact(mdp, over)


def test_a_ragged_P_is_named():
    """numpy's 'inhomogeneous shape' message used to be raised without naming P."""
    from rt.tabular.mdp import MDP

    with pytest.raises(ValueError, match="P is ragged"):
        MDP.create(P=[[[1, 0], [0, 1]], [[1, 0]]], r=[[0, 0], [0, 0]], T=2, mu=[1, 0])
