"""Algorithm 1 in the tabular worlds (rt.tabular.tweak) and ``rt tabular tweak``."""

from __future__ import annotations

import numpy as np
import pytest

from rt.cli import main
from rt.tabular.solve import backward_induction, policy_value, total_reward_of_gamma_optimal
from rt.tabular.tweak import TweakConfig, epsilon_greedy, reward_tweaking
from rt.tabular.worlds import chain_mdp, puddle_world

CFG = dict(n_iterations=60, trajectories_per_iteration=10, epsilon=0.1, stop_when_optimal=True)


@pytest.mark.parametrize("gamma", [0.3, 0.5])
def test_puddle_world_reward_tweaking_reaches_the_optimum(gamma):
    mdp = puddle_world()
    assert total_reward_of_gamma_optimal(mdp, gamma) == -11.0  # the plain gamma-agent
    res = reward_tweaking(mdp, gamma, TweakConfig(seed=0, **CFG), optimal_total=-6.5)
    assert res.plain_total == -11.0
    assert res.totals[-1] == pytest.approx(-6.5)
    assert res.trajectories_to_reach(-6.5) == 126
    # the learned r~ itself makes the gamma-agent optimal: plan again from scratch
    sur = mdp.with_reward(res.r_tilde, reward_kind="time_state")
    pi = backward_induction(sur, gamma).policy
    assert policy_value(mdp, pi, 1.0) == pytest.approx(-6.5)
    # the log is honest: each logged total is the exact value of the greedy policy
    np.testing.assert_array_equal(res.policy, pi)
    assert res.log[-1].margin > 0 and 0 < res.log[-1].accuracy <= 1


def test_chain_reward_tweaking_reaches_the_optimum():
    # positive step reward, goal bonus 3: total-optimal = collect steps, arrive at the last step
    # (16 + 3 = 19); a gamma-agent with gamma < ~0.8 rushes to the goal (11 + 3 = 14)
    mdp = chain_mdp(12, 16, step_reward=1.0, goal_reward=3.0)
    opt = backward_induction(mdp, 1.0).value(mdp)
    assert opt == 19.0
    for gamma in (0.3, 0.5):
        assert total_reward_of_gamma_optimal(mdp, gamma) == 14.0
        res = reward_tweaking(mdp, gamma, TweakConfig(seed=1, **CFG), optimal_total=opt)
        assert res.totals[-1] == pytest.approx(opt)
        assert res.trajectories_to_reach(opt) == 30


def test_seeded_and_validated():
    mdp = chain_mdp(6, 8, step_reward=1.0, goal_reward=2.0)
    cfg = TweakConfig(n_iterations=5, trajectories_per_iteration=3, seed=4)
    a, b = reward_tweaking(mdp, 0.5, cfg), reward_tweaking(mdp, 0.5, cfg)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.buffer.states, b.buffer.states)
    assert [r.n_trajectories for r in a.log] == [r.n_trajectories for r in b.log]
    assert a.log[-1].n_trajectories >= 15
    with pytest.raises(ValueError, match="gamma = 0.0"):
        reward_tweaking(mdp, 0.0, cfg)
    with pytest.raises(ValueError, match="epsilon = 2"):
        TweakConfig(epsilon=2)
    probs = epsilon_greedy(np.array([[0, 1]]), 2, 0.2)
    np.testing.assert_allclose(probs, [[[0.9, 0.1], [0.1, 0.9]]])


def test_cli_prints_plain_and_tweaked_totals(capsys):
    argv = ["tabular", "tweak", "--world", "chain", "--gamma", "0.5", "--seeds", "1", "0"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.strip().startswith("0.5 ")]
    assert [r[1:5] for r in rows] == [["1", "14", "19", "30"], ["0", "14", "18", "-"]]
    assert "reached the optimum 19 in 1 of 2 seeds" in out
