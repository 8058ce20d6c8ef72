"""The paper's worlds: geometry, dynamics, and the numbers of Sec. 3 and Sec. 5.1, by exact
computation (backward induction) against closed forms and brute-force constructions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.polynomial import polynomial as npoly
from scipy.optimize import brentq

from rt.tabular.solve import (
    backward_induction,
    policy_value,
    total_reward_of_gamma_optimal,
    total_reward_range_of_gamma_optimal,
)
from rt.tabular.worlds import (
    CHAIN_ACTIONS,
    FOUR_STATE_ACTIONS,
    GRID_ACTIONS,
    GridSpec,
    authors_puddle_grid,
    chain_mdp,
    four_state_mdp,
    get_world,
    grid_world,
    paper_puddle_grid,
    puddle_world,
    puddle_world_authors,
)

ALL_WORLDS = {
    "four-state": four_state_mdp(),
    "chain": chain_mdp(6, 10),
    "chain-sparse-slip": chain_mdp(6, 10, step_reward=0.0, goal_reward=1.0, slip=0.3),
    "puddle": puddle_world(),
    "puddle-slip": puddle_world(slip=0.2),
    "puddle-authors": puddle_world_authors(),
}


def follow(mdp, policy):
    """States and actions of a deterministic MDP under a (T, S) policy from its start state."""
    P = mdp.dense_P()
    s = int(np.argmax(mdp.mu))
    states, actions = [s], []
    for t in range(mdp.T):
        a = int(policy[t, s])
        s = int(np.argmax(P[s, a]))
        actions.append(a)
        states.append(s)
    return states, actions


def path_polynomial_root(coef_a, coef_b):
    """The root in (0, 1) of sum_t (a_t - b_t) gamma^t (exactly one in the cases used)."""
    roots = npoly.polyroots(np.asarray(coef_a) - np.asarray(coef_b))
    real = [r.real for r in roots if abs(r.imag) < 1e-10 and 0 < r.real < 1]
    assert len(real) == 1, real
    f = lambda g: npoly.polyval(g, np.asarray(coef_a) - np.asarray(coef_b))  # noqa: E731
    return brentq(f, real[0] - 1e-6, real[0] + 1e-6, xtol=1e-15)


# ---------------------------------------------------------------------------------- dynamics
@pytest.mark.parametrize("name", list(ALL_WORLDS))
def test_kernel_rows_sum_to_one_and_terminals_absorb(name):
    mdp = ALL_WORLDS[name]
    P = mdp.dense_P()
    assert (P >= 0).all()
    np.testing.assert_allclose(P.sum(axis=2), 1.0, atol=1e-12)
    for s in np.flatnonzero(mdp.terminal):
        np.testing.assert_array_equal(P[s, :, s], 1.0)
        np.testing.assert_array_equal(mdp.R[:, s, :], mdp.R[:, s, :1].repeat(mdp.A, axis=1))
    np.testing.assert_allclose(mdp.mu.sum(), 1.0)


def _brute_force_grid_kernel(grid: GridSpec, slip: float) -> np.ndarray:
    moves = {"up": (0, 1), "down": (0, -1), "left": (-1, 0), "right": (1, 0)}
    P = np.zeros((grid.S, 4, grid.S))
    for s in range(grid.S):
        x, y = grid.xy_of(s)
        for a in range(len(GRID_ACTIONS)):
            for b, other in enumerate(GRID_ACTIONS):
                p = (1 - slip) * (a == b) + slip / 4
                if (x, y) in grid.goal:
                    P[s, a, s] += p
                    continue
                dx, dy = moves[other]
                nx, ny = x + dx, y + dy
                if not (0 <= nx < grid.width and 0 <= ny < grid.height):
                    nx, ny = x, y
                P[s, a, grid.state_of(nx, ny)] += p
    return P


@pytest.mark.parametrize(
    "grid", [paper_puddle_grid(), authors_puddle_grid(), paper_puddle_grid(3, 2, (1, 1), (0, 0))]
)
@pytest.mark.parametrize("slip", [0.0, 0.3])
def test_grid_kernel_matches_brute_force(grid, slip):
    np.testing.assert_allclose(grid.transitions(slip), _brute_force_grid_kernel(grid, slip))


def test_grid_spec_coordinates():
    g = paper_puddle_grid()
    assert (g.width, g.height, g.S, g.start, g.start_state) == (8, 8, 64, (0, 0), 0)
    assert g.goal == tuple((7, y) for y in range(8))
    assert g.puddle == tuple((x, y) for x in range(2, 5) for y in range(1, 4))
    for s in range(g.S):
        assert g.state_of(*g.xy_of(s)) == s
    img = g.to_grid(np.arange(g.S))
    assert img.shape == (8, 8)
    assert img[1, 3] == g.state_of(3, 1)  # [y, x]
    assert g.to_grid(g.puddle_mask)[1:4, 2:5].all() and g.to_grid(g.puddle_mask).sum() == 9
    assert g.to_grid(g.goal_mask)[:, 7].all() and g.goal_mask.sum() == 8
    assert g.distance_from_start()[g.state_of(3, 2)] == 5
    a = authors_puddle_grid()
    assert a.goal == tuple((x, 5) for x in range(6))
    assert a.puddle == tuple((x, y) for x in range(1, 4) for y in range(0, 3))


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: GridSpec(4, 4, (0, 0), ((4, 0),)), "goal cell"),
        (lambda: GridSpec(4, 4, (0, 0), ()), "goal"),
        (lambda: GridSpec(4, 4, (3, 0), ((3, 0),)), "start"),
        (lambda: GridSpec(4, 4, (0, 0), ((3, 0),), ((3, 0),)), "both a goal and a puddle"),
        (lambda: GridSpec(0, 4, (0, 0), ((3, 0),)), "width"),
        (lambda: paper_puddle_grid().state_of(8, 0), "outside"),
        (lambda: paper_puddle_grid().xy_of(64), "s = 64"),
        (lambda: paper_puddle_grid(puddle_x=(4, 2)), "empty"),
        (lambda: puddle_world(slip=1.5), "slip"),
        (lambda: puddle_world(r_puddle=float("nan")), "r_puddle"),
        (lambda: puddle_world(T=0), "T = 0"),
        (lambda: puddle_world(reward_timing="exit"), "reward_timing"),
        (lambda: chain_mdp(1, 5), "N = 1"),
        (lambda: chain_mdp(5, 5, slip=-0.1), "slip"),
        (lambda: four_state_mdp(r_c=float("inf")), "r_c"),
    ],
)
def test_bad_input_raises_value_error_naming_the_field(build, match):
    with pytest.raises(ValueError, match=match):
        build()


# ---------------------------------------------------------------------------------- puddle world
def test_paper_puddle_world_numbers():
    mdp = puddle_world()
    sol = backward_induction(mdp, 1.0)
    assert sol.value(mdp) == -6.5
    # the optimal path: 8 moves, three puddle cells, two ordinary cells, then the right wall
    states, _ = follow(mdp, sol.policy)
    g = paper_puddle_grid()
    k = next(i for i, s in enumerate(states) if g.goal_mask[s])
    assert k == 8
    kinds = ["P" if g.puddle_mask[s] else "." for s in states[:k]]
    assert "".join(kinds) == "...PPP.."
    # below gamma_crit: enter the puddle at t = 3 and stay there: -3 - 16 * 0.5 = -11
    for gamma in [0.002, 0.01, 0.1, 0.3, 0.5, 0.7, 0.711]:
        assert total_reward_range_of_gamma_optimal(mdp, gamma) == (-11.0, -11.0), gamma
    # below ~1.5e-3 the gap 0.5 gamma^3 falls under the 1e-9 tie tolerance: spurious ties
    assert total_reward_range_of_gamma_optimal(mdp, 1e-3) == (-19.0, -11.0)
    states, _ = follow(mdp, backward_induction(mdp, 0.5).policy)
    assert not g.puddle_mask[states[:3]].any() and g.puddle_mask[states[3:]].all()
    for gamma in [0.712, 0.8, 0.9, 0.99, 1.0]:
        assert total_reward_range_of_gamma_optimal(mdp, gamma) == (-6.5, -6.5), gamma


def test_paper_puddle_world_gamma_crit_is_the_root_of_the_path_difference():
    # value of the best path (3 ordinary, 3 puddle, 2 ordinary, goal) minus the staying path
    best = [-1.0] * 3 + [-0.5] * 3 + [-1.0] * 2 + [0.0] * 11
    stay = [-1.0] * 3 + [-0.5] * 16
    g_crit = path_polynomial_root(best, stay)
    assert g_crit == pytest.approx(0.71131365955506, abs=1e-12)
    mdp = puddle_world()
    assert total_reward_of_gamma_optimal(mdp, g_crit + 1e-7) == -6.5
    assert total_reward_of_gamma_optimal(mdp, g_crit - 1e-7) == -11.0


def test_paper_puddle_world_at_gamma_zero_every_action_ties():
    mdp = puddle_world()
    sol = backward_induction(mdp, 0.0)
    assert sol.optimal_actions().all()  # the state reward r(s_t) does not depend on a_t
    assert total_reward_range_of_gamma_optimal(mdp, 0.0) == (-19.0, -6.5)


def test_authors_puddle_world_numbers():
    mdp = puddle_world_authors()
    assert (mdp.S, mdp.A, mdp.T) == (36, 4, 19)
    g = authors_puddle_grid()
    # "reward of the entered cell": R[t, s, a] = r(next cell), no start reward, R_T = 0
    P = g.transitions()
    r_cell = g.cell_rewards(-1.0, -0.5, 0.0)
    np.testing.assert_array_equal(mdp.R[0], r_cell[np.argmax(P, axis=2)])
    np.testing.assert_array_equal(mdp.R_T, 0.0)
    assert backward_induction(mdp, 1.0).value(mdp) == -3.5
    for gamma in [0.0, 0.3, 0.7, 0.708]:
        assert total_reward_range_of_gamma_optimal(mdp, gamma) == (-9.5, -9.5), gamma
    for gamma in [0.709, 0.9, 1.0]:
        assert total_reward_range_of_gamma_optimal(mdp, gamma) == (-3.5, -3.5), gamma
    best = [-0.5] * 3 + [-1.0] * 2 + [0.0] * 14
    stay = [-0.5] * 19
    g_crit = path_polynomial_root(best, stay)
    assert g_crit == pytest.approx(0.7085316190391, abs=1e-12)
    assert total_reward_of_gamma_optimal(mdp, g_crit + 1e-7) == -3.5
    assert total_reward_of_gamma_optimal(mdp, g_crit - 1e-7) == -9.5


def test_critical_discount_agrees_with_the_path_roots():
    critical = pytest.importorskip("rt.tabular.critical")
    cases = [
        (puddle_world(), 0.71131365955506),
        (puddle_world_authors(), 0.7085316190391),
        (four_state_mdp(), 1 / 3),
    ]
    for mdp, expected in cases:
        crit = critical.critical_discount(mdp)
        assert crit.gamma_crit == pytest.approx(expected, abs=1e-12)
        assert not crit.gamma_crit_attained  # a tie at gamma_crit lets the bad policy in


@given(
    width=st.integers(2, 6),
    height=st.integers(1, 4),
    data=st.data(),
    timing=st.sampled_from(["state", "arrival"]),
)
def test_without_puddle_the_optimal_path_is_the_shortest_path_to_the_wall(
    width, height, data, timing
):
    x0 = data.draw(st.integers(0, width - 2))
    y0 = data.draw(st.integers(0, height - 1))
    grid = GridSpec(width, height, (x0, y0), tuple((width - 1, y) for y in range(height)))
    T = width + 1
    mdp = grid_world(grid, T, reward_timing=timing)
    sol = backward_induction(mdp, 1.0)
    x, _ = grid.coords()
    d = (width - 1) - x  # moves to the right wall
    # "state" counts the d cells left behind (start included); "arrival" the d - 1 entered
    expected = -d if timing == "state" else -np.maximum(d - 1, 0)
    np.testing.assert_array_equal(sol.V[0], expected)
    states, _ = follow(mdp, sol.policy)
    assert grid.goal_mask[states[d[grid.start_state]]]
    assert not grid.goal_mask[states[: d[grid.start_state]]].any()


# ---------------------------------------------------------------------------------- 4-state MDP
@given(
    r=st.tuples(*[st.integers(-4, 4).map(lambda v: v / 2)] * 3),
    gamma=st.floats(0, 1),
)
def test_four_state_values_are_the_papers_closed_forms(r, gamma):
    r_a, r_b, r_c = r
    mdp = four_state_mdp(r_a, r_b, r_c)
    Q = backward_induction(mdp, gamma).Q
    left, right = FOUR_STATE_ACTIONS.index("left"), FOUR_STATE_ACTIONS.index("right")
    assert Q[0, 0, left] == pytest.approx((1 + gamma) * r_a, abs=1e-12)
    assert Q[0, 0, right] == pytest.approx(r_b + gamma * r_c, abs=1e-12)


def test_four_state_gamma_crit_is_one_third():
    mdp = four_state_mdp()
    right = FOUR_STATE_ACTIONS.index("right")
    for gamma in [0.0, 0.2, 1 / 3 - 1e-6]:
        sol = backward_induction(mdp, gamma)
        assert sol.policy[0, 0] != right
        assert total_reward_of_gamma_optimal(mdp, gamma) == pytest.approx(1.0)
    for gamma in [1 / 3 + 1e-6, 0.5, 1.0]:
        assert backward_induction(mdp, gamma).policy[0, 0] == right
        assert total_reward_of_gamma_optimal(mdp, gamma) == pytest.approx(2.0)
    assert backward_induction(mdp, 1 / 3).optimal_actions()[0, 0].all()  # exact tie
    assert total_reward_range_of_gamma_optimal(mdp, 1 / 3) == pytest.approx((1.0, 2.0))


# ---------------------------------------------------------------------------------- chain
FWD, BACK = CHAIN_ACTIONS.index("forward"), CHAIN_ACTIONS.index("back")


def _true_total_range(true_mdp, allowed):
    """(min, max) total reward of ``true_mdp`` over policies restricted to ``allowed``."""
    lo = hi = true_mdp.R_T
    for t in range(true_mdp.T - 1, -1, -1):
        qlo = true_mdp.R[t] + true_mdp.expect(lo)
        qhi = true_mdp.R[t] + true_mdp.expect(hi)
        lo = np.where(allowed[t], qlo, np.inf).min(axis=1)
        hi = np.where(allowed[t], qhi, -np.inf).max(axis=1)
    return float(true_mdp.mu @ lo), float(true_mdp.mu @ hi)


@pytest.mark.parametrize("N, T", [(2, 1), (6, 10), (8, 7), (10, 20)])
def test_chain_true_objective_is_speed(N, T):
    mdp = chain_mdp(N, T)
    v = backward_induction(mdp, 1.0).value(mdp)
    assert v == (-(N - 1) if T >= N - 1 else -T)
    always_forward = np.full((T, N), FWD)
    assert policy_value(mdp, always_forward) == v
    # the action gap d steps from S_N is of order gamma^d: kept above the 1e-9 tie tolerance
    for gamma in [0.5, 0.9, 1.0]:
        assert total_reward_range_of_gamma_optimal(mdp, gamma) == (v, v)
    # gamma = 0: every step costs -1 whatever the action, so all actions tie
    assert backward_induction(mdp, 0.0).optimal_actions().all()
    assert total_reward_range_of_gamma_optimal(mdp, 0.0) == (-T, v)


@pytest.mark.parametrize("N, T", [(6, 10), (5, 4)])
def test_chain_sparse_reward_is_a_surrogate_only_for_gamma_in_open_interval(N, T):
    true = chain_mdp(N, T)
    sparse = chain_mdp(N, T, step_reward=0.0, goal_reward=1.0)
    t, s = np.meshgrid(np.arange(T), np.arange(N), indexing="ij")
    reachable = (N - 1 - s <= T - t) & (s < N - 1)
    for gamma in [0.05, 0.3, 0.9, 0.999]:
        opt = backward_induction(sparse, gamma).optimal_actions()
        assert (opt[reachable] == np.eye(2, dtype=bool)[FWD]).all()
        assert opt[~reachable].all()  # S_N unreachable in time, or already there: ties
        best = backward_induction(true, 1.0).value(true)
        assert _true_total_range(true, opt) == (best, best)
    # gamma = 0: only S_{N-1} prefers forward; elsewhere everything ties
    opt0 = backward_induction(sparse, 0.0).optimal_actions()
    assert (opt0[:, N - 2] == np.eye(2, dtype=bool)[FWD]).all()
    assert np.delete(opt0, N - 2, axis=1).all()
    lo0, _ = _true_total_range(true, opt0)
    assert lo0 == -T
    # gamma = 1: speed is not rewarded; with slack (T > N - 1) slow policies tie with fast ones
    opt1 = backward_induction(sparse, 1.0).optimal_actions()
    if T > N - 1:
        assert opt1[0, 0, BACK]
        assert _true_total_range(true, opt1)[0] < -(N - 1)


# ---------------------------------------------------------------------------------- CLI
def test_cli_solve_prints_the_total_of_the_gamma_optimal_policy(capsys):
    from rt.cli import main

    assert main(["tabular", "solve", "--world", "puddle", "--gamma", "0.5", "1"]) == 0
    out = capsys.readouterr().out
    assert "optimal total reward v_1^* = -6.5" in out
    assert "gamma = 0.5: v_1^(pi_gamma) = -11 (SUB-OPTIMAL)" in out
    assert "gamma = 1: v_1^(pi_gamma) = -6.5 (optimal)" in out
    assert "path:    (0, 0) -> " in out and "(7, 1)" in out
    assert main(["tabular", "solve", "--world", "four-state", "--gamma", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "v_1^(pi_gamma) = 1 (SUB-OPTIMAL), v_1^* = 2" in out
    assert "s -> a -> a" in out and "left left" in out
    with pytest.raises(ValueError, match="gamma = 1.5"):
        main(["tabular", "solve", "--world", "chain", "--gamma", "1.5"])


def test_chain_with_a_distractor_back_step():
    """back_reward = -0.5: pacing at S_1 is the myopic choice, forward the total-optimal one."""
    from rt.tabular.critical import critical_discount

    N, T = 12, 30
    mdp = chain_mdp(N, T, back_reward=-0.5)
    assert backward_induction(mdp, 1.0).value(mdp) == -(N - 1)
    for g in (0.3, 0.5, 0.9):
        assert total_reward_of_gamma_optimal(mdp, g) == -0.5 * T
    # gamma_crit: forward's value -(1 - g^(N-1))/(1 - g) equals pacing's -0.5 (1 - g^T)/(1 - g)
    root = brentq(lambda g: (1 - g ** (N - 1)) - 0.5 * (1 - g**T), 0.5, 0.999)
    assert critical_discount(mdp).gamma_crit == pytest.approx(root, abs=1e-9)
    default = chain_mdp(N, T)
    np.testing.assert_array_equal(chain_mdp(N, T, back_reward=-1.0).R, default.R)


# ---------------------------------------------------------------------------------- registry
def _same_mdp(a, b) -> bool:
    return a.T == b.T and all(
        np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
        for f in ("R", "R_T", "mu", "terminal")
    ) and np.array_equal(a.dense_P(), b.dense_P())


def test_registry_defaults_are_the_factories_defaults():
    from rt.tabular.worlds import WORLDS, make_world

    assert list(WORLDS) == ["four-state", "chain", "puddle", "puddle-authors"]
    assert len({w.env_id for w in WORLDS.values()}) == len(WORLDS)
    for name, w in WORLDS.items():
        mdp, grid = w.build()
        assert _same_mdp(mdp, w.make()) and _same_mdp(make_world(name), mdp)
        if w.grid is not None:  # the grid reported is the one the factory uses by default
            assert grid == w.grid() and _same_mdp(mdp, w.make(grid=grid))
        else:
            assert grid is None
        assert len(w.state_names(mdp, grid)) == mdp.S and len(w.actions) == mdp.A
    assert WORLDS["puddle"].defaults["T"] == 18 and WORLDS["puddle-authors"].defaults["T"] == 19


def test_chain_horizon_defaults_to_two_n():
    from rt.tabular.worlds import CHAIN_HORIZON_PER_STATE, make_world

    assert CHAIN_HORIZON_PER_STATE == 2
    assert (make_world("chain").S, make_world("chain").T) == (10, 20)
    assert make_world("chain", N=12).T == 24 and make_world("chain", N=12, T=16).T == 16
    assert chain_mdp().T == 20 and chain_mdp(7).T == 14


def test_registry_errors_name_the_value_and_the_choices():
    from rt.tabular.worlds import get_world, make_world

    with pytest.raises(ValueError, match=r"world = 'chian', expected one of \('four-state', "
                                         r"'chain', 'puddle', 'puddle-authors'\)"):
        get_world("chian")
    with pytest.raises(ValueError, match=r"T = 3: world 'four-state' has no parameter 'T' "
                                         r"\(its parameters: r_a, r_b, r_c\)"):
        make_world("four-state", T=3)
    chain = get_world("chain")
    assert chain.parse_params(["N=12", "T=16", "step_reward=1"]) == {
        "N": 12, "T": 16, "step_reward": 1.0}
    assert get_world("puddle").parse_params(["reward_timing=arrival"]) == {
        "reward_timing": "arrival"}
    with pytest.raises(ValueError, match="T = '1.5', expected int"):
        chain.parse_params(["T=1.5"])
    with pytest.raises(ValueError, match="world_param = 'N12', expected KEY=VALUE"):
        chain.parse_params(["N12"])
    with pytest.raises(ValueError, match="reward_timing = 'late', expected one of"):
        get_world("puddle").parse_params(["reward_timing=late"])
    with pytest.raises(ValueError, match="grid = 'big'"):
        get_world("puddle").parse_params(["grid=big"])
    with pytest.raises(ValueError, match="N = 1, expected an integer >= 2"):
        make_world("chain", N=1)


def test_every_command_takes_its_worlds_from_the_registry():
    from rt.config import leaves
    from rt.tabular.commands import critical, solve, tweak
    from rt.tabular.worlds import WORLDS

    for cmd in (solve, critical, tweak):
        world = next(lf for lf in leaves(cmd.Config) if lf.flat == "world")
        assert world.field.metadata["choices"] == tuple(WORLDS)
        assert "world_param" in {lf.flat for lf in leaves(cmd.Config)}


def test_adding_a_world_is_one_registry_entry(monkeypatch, capsys):
    """A new entry is at once a --world of the commands and a gymnasium env factory."""
    from rt.tabular import envs, worlds
    from rt.tabular.commands import WorldOptions, solve

    tiny = worlds.World("tiny-chain", lambda N=3, T=4: chain_mdp(N, T), "rt/Tiny-v0",
                        worlds.CHAIN_ACTIONS, "a short chain")
    monkeypatch.setitem(worlds.WORLDS, "tiny-chain", tiny)
    assert solve.run(solve.Config(WorldOptions("tiny-chain", ("T=5",)), gamma=(1.0,))) == 0
    out = capsys.readouterr().out
    assert "world tiny-chain: MDP(S=3, A=2, T=5" in out
    assert "S_1 -> S_2 -> S_3" in out and "forward forward" in out
    assert envs.make_env("tiny-chain", N=4).mdp.S == 4


def test_cli_world_params_override_defaults(capsys):
    from rt.cli import main

    assert main(["tabular", "solve", "--world", "chain", "--gamma", "1"]) == 0
    assert "world chain: MDP(S=10, A=2, T=20, P=dense)" in capsys.readouterr().out
    assert main(["tabular", "critical", "--world", "chain", "--world-param", "N=5", "T=6",
                 "back_reward=-0.5", "--gamma", "0.5"]) == 0
    assert "world chain: MDP(S=5, A=2, T=6, P=dense)" in capsys.readouterr().out
    with pytest.raises(ValueError, match="T = '3': world 'four-state' has no parameter 'T'"):
        main(["tabular", "critical", "--world", "four-state", "--world-param", "T=3"])


# ---------------------------------------------------------------------------------- --world-param
@pytest.mark.parametrize("world, items", [
    ("puddle", ["T=1e20"]),
    ("puddle", ["T=100000000000000000000"]),  # numpy: "Maximum allowed dimension exceeded"
    ("puddle", ["T=4611686018427387904"]),  # numpy: "iterator is too large"
    ("puddle-authors", ["T=-5"]),
    ("puddle", ["r_step=1e400"]),
    ("puddle", ["slip=2"]),
    ("chain", ["N=100000000000000000000"]),
    ("chain", ["T=100000000000000000000"]),
    ("chain", ["step_reward=1e308"]),  # "values overflow float64: |r| * T = ..."
    ("chain", ["N=12", "step_reward=1e308"]),
    ("chain", ["N=10000000"]),  # a MemoryError: a 1.6 PB kernel
    ("four-state", ["r_c=1e308"]),
])
def test_every_world_param_error_names_the_parameter_and_its_value(world, items, capsys):
    from rt.cli import console_main
    from rt.tabular.commands import WorldOptions

    key, _, text = items[-1].partition("=")
    try:
        value = repr(get_world(world).parse_params([items[-1]])[key])
    except ValueError:
        value = text
    with pytest.raises((ValueError, MemoryError)) as info:
        WorldOptions(world, tuple(items)).build()
    msg = str(info.value)
    assert f"{key} = " in msg or f"{key}=" in msg, msg
    assert text in msg or value in msg, msg
    assert console_main(["tabular", "solve", "--world", world, "--world-param", *items]) in (1, 2)
    err = capsys.readouterr().err
    assert err.startswith("rt: error: ") and err.count("\n") == 1
    assert (f"{key} = " in err or f"{key}=" in err) and (text in err or value in err), err


def test_a_repeated_world_param_is_refused_naming_the_key(capsys):
    from rt.cli import console_main

    chain = get_world("chain")
    with pytest.raises(ValueError, match=r"^N=14: world parameter 'N' is given twice "
                                         r"\(N=12, then N=14\)"):
        chain.parse_params(["N=12", "T=30", "N=14"])
    with pytest.raises(ValueError, match=r"'slip' is given twice"):
        get_world("puddle").parse_params(["slip=0.1", " slip = 0.1"])  # even the same value
    assert chain.parse_params(["N=12", "T=14"]) == {"N": 12, "T": 14}
    argv = ["tabular", "solve", "--world", "chain", "--world-param", "N=12", "N=14"]
    assert console_main(argv) == 2
    assert "world parameter 'N' is given twice" in capsys.readouterr().err
