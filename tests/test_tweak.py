"""Algorithm 1 in the tabular worlds (rt.tabular.tweak) and ``rt tabular tweak``.

Every success claim is checked against exact backward induction of the true MDP
(``rt.tabular.solve``), independent of the learner; existence against the exact LP of
``rt.tabular.existence``.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from rt.cli import main
from rt.tabular.existence import stationary_reward_exists
from rt.tabular.maxmargin import solve_box_qp, solve_logistic
from rt.tabular.mdp import MDP
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.trajectories import make_pairs, sample_trajectories
from rt.tabular.tweak import (
    TweakConfig,
    design_matrix,
    epsilon_greedy,
    fit_reward,
    reward_tweaking,
    visited_mask,
)
from rt.tabular.worlds import chain_mdp, four_state_mdp, puddle_world
from tests.strategies import transition_kernels


@st.composite
def branching_mdps(draw):
    """Deterministic MDPs with 3-4 states, 2 actions, horizon 2-4, integer state-action
    rewards, start in state 0 (so that same-start pairs exist)."""
    S, T = draw(st.integers(3, 4)), draw(st.integers(2, 4))
    P = draw(transition_kernels(S, 2, deterministic=True))
    r = np.array(draw(st.lists(st.integers(-3, 3), min_size=2 * S, max_size=2 * S)), float)
    return MDP.create(P, r.reshape(S, 2), T, np.eye(S)[0], reward_kind="state_action")


SMALL = dict(n_iterations=8, trajectories_per_iteration=10, epsilon=0.5, max_cuts=3, n_holdout=20)


def _exact_total(mdp, r_full, gamma):
    """Independent check: plan with r~ (T + 1, S) by backward induction, score the plan with the
    true reward (total, gamma = 1)."""
    sur = mdp.with_reward(r_full, reward_kind="time_state")
    return policy_value(mdp, backward_induction(sur, gamma).policy, 1.0)


# ------------------------------------------------------------------ r~ depends on gamma
@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(mdp=branching_mdps(), seed=st.integers(0, 10**6))
def test_learned_stationary_and_time_rewards_change_with_gamma(mdp, seed):
    """Same trajectories, same pairs, gamma = 0.3 vs 0.6: the stationary and time features,
    hence the (unique) QP solution, change with gamma; theorem2's u does not (the old code's
    parametrization: same-start rows are free of gamma)."""
    rng = np.random.default_rng(seed)
    traj = sample_trajectories(mdp, np.full((mdp.T, mdp.S, mdp.A), 1.0 / mdp.A), 30, rng)
    pairs = make_pairs(traj)
    assume((~pairs.tie).sum() > 0)
    D3 = design_matrix(traj, pairs, 0.3, "stationary").D
    assume(abs(D3).sum() > 1e-9)  # some pair differs in the states it visits
    for param in ("stationary", "time", "theorem2"):
        cfg = TweakConfig(param=param, loss="qp")
        vis = visited_mask(traj, param)
        a, b = (fit_reward(traj, pairs, g, vis, cfg) for g in (0.3, 0.6))
        if param == "theorem2":
            np.testing.assert_array_equal(a.w, b.w)
        else:
            assert np.abs(a.w - b.w).max() > 1e-6, param


def test_puddle_learned_reward_depends_on_gamma_and_theorem2_does_not():
    """The issue's measurement: below gamma_crit the plain agent is the same at 0.3 and 0.5;
    theorem2's u (and so its whole run) is bit-identical, the stationary r~ is not."""
    mdp = puddle_world()
    cfg = dict(n_iterations=3, trajectories_per_iteration=10, max_cuts=2, n_holdout=10)
    t2 = [reward_tweaking(mdp, g, TweakConfig(param="theorem2", **cfg)) for g in (0.3, 0.5)]
    np.testing.assert_array_equal(t2[0].w, t2[1].w)
    assert t2[0].r_scale > 0.3**-10  # max |r~| ~ gamma^-T: the magnitude is reported
    st_ = [reward_tweaking(mdp, g, TweakConfig(param="stationary", **cfg)) for g in (0.3, 0.5)]
    assert st_[0].w.shape == (mdp.S,)
    assert np.abs(st_[0].w - st_[1].w).max() > 1e-3
    assert st_[0].r_scale <= 1.0 + 1e-9  # the LP's box B = 1, and max |r| = 1


# ------------------------------------------------------------------ success, checked exactly
@pytest.mark.parametrize("loss", ["lp", "qp", "logistic"])
@pytest.mark.parametrize("gamma", [0.2, 0.5])
def test_stationary_reward_found_where_one_exists(loss, gamma):
    """Four-state MDP (gamma_crit = 1/3): the existence LP says a stationary r~ exists; the
    learned one makes the gamma-agent total-optimal, by independent backward induction."""
    mdp = four_state_mdp()
    v_star = backward_induction(mdp, 1.0).value(mdp)
    assert stationary_reward_exists(mdp, gamma).exists
    res = reward_tweaking(mdp, gamma, TweakConfig(loss=loss, seed=1, **SMALL))
    assert res.w is not None and res.w.shape == (mdp.S,)
    np.testing.assert_array_equal(res.r_tilde, np.broadcast_to(res.w, (mdp.T + 1, mdp.S)))
    assert _exact_total(mdp, res.r_tilde, gamma) == pytest.approx(v_star)
    assert res.reached_optimum and res.status == "reached_optimum"
    if gamma < 1 / 3:
        assert res.plain_total < v_star  # the plain gamma-agent is not optimal here


def test_puddle_stationary_lp_reaches_the_optimum_above_where_the_plain_agent_fails():
    mdp = puddle_world()
    assert stationary_reward_exists(mdp, 0.7).exists
    res = reward_tweaking(mdp, 0.7, TweakConfig(seed=0, n_iterations=15, max_cuts=3,
                                                n_holdout=20))
    assert res.plain_total == -11.0
    assert _exact_total(mdp, res.r_tilde, 0.7) == pytest.approx(-6.5) and res.reached_optimum
    assert res.trajectories_to_reach(-6.5) is not None


@pytest.mark.parametrize("param", ["stationary", "time"])
def test_gamma_zero_reports_failure(param):
    """At gamma = 0, Q~[t, s, a] = r~(s[, t]) for every a: same-start pairs give zero rows and
    no r~ can steer; the result says the optimum was not reached (the Proposition)."""
    mdp = four_state_mdp()
    res = reward_tweaking(mdp, 0.0, TweakConfig(param=param, seed=0, **SMALL))
    assert not res.reached_optimum
    assert res.final_total < res.optimal_total
    assert all(row.fit_status in ("no_pairs", "not_separable") for row in res.log)


def test_no_stationary_reward_exists_and_algorithm_1_says_it_did_not_reach_the_optimum():
    """Chain with positive steps: pi* paces then goes forward (a time-dependent plan) and the
    existence LP finds no stationary r~ at any gamma; Algorithm 1 must not claim success."""
    mdp = chain_mdp(12, 16, step_reward=1.0, goal_reward=3.0)
    v_star = backward_induction(mdp, 1.0).value(mdp)
    for gamma in (0.3, 0.5):
        assert not stationary_reward_exists(mdp, gamma).exists
        for loss in ("lp", "logistic"):
            res = reward_tweaking(mdp, gamma, TweakConfig(loss=loss, seed=0, n_iterations=6,
                                                          max_cuts=2, n_holdout=20))
            assert not res.reached_optimum and res.status != "reached_optimum"
            if res.r_tilde is not None:
                assert _exact_total(mdp, res.r_tilde, gamma) < v_star


# ------------------------------------------------------------------ losses
def _separable_design(seed=0, P=60, d=5):
    rng = np.random.default_rng(seed)
    w_true = rng.normal(size=d)
    X = rng.normal(size=(4 * P, d))
    z = X @ w_true
    keep = np.abs(z) > 0.5
    X, z = X[keep][:P], z[keep][:P]
    return X * np.sign(z)[:, None]  # rows with D w_true > 0


def test_logistic_direction_tends_to_the_max_margin_direction():
    """Soudry et al.: on separable rows the logistic loss's direction w / ||w|| tends to the
    L2 max-margin (hard-margin QP) direction; the cosine rises toward 1 with the iterations.
    Stated tolerance: 1 - cosine shrinks at least 10-fold from 1 to 200 L-BFGS iterations and
    the cosine is >= 0.999 at 200 (two designs)."""
    for seed in (0, 3):
        D = _separable_design(seed)
        w_qp, info = solve_box_qp(D)
        assert info["status"] == "optimal"
        u_qp = w_qp / np.linalg.norm(w_qp)
        cos = []
        for k in (1, 20, 200):
            w, li = solve_logistic(D, maxiter=k, gtol=0.0)
            cos.append(float(w @ u_qp / np.linalg.norm(w)))
            assert li["direction_margin"] == pytest.approx((D @ w).min() / np.linalg.norm(w))
        assert cos[0] < cos[1] < cos[2]
        assert 1 - cos[2] <= 0.1 * (1 - cos[0]) and cos[2] >= 0.999
        # the QP direction's L2 margin is the largest: the logistic one approaches it
        assert li["direction_margin"] <= info["margin"] + 1e-9


def test_box_too_small_is_a_flag_and_bound_clips_the_logistic():
    D = _separable_design(1)
    w, info = solve_box_qp(D)
    need = float(np.abs(w).max())
    w2, info2 = solve_box_qp(D, bound=0.5 * need)
    assert info2["status"] == "box_too_small" and w2 is None
    w3, info3 = solve_box_qp(D, bound=0.5 * need, soft=1e3)
    assert info3["status"] == "box_too_small" and np.abs(w3).max() <= 0.5 * need + 1e-6
    assert solve_box_qp(np.vstack([D[0], -D[0]]))[1]["status"] == "not_separable"
    wl, _ = solve_logistic(D, maxiter=500, bound=0.1)
    assert np.abs(wl).max() <= 0.1 + 1e-12
    with pytest.raises(ValueError, match="bound = -1"):
        solve_box_qp(D, bound=-1)


def test_too_small_box_is_logged_in_algorithm_1():
    mdp = four_state_mdp()
    res = reward_tweaking(mdp, 0.5, TweakConfig(loss="qp", bound=1e-3, seed=1, **SMALL))
    flags = {row.fit_status for row in res.log}
    assert "box_too_small" in flags
    assert res.w is not None and np.abs(res.w).max() <= 1e-3 + 1e-9  # the soft fit, in the box


# ------------------------------------------------------------------ pairs, seeds, validation
def test_all_offset_pairs_are_used_and_recorded():
    mdp = four_state_mdp()
    res = reward_tweaking(mdp, 0.5, TweakConfig(pairs="all-offset", pairing="all", seed=2,
                                                **SMALL))
    assert res.config.pairs == "all-offset" and res.config.pairing == "all"
    assert res.log[-1].n_pairs > 0


def test_seeded_and_validated():
    mdp = chain_mdp(6, 8, step_reward=1.0, goal_reward=2.0)
    cfg = TweakConfig(n_iterations=5, trajectories_per_iteration=3, seed=4, patience=0)
    a, b = reward_tweaking(mdp, 0.5, cfg), reward_tweaking(mdp, 0.5, cfg)
    np.testing.assert_array_equal(a.w, b.w)
    np.testing.assert_array_equal(a.buffer.states, b.buffer.states)
    assert [r.n_trajectories for r in a.log] == [r.n_trajectories for r in b.log]
    assert len(a.log) == 5 and a.log[-1].n_trajectories >= 15
    with pytest.raises(ValueError, match="gamma = 0.0 with param = 'theorem2'"):
        reward_tweaking(mdp, 0.0, TweakConfig(param="theorem2"))
    with pytest.raises(ValueError, match="epsilon = 2"):
        TweakConfig(epsilon=2)
    with pytest.raises(ValueError, match="param = 'u'"):
        TweakConfig(param="u")
    with pytest.raises(ValueError, match="loss = 'svm'"):
        TweakConfig(loss="svm")
    with pytest.raises(ValueError, match="bound = -1"):
        TweakConfig(bound=-1.0)
    with pytest.raises(ValueError, match="pairs = 'any'"):
        TweakConfig(pairs="any")
    assert TweakConfig(loss="lp").box == 1.0 and TweakConfig(loss="qp").box is None
    assert not TweakConfig().stop_when_optimal  # the early stop is for demos only
    probs = epsilon_greedy(np.array([[0, 1]]), 2, 0.2)
    np.testing.assert_allclose(probs, [[[0.9, 0.1], [0.1, 0.9]]])


def test_early_stop_only_when_asked():
    mdp = four_state_mdp()
    kw = dict(SMALL, n_iterations=8, patience=0, seed=1)
    on = reward_tweaking(mdp, 0.5, TweakConfig(stop_when_optimal=True, **kw))
    off = reward_tweaking(mdp, 0.5, TweakConfig(**kw))
    assert on.reached_optimum and len(on.log) < len(off.log) == 8


# ------------------------------------------------------------------ CLI
def test_cli_prints_settings_and_an_exactly_checked_row(capsys):
    argv = ["tabular", "tweak", "--world", "four-state", "--gamma", "0.5", "--n-seeds", "2",
            "--epsilon", "0.5", "--n-iterations", "8", "--param", "stationary", "--loss", "qp",
            "--pairs", "same-start"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "param=stationary loss=qp pairs=same-start pairing=best bound=none" in out
    assert "stop_when_optimal=False" in out
    rows = [line.split() for line in out.splitlines() if line.strip().startswith("0.5 ")]
    assert [r[1] for r in rows] == ["0", "1"]
    mdp = four_state_mdp()
    for r in rows:
        res = reward_tweaking(mdp, 0.5, TweakConfig(loss="qp", epsilon=0.5, n_iterations=8,
                                                    seed=int(r[1])))
        assert r[3] == f"{res.final_total:.3g}"
        assert r[4] == ("yes" if res.reached_optimum else "no")


def test_cli_and_python_api_take_the_same_words_and_defaults():
    from rt.config import flatten, leaves
    from rt.tabular.commands import tweak as command

    cfg = command.Config()
    assert cfg.tweak == TweakConfig()
    flat = flatten(cfg)
    for name, value in flatten(TweakConfig()).items():
        assert flat[name] == value
    assert {lf.flat for lf in leaves(command.Config)} >= {"param", "loss", "pairs", "bound",
                                                          "seed", "world"}
    with pytest.raises(ValueError, match="n_seeds = 0"):
        command.Config(n_seeds=0)


def test_help_says_the_early_stop_is_for_demos(capsys):
    with pytest.raises(SystemExit):
        main(["tabular", "tweak", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "DEMOS ONLY" in out and "does not know v*" in out


# ------------------------------------------------------------------ box scale, solver failures
def test_a_tiny_or_huge_lp_box_gives_the_answer_of_the_unit_box():
    """``rt tabular tweak --loss lp --bound 1e-6`` said not_separable and -11 where B = 1
    gives -6.5: the LP and the planner now work in units of the box."""
    mdp = puddle_world()
    ref = reward_tweaking(mdp, 0.5, TweakConfig(loss="lp", bound=1.0))
    assert ref.final_total == ref.optimal_total == -6.5
    for bound in (1e-6, 1e-12, 1e12):
        res = reward_tweaking(mdp, 0.5, TweakConfig(loss="lp", bound=bound))
        assert res.final_total == -6.5
        assert [r.fit_status for r in res.log] == [r.fit_status for r in ref.log]
        np.testing.assert_array_equal(res.policy, ref.policy)
        np.testing.assert_allclose(res.w / bound, ref.w, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose([r.margin / bound for r in res.log],
                                   [r.margin for r in ref.log], rtol=1e-9, atol=1e-15)
        assert [r.accuracy for r in res.log] == pytest.approx([r.accuracy for r in ref.log])


def test_absurd_boxes_are_refused_up_front_and_the_largest_allowed_one_works(capsys):
    """``--bound 1e300`` failed deep in the LP ('unbounded'); now it gives the answer of
    ``--bound 1``, and a box above MAX_BOUND (measured) is refused up front, naming the
    option and the value."""
    from rt.tabular.tweak import MAX_BOUND, PARAMS

    assert MAX_BOUND == 1e300

    def rows(bound):
        assert main(["tabular", "tweak", "--gamma", "0.5", "--bound", bound]) == 0
        out = capsys.readouterr().out
        return [line.split()[:7] for line in out.splitlines() if line.startswith("   0.5")]

    huge = rows("1e300")
    assert huge == rows("1") and [r[2:5] for r in huge] == [["-11", "-6.5", "yes"]]
    for bad in (1e301, float(np.nextafter(MAX_BOUND, np.inf))):
        with pytest.raises(ValueError, match=rf"^{re.escape(f'bound={bad!r}: ')}.*1e\+300"):
            TweakConfig(bound=bad)
    with pytest.raises(ValueError, match=r"^bound=1e\+301: "):
        main(["tabular", "tweak", "--bound", "1e301"])
    for loss, mdp in (("lp", puddle_world()), ("qp", four_state_mdp()),
                      ("logistic", four_state_mdp())):
        for param in PARAMS:
            res = reward_tweaking(mdp, 0.5, TweakConfig(loss=loss, param=param, bound=MAX_BOUND,
                                                        seed=3, **SMALL))
            assert res.learned, (loss, param)
            assert np.all(np.isfinite(res.w)) and np.abs(res.w).max() <= MAX_BOUND
            assert all(np.isfinite([r.margin for r in res.log if r.fit_status != "no_pairs"]))
            assert np.isfinite(res.log[-1].accuracy)
    with pytest.raises(ValueError, match=r"^bound=1e\+300: theorem2's r~ = u / gamma\^t"):
        reward_tweaking(puddle_world(), 0.1, TweakConfig(param="theorem2", bound=MAX_BOUND))


def test_an_unknown_solver_status_is_a_max_margin_error():
    """This run hits HiGHS's UNKNOWN status (cvxpy: a plain ValueError 'Cannot unpack invalid
    solution'); tweak promises MaxMarginError naming the solver and the status."""
    from rt.tabular.maxmargin import MaxMarginError

    argv = ["tabular", "tweak", "--gamma", "0.1", "--epsilon", "0.3", "--seed", "9",
            "--n-iterations", "15", "--max-cuts", "3", "--max-pairs", "5000", "--n-holdout", "50"]
    try:
        main(argv)  # another HiGHS may solve it: then there is nothing to convert
    except MaxMarginError as exc:
        assert "solver HIGHS" in str(exc) and "'UNKNOWN'" in str(exc)


def test_a_solver_failure_is_one_line_from_the_rt_program(monkeypatch, capsys):
    """``MaxMarginError`` (a RuntimeError) printed a traceback from ``rt``; now one line."""
    import rt.cli
    from rt.tabular.maxmargin import MaxMarginError

    def fail(argv=None):
        raise MaxMarginError("solver HIGHS returned status 'UNKNOWN'\nfor the problem")

    monkeypatch.setattr(rt.cli, "main", fail)
    assert rt.cli.console_main(["tabular", "tweak"]) == 1
    err = capsys.readouterr().err
    assert err == ("rt: error: MaxMarginError: solver HIGHS returned status 'UNKNOWN' for "
                   "the problem\n")

    def bug(argv=None):
        raise RuntimeError("a bug")

    monkeypatch.setattr(rt.cli, "main", bug)
    with pytest.raises(RuntimeError, match="a bug"):  # not ours: the traceback stays
        rt.cli.console_main([])
