"""Time feature, bootstrap rule and the continuous puddle testbed (rt.deep.envs)."""

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp

from rt.deep.envs import (
    PUDDLE_ID,
    PUDDLE_T,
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


def puddle_grid_mdp() -> MDP:
    """The env restricted to positions on a 0.5-grid and actions in {-1, -0.5, 0, 0.5, 1}^2,
    built by calling the env's own ``step`` on every (state, action)."""
    env = ContinuousPuddleEnv()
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
