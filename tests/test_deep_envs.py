"""Time feature, bootstrap rule and the continuous puddle testbed (rt.deep.envs)."""

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp

from rt.deep.envs import (
    PUDDLE_ABSORBING_ID,
    PUDDLE_ID,
    PUDDLE_IDS,
    PUDDLE_R_TRAP,
    PUDDLE_T,
    PUDDLE_TOTALS,
    PUDDLE_TRAP,
    PUDDLE_TRAP_ID,
    ContinuousPuddleEnv,
    RemainingTime,
    bootstrap_mask,
    make_env,
)
from rt.tabular.mdp import MDP
from rt.tabular.solve import total_reward_range_of_gamma_optimal


def test_bootstrap_mask_table():
    # dm_env-style discount: 0 = no bootstrap.
    assert bootstrap_mask(False, False, "finite") == 1.0
    assert bootstrap_mask(True, False, "finite") == 0.0
    assert bootstrap_mask(False, True, "finite") == 0.0  # time limit ends the return
    assert bootstrap_mask(False, False, "infinite") == 1.0
    assert bootstrap_mask(True, False, "infinite") == 0.0
    assert bootstrap_mask(False, True, "infinite") == 1.0  # time limit bootstraps
    with pytest.raises(ValueError, match="mode='episodic'"):
        bootstrap_mask(False, True, "episodic")


def test_remaining_time_feature_counts_down_to_zero():
    T = 7
    env = make_env(PUDDLE_ID, "finite", max_episode_steps=T)
    assert env.observation_space.shape == (3,)
    obs, _ = env.reset(seed=0)
    assert obs[-1] == 1.0
    seen = [obs[-1]]
    for t in range(1, T + 1):
        obs, _, terminated, truncated, _ = env.step(np.array([0.0, 1.0]))  # never reaches goal
        seen.append(obs[-1])
        assert not terminated
        assert truncated == (t == T)
    np.testing.assert_allclose(seen, (T - np.arange(T + 1)) / T, atol=1e-7)
    obs, _ = env.reset(seed=1)  # the counter restarts
    assert obs[-1] == 1.0
    assert make_env(PUDDLE_ID, "infinite").observation_space.shape == (2,)


def test_remaining_time_needs_a_limit():
    with pytest.raises(ValueError, match="T=None"):
        RemainingTime(ContinuousPuddleEnv())


def rollout(env, actions):
    env.reset(seed=0)
    total, steps, info = 0.0, 0, {}
    for a in actions:
        _, r, terminated, truncated, info = env.step(a)
        total += r
        steps += 1
        if terminated or truncated:
            return total, steps, terminated
    return total, steps, False


def test_puddle_totals_of_the_documented_paths():
    env = gym.make(PUDDLE_ID)
    assert env.spec.max_episode_steps == PUDDLE_T == 100
    # Optimal: (1, 1) into the puddle, right along y = 1.5 to x = 5, out through x = 6, 7.
    optimal = [(1, 1), (1, 0), (1, 0), (1, 0), (0.5, 0), (1, 0), (1, 0), (1, 0)]
    assert rollout(env, optimal) == (-4.5, 8, True)
    # Straight right along the bottom: 7 ordinary states then the goal.
    assert rollout(env, [(1, 0)] * 8) == (-7.0, 8, True)
    # Enter the puddle and stay there until the time limit.
    assert rollout(env, [(1, 1)] + [(0, 0)] * 200) == (-50.0, 100, False)


def puddle_grid_mdp(env_id: str = PUDDLE_ID) -> MDP:
    """The env restricted to positions on a 0.5-grid and actions in {-1, -0.5, 0, 0.5, 1}^2,
    built by calling the env's own ``step`` on every (state, action); every termination
    (goal or trap) leads to one absorbing terminal state, its reward on the transition."""
    env = gym.make(env_id).unwrapped
    g = np.arange(0, 8.01, 0.5)
    xy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    acts = np.stack(np.meshgrid(g[:5] - 1, g[:5] - 1, indexing="ij"), -1).reshape(-1, 2)
    S, A = len(xy) + 1, len(acts)
    goal = S - 1
    nxt = np.full((S, A), goal)
    R = np.zeros((S, A))
    for s, p in enumerate(xy):
        for a, u in enumerate(acts):
            env.pos = p.copy()
            obs, r, terminated, _, _ = env.step(u)
            if not terminated:
                i, j = np.rint(obs * env.size * 2).astype(int)
                nxt[s, a] = i * len(g) + j
            R[s, a] = r
    P = sp.csr_array((np.ones(S * A), (np.arange(S * A), nxt.reshape(-1))), shape=(S * A, S))
    mu = np.zeros(S)
    mu[1 * len(g) + 1] = 1.0  # (0.5, 0.5)
    terminal = np.zeros(S, bool)
    terminal[goal] = True
    return MDP.create(P, R, PUDDLE_T, mu, terminal=terminal, reward_kind="state_action",
                      n_actions=A)


def test_puddle_gamma_optimal_totals_by_exact_oracle():
    """Backward induction on the discretized env: total optimum -4.5 and gamma_crit in
    (0.70, 0.71) (analytically 1/sqrt(2)); below it every gamma-optimal policy gets -50."""
    mdp = puddle_grid_mdp()
    assert total_reward_range_of_gamma_optimal(mdp, 1.0) == (-4.5, -4.5)
    assert total_reward_range_of_gamma_optimal(mdp, 0.71) == (-4.5, -4.5)
    assert total_reward_range_of_gamma_optimal(mdp, 0.70) == (-50.0, -50.0)
    assert total_reward_range_of_gamma_optimal(mdp, 0.5) == (-50.0, -50.0)


def test_puddle_dynamics_clip_and_validate():
    env = ContinuousPuddleEnv()
    env.reset()
    obs, r, terminated, _, info = env.step(np.array([-5.0, -5.0]))  # clipped to (-1, -1)
    np.testing.assert_allclose(obs, [0.0, 0.0])
    assert (r, terminated, info["puddle"]) == (-1.0, False, False)
    with pytest.raises(ValueError, match="puddle="):
        ContinuousPuddleEnv(puddle=(5.0, 1.0, 1.0, 5.0))
    with pytest.raises(ValueError, match="start="):
        ContinuousPuddleEnv(start=(9.0, 0.5))


# ---------------------------------------------------------------- variants (issue 14)
OPTIMAL = [(1, 1), (1, 0), (1, 0), (1, 0), (0.5, 0), (1, 0), (1, 0), (1, 0)]
BOTTOM = [(1, 0)] * 8
PUDDLE = [(1, 1)] + [(0, 0)] * 200


def test_absorbing_goal_totals_and_every_episode_has_length_T():
    env = gym.make(PUDDLE_ABSORBING_ID)
    assert env.spec.max_episode_steps == PUDDLE_T
    totals = PUDDLE_TOTALS[PUDDLE_ABSORBING_ID]
    rng = np.random.default_rng(0)
    after = [tuple(a) for a in rng.uniform(-1, 1, (200, 2))]  # ignored once at the goal
    assert rollout(env, OPTIMAL + after) == (totals["optimal"], 100, False)
    assert rollout(env, BOTTOM + after) == (totals["bottom"], 100, False)
    assert rollout(env, PUDDLE) == (totals["puddle"], 100, False)
    assert rollout(env, [(0, 0)] * 200) == (totals["wander"], 100, False)  # start: ordinary
    # the agent stays where it reached the goal, with reward 0 and info["goal"]
    env.reset(seed=0)
    for a in OPTIMAL:
        obs, r, terminated, truncated, info = env.step(np.asarray(a, float))
    assert (r, terminated, info["goal"]) == (0.0, False, True)
    for a in after[:20]:
        obs2, r, terminated, truncated, info = env.step(np.asarray(a, float))
        np.testing.assert_array_equal(obs2, obs)
        assert (r, terminated, truncated, info["goal"], info["puddle"]) == (0.0, False, False,
                                                                         True, False)
    for _ in range(20):  # random policies: length T too
        assert rollout(env, [tuple(a) for a in rng.uniform(-1, 1, (200, 2))])[1] == PUDDLE_T


def test_trap_totals_and_length_does_not_predict_return():
    env = gym.make(PUDDLE_TRAP_ID)
    assert env.spec.max_episode_steps == PUDDLE_T
    assert env.unwrapped.trap == PUDDLE_TRAP and env.unwrapped.r_trap == PUDDLE_R_TRAP
    totals = PUDDLE_TOTALS[PUDDLE_TRAP_ID]
    goal = rollout(env, OPTIMAL)
    assert goal == (totals["optimal"], 8, True)
    assert rollout(env, BOTTOM) == (totals["bottom"], 8, True)
    puddle = rollout(env, PUDDLE)
    assert puddle == (totals["puddle"], 100, False)
    trap = rollout(env, [(0, 1)])  # (0.5, 0.5) -> (0.5, 1.5): the trap's corner
    assert trap == (totals["trap"], 1, True) == (-60.0, 1, True)
    assert rollout(env, [(1, 1), (-1, 0)]) == (totals["puddle_then_trap"], 2, True)
    env.reset(seed=0)
    _, r, terminated, _, info = env.step(np.array([0.0, 1.0]))
    assert (r, terminated, info["trap"], info["puddle"]) == (-60.0, True, True, False)
    # returns: goal > puddle > trap; lengths: trap < goal < puddle. Neither length order
    # ("shorter is better" nor "longer is better") is the return order.
    by_return = sorted([goal, puddle, trap], key=lambda e: -e[0])
    assert [e[1] for e in by_return] == [8, 100, 1]
    assert trap[0] < puddle[0] < goal[0] and trap[1] < goal[1] < puddle[1]


@pytest.mark.parametrize("env_id", PUDDLE_IDS)
def test_variant_optimum_and_gamma_crit_by_exact_oracle(env_id):
    """Backward induction on each discretized variant (an oracle independent of the
    docstring's argument): optimum -4.5, gamma_crit in (0.70, 0.71), puddle-staying -50
    below it; the trap is gamma-optimal for no gamma."""
    mdp = puddle_grid_mdp(env_id)
    optimum = PUDDLE_TOTALS[env_id]["optimal"]
    assert total_reward_range_of_gamma_optimal(mdp, 1.0) == (optimum, optimum) == (-4.5, -4.5)
    assert total_reward_range_of_gamma_optimal(mdp, 0.71) == (-4.5, -4.5)
    assert total_reward_range_of_gamma_optimal(mdp, 0.70) == (-50.0, -50.0)
    assert total_reward_range_of_gamma_optimal(mdp, 0.1) == (-50.0, -50.0)


def test_base_env_is_unchanged_by_the_variant_parameters():
    """Defaults: the base env (info only "puddle"); a trap the agent never enters and the
    variant code path give the base's numbers step for step."""
    base = ContinuousPuddleEnv()
    assert (base.goal, base.trap) == ("terminal", None)
    far = ContinuousPuddleEnv(trap=(7.0, 7.5, 7.5, 8.0))
    rng = np.random.default_rng(1)
    for _ in range(5):
        base.reset(), far.reset()
        for a in rng.uniform(-1, 1, (100, 2)) + np.array([0.3, -0.2]):
            ob, rb, tb, _, ib = base.step(a)
            of, rf, tf, _, inf = far.step(a)
            assert set(ib) == {"puddle"}
            if inf["trap"]:
                break
            np.testing.assert_array_equal(ob, of)
            assert (rb, tb, ib["puddle"]) == (rf, tf, inf["puddle"])
            if tb:
                break
    assert ContinuousPuddleEnv(trap=None).in_trap(np.zeros((3, 2))).tolist() == [False] * 3


@pytest.mark.parametrize("kwargs, message", [
    (dict(goal="sticky"), "goal='sticky'"),
    (dict(trap=(0.0, 1.0, 0.0, 1.0)), r"trap=\(0.0, 1.0, 0.0, 1.0\) contains the start"),
    (dict(trap=(2.0, 1.0, 0.0, 1.0)), r"trap=\(2.0, 1.0"),
    (dict(trap=(0.0, 8.0, 2.0, 3.0)), "trap=.*x1 < size"),
    (dict(trap=(0.0, 1.0, 2.0)), "trap="),
    (dict(r_trap=float("nan")), "r_trap=nan"),
    (dict(r_goal=float("inf")), "r_goal=inf"),
])
def test_variant_parameters_validate(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ContinuousPuddleEnv(**kwargs)


@pytest.mark.parametrize("env_id", PUDDLE_IDS)
def test_variants_are_registered_with_the_base_limit_and_time_feature(env_id):
    env = make_env(env_id, "finite")
    assert env.spec.max_episode_steps == PUDDLE_T and env.observation_space.shape == (3,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [0.5 / 8, 0.5 / 8, 1.0])
    base = gym.spec(PUDDLE_ID)
    assert base.kwargs == {} and gym.spec(env_id).entry_point == base.entry_point
