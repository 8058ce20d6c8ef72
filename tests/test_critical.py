"""The critical discount (paper, Sec. 3): exact pieces versus the paper's number and a grid."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt.tabular.critical import (
    CriticalDiscount,
    Interval,
    critical_discount,
    value_polynomials,
)
from rt.tabular.mdp import MDP
from rt.tabular.solve import TIE_RTOL, evaluate
from tests.strategies import mdps


def four_state(r_a: float = 0.5, r_b: float = 0.0, r_c: float = 2.0) -> MDP:
    """Paper Sec. 3 figure: s -left-> a -> a, s -right-> b -> c; reward on arrival, T = 2."""
    s, a, b, c = range(4)
    nxt = np.array([[a, b], [a, a], [c, c], [c, c]])
    P = np.zeros((4, 2, 4))
    np.put_along_axis(P, nxt[..., None], 1.0, axis=2)
    r_sa = P @ np.array([0.0, r_a, r_b, r_c])
    return MDP.create(P, r_sa, 2, np.eye(4)[s], reward_kind="state_action")


def two_paths(x: tuple[float, ...], y: tuple[float, ...]) -> MDP:
    """Deterministic: from s0, action 0 earns the rewards x along a path, action 1 earns y."""
    T = len(x)
    S = 2 * T  # s0, x_1..x_{T-1}, y_1..y_{T-1}, end
    end = S - 1
    xs, ys = [0, *range(1, T), end], [0, *range(T, 2 * T - 1), end]
    nxt = np.full((S, 2), end)
    nxt[0] = xs[1], ys[1]
    r = np.zeros((S, 2))
    r[0] = x[0], y[0]
    for k in range(1, T):
        nxt[xs[k]], nxt[ys[k]] = xs[k + 1], ys[k + 1]
        r[xs[k]], r[ys[k]] = x[k], y[k]
    P = np.zeros((S, 2, S))
    np.put_along_axis(P, nxt[..., None], 1.0, axis=2)
    return MDP.create(P, r, T, np.eye(S)[0], reward_kind="state_action")


# ----------------------------------------------------------------------------- paper numbers
def test_four_state_gamma_crit_is_one_third_not_attained():
    res = critical_discount(four_state())
    assert abs(res.gamma_crit - 1 / 3) < 1e-12
    assert not res.gamma_crit_attained  # the tie at 1/3 admits "left", total 1 < 2
    assert len(res.good) == 1 and res.good[0].hi == 1.0 and res.good[0].hi_closed
    assert abs(res.blackwell - 1 / 3) < 1e-12 and not res.blackwell_attained
    assert res.v_star == pytest.approx(2.0)
    tie = res.piece_at(1 / 3)
    assert tie.total_range == pytest.approx((1.0, 2.0))
    assert tie.optimal_actions[0, 0].tolist() == [True, True]
    assert res.piece_at(0.2).total_range == pytest.approx((1.0, 1.0))
    assert not res.is_good(1 / 3) and res.is_good(1 / 3 + 1e-9) and not res.is_good(0.0)


@pytest.mark.parametrize("r_a, r_b, r_c", [(0.5, 0.0, 2.0), (1.0, 0.25, 3.0), (0.2, 0.1, 0.9)])
def test_four_state_closed_form(r_a, r_b, r_c):
    # left: (1 + g) r_a, right: r_b + g r_c  ->  right wins iff g > (r_a - r_b) / (r_c - r_a)
    res = critical_discount(four_state(r_a, r_b, r_c), over="all")
    assert res.gamma_crit == pytest.approx((r_a - r_b) / (r_c - r_a), abs=1e-12)


def test_good_set_need_not_be_an_interval():
    # Action 0 minus action 1 is 3 - 16 g + 16 g^2 = 16 (g - 1/4)(g - 3/4); totals 19 > 16.
    res = critical_discount(two_paths((3.0, 0.0, 16.0), (0.0, 16.0, 0.0)))
    assert [(iv.lo_closed, iv.hi_closed) for iv in res.good] == [(True, False), (False, True)]
    lo, hi = (np.array([[iv.lo, iv.hi] for iv in res.good])).T
    np.testing.assert_allclose(lo, [0.0, 0.75], atol=1e-12)
    np.testing.assert_allclose(hi, [0.25, 1.0], atol=1e-12)
    assert res.gamma_crit == 0.0 and res.gamma_crit_attained
    assert res.blackwell == pytest.approx(0.75, abs=1e-12) and not res.blackwell_attained
    assert res.is_good(0.1) and not res.is_good(0.5) and res.is_good(0.9)


def test_double_root_is_a_single_bad_point():
    # Action 0 minus action 1 is 1 - 4 g + 4 g^2 = 4 (g - 1/2)^2: a tie at g = 1/2 only.
    res = critical_discount(two_paths((1.0, 0.0, 4.0), (0.0, 4.0, 0.0)))
    assert len(res.good) == 2
    assert res.good[0].hi == pytest.approx(0.5, abs=1e-12) and not res.good[0].hi_closed
    assert res.good[1].lo == pytest.approx(0.5, abs=1e-12) and not res.good[1].lo_closed
    assert not res.is_good(0.5) and res.is_good(0.5 - 1e-9) and res.is_good(0.5 + 1e-9)


def test_triple_root_located_exactly():
    # Action 0 minus action 1 is 8 (g - 1/2)^3 = -1 + 6 g - 12 g^2 + 8 g^3 (totals 1 > 0).
    res = critical_discount(two_paths((0.0, 6.0, 0.0, 8.0), (1.0, 0.0, 12.0, 0.0)))
    assert len(res.good) == 1 and not res.gamma_crit_attained
    assert res.gamma_crit == pytest.approx(0.5, abs=1e-12)


def test_value_polynomials_match_evaluation():
    mdp = two_paths((3.0, 0.0, 16.0), (0.0, 16.0, 0.0))
    pol = np.ones((3, 6), dtype=np.int64)
    C_V, C_Q = value_polynomials(mdp, pol)
    assert C_V.shape == (4, 6, 4) and C_Q.shape == (3, 6, 2, 4)
    for g in (0.0, 0.3, 1.0):
        V = evaluate(mdp, pol, g)
        np.testing.assert_allclose(np.polynomial.polynomial.polyval(g, C_V.T).T, V, atol=1e-12)
    np.testing.assert_allclose(C_V[0, 0], [0.0, 16.0, 0.0, 0.0])


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="over"):
        critical_discount(four_state(), over="every")
    with pytest.raises(ValueError, match="T = 2 exceeds max_T = 1"):
        critical_discount(four_state(), max_T=1)
    with pytest.raises(ValueError, match="policy"):
        value_polynomials(four_state(), np.zeros((2, 4)))


# ----------------------------------------------------------------------------- grid oracle
GRID = np.linspace(0.0, 1.0, 2001)


def grid_oracle(mdp: MDP, gammas: np.ndarray, over: str):
    """Backward induction on a gamma grid (vectorized over gammas), independent of critical.py.

    Returns (good (G,) bool, ambiguous (G,) bool): ambiguous where some action gap is neither
    exactly 0 nor clearly positive (e.g. ``c gamma^3`` near 0, or equal values computed by
    different float sums), so the grid itself cannot tell a tie from a tiny gap.
    """
    P, G = mdp.dense_P(), gammas.size
    V = np.broadcast_to(mdp.R_T, (G, mdp.S)).copy()
    masks, ambiguous = [], np.zeros(G, dtype=bool)
    for t in range(mdp.T - 1, -1, -1):
        Q = mdp.R[t][None] + gammas[:, None, None] * np.einsum("sax,gx->gsa", P, V)
        gap = Q.max(axis=2, keepdims=True) - Q
        tol = TIE_RTOL * np.maximum(1.0, np.abs(Q).max(axis=2, keepdims=True))
        masks.append(gap <= tol)
        ambiguous |= np.any((gap > 0) & (gap < 1e-6 * np.maximum(1.0, np.abs(Q).max())),
                            axis=(1, 2))
        V = Q.max(axis=2)
    masks = masks[::-1]
    lo = np.broadcast_to(mdp.R_T, (G, mdp.S)).copy()
    for t in range(mdp.T - 1, -1, -1):
        q = mdp.R[t][None] + np.einsum("sax,gx->gsa", P, lo)
        lo = np.where(masks[t], q, np.inf).min(axis=2)
    v1 = V[-1] if gammas[-1] == 1.0 else None
    assert v1 is not None
    tol = TIE_RTOL * max(1.0, np.abs(v1).max())
    good = (lo @ mdp.mu >= mdp.mu @ v1 - tol) if over == "mu" else np.all(lo >= v1 - tol, axis=1)
    return good, ambiguous


def check_against_grid(res: CriticalDiscount, mdp: MDP, over: str) -> int:
    good, ambiguous = grid_oracle(mdp, GRID, over)
    exact = np.array([res.is_good(g) for g in GRID])
    bps = np.concatenate([[iv.lo, iv.hi] for iv in res.good] + [res.breakpoints])
    near = np.abs(GRID[:, None] - bps[None]).min(axis=1) <= 1e-9
    bad = (exact != good) & ~near & ~ambiguous
    assert not bad.any(), (
        f"grid disagrees at gamma = {GRID[bad][:5]}: exact {exact[bad][:5]}, grid {good[bad][:5]}; "
        f"good = {[str(iv) for iv in res.good]}"
    )
    return int(((exact != good) & (near | ambiguous)).sum()), int(ambiguous.sum())


@settings(max_examples=40)
@given(mdp=mdps(max_S=3, max_A=2, max_T=3), over=st.sampled_from(["mu", "all"]))
def test_agrees_with_grid_search(mdp, over):
    res = critical_discount(mdp, over=over)
    check_against_grid(res, mdp, over)
    # structure: pieces partition [0, 1]; good intervals are disjoint and increasing
    ivs = [p.interval for p in res.pieces]
    assert ivs[0].lo == 0.0 and ivs[0].lo_closed and ivs[-1].hi == 1.0 and ivs[-1].hi_closed
    for left, right in zip(ivs, ivs[1:], strict=False):
        assert left.hi == right.lo and left.hi_closed != right.lo_closed
    assert res.gamma_crit == res.good[0].lo and res.gamma_crit_attained == res.good[0].lo_closed
    assert all(a.hi <= b.lo for a, b in zip(res.good, res.good[1:], strict=False))
    # every piece's greedy policy is gamma-optimal inside it and has the stated total range
    for p in res.pieces:
        v1 = float(mdp.mu @ evaluate(mdp, p.policy, 1.0)[0])
        assert p.total_range[0] - 1e-9 <= v1 <= p.total_range[1] + 1e-9
        assert np.all(p.optimal_actions[np.arange(mdp.T)[:, None], np.arange(mdp.S), p.policy])


def random_mdp(seed: int) -> MDP:
    """Small MDPs with integer rewards and a single start: distractors (bad gammas) are common."""
    rng = np.random.default_rng(seed)
    S, A, T = rng.integers(2, 5), rng.integers(2, 4), rng.integers(2, 5)
    if rng.random() < 0.5:
        P = np.eye(S)[rng.integers(0, S, (S, A))]
    else:
        w = rng.choice([0.0, 0.0, 1.0, 2.0, 3.0], (S, A, S))
        w[..., 0] += w.sum(axis=2) == 0
        P = w / w.sum(axis=2, keepdims=True)
    r = rng.integers(-4, 5, (T, S, A)).astype(float)
    if rng.random() < 0.5:
        r[:] = r[0]
    return MDP.create(P, r, T, np.eye(S)[0], r_terminal=rng.integers(-4, 5, S).astype(float),
                      reward_kind="time_state_action")


@settings(max_examples=100)
@given(mdp=st.integers(0, 2**32 - 1).map(random_mdp), over=st.sampled_from(["mu", "all"]))
def test_agrees_with_grid_search_on_distractor_mdps(mdp, over):
    res = critical_discount(mdp, over=over)
    check_against_grid(res, mdp, over)


def test_interval_membership_and_str():
    iv = Interval(0.25, 0.5, True, False)
    assert 0.25 in iv and 0.5 not in iv and 0.3 in iv and 0.2 not in iv
    assert str(iv) == "[0.25, 0.5)" and str(Interval(0.5, 0.5, True, True)) == "{0.5}"
