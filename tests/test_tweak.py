"""Algorithm 1 in the tabular worlds (rt.tabular.tweak) and ``rt tabular tweak``."""

from __future__ import annotations

import numpy as np
import pytest

from rt.cli import main
from rt.tabular.solve import backward_induction, policy_value, total_reward_of_gamma_optimal
from rt.tabular.surrogate import gamma_optimal_policy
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
    np.testing.assert_array_equal(gamma_optimal_policy(mdp, res.r_tilde, gamma), pi)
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
    argv = ["tabular", "tweak", "--world", "chain", "--world-param", "N=12", "T=16",
            "step_reward=1", "goal_reward=3", "--gamma", "0.5", "--n-seeds", "2"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.strip().startswith("0.5 ")]
    assert [r[1:5] for r in rows] == [["0", "14", "18", "-"], ["1", "14", "19", "30"]]
    assert "reached the optimum 19 in 1 of 2 seeds" in out


def test_cli_and_python_api_take_the_same_words_and_defaults(capsys):
    """The command nests TweakConfig: same field names, same defaults, same result."""
    from rt.config import flatten, leaves
    from rt.tabular.commands import tweak as command

    cfg = command.Config()
    assert cfg.tweak == TweakConfig()  # one set of defaults
    flat = flatten(cfg)
    for name, value in flatten(TweakConfig()).items():
        assert flat[name] == value  # one set of names: --n-iterations, --seed, ...
    assert {lf.flat for lf in leaves(command.Config)} >= {"n_iterations", "seed", "world"}
    mdp = chain_mdp(6, 8, step_reward=1.0, goal_reward=2.0)
    words = dict(n_iterations=3, trajectories_per_iteration=2, seed=5)
    opt = backward_induction(mdp, 1.0).value(mdp)
    res = reward_tweaking(mdp, 0.5, TweakConfig(**words), optimal_total=opt)
    reach = res.trajectories_to_reach(opt)
    argv = ["tabular", "tweak", "--world", "chain", "--world-param", "N=6", "T=8",
            "step_reward=1", "goal_reward=2", "--gamma", "0.5"]
    for k, v in words.items():
        argv += ["--" + k.replace("_", "-"), str(v)]
    assert main(argv) == 0
    row = next(line.split() for line in capsys.readouterr().out.splitlines()
               if line.strip().startswith("0.5 "))
    assert row[1:5] == ["5", f"{res.plain_total:.3g}", f"{res.log[-1].total:.3g}",
                        "-" if reach is None else str(reach)]


def test_cli_rejects_bad_seed_count():
    from rt.tabular.commands import tweak as command

    with pytest.raises(ValueError, match="n_seeds = 0"):
        command.Config(n_seeds=0)
