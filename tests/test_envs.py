"""Gymnasium adapters: API conformance, registration, and sampled returns against the exact
``policy_value`` (deterministic worlds exactly, stochastic ones within a Monte-Carlo bound
computed from the exact variance of the return)."""

from __future__ import annotations

import importlib
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings

import rt.tabular.envs as envs
from rt.tabular.envs import ENV_IDS, TabularMDPEnv
from rt.tabular.mdp import MDP
from rt.tabular.solve import as_stochastic, backward_induction, evaluate, policy_value
from rt.tabular.worlds import chain_mdp, paper_puddle_grid, puddle_world, puddle_world_authors
from tests.strategies import mdps


def run_episode(env, policy, seed, rng=None):
    """Return (total reward, number of steps) of one episode; ``policy`` (T, S) or (T, S, A)."""
    s, info = env.reset(seed=seed)
    assert info == {"t": 0}
    total, t = 0.0, 0
    while True:
        if policy.ndim == 3:
            a = int(rng.choice(policy.shape[2], p=policy[t, s]))
        else:
            a = int(policy[t, s])
        s, r, terminated, truncated, info = env.step(a)
        total += r
        t += 1
        assert info["t"] == t
        if terminated or truncated:
            return total, t


def return_moments(mdp: MDP, policy: np.ndarray) -> tuple[float, float]:
    """Exact mean and variance of the total reward from ``mu`` (second-moment recursion)."""
    pi = as_stochastic(mdp, policy)
    V = evaluate(mdp, pi, 1.0)
    M = mdp.R_T**2
    for t in range(mdp.T - 1, -1, -1):
        R = mdp.R[t]
        M = np.einsum("sa,sa->s", pi[t], R**2 + 2 * R * mdp.expect(V[t + 1]) + mdp.expect(M))
    mean = float(mdp.mu @ V[0])
    return mean, float(mdp.mu @ M) - mean**2


# ---------------------------------------------------------------------------------- API
@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_registered_envs_pass_the_gymnasium_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped)
    assert isinstance(env.unwrapped, TabularMDPEnv)
    mdp = env.unwrapped.mdp
    assert env.observation_space == gym.spaces.Discrete(mdp.S)
    assert env.action_space == gym.spaces.Discrete(mdp.A)


def test_stochastic_env_passes_the_checker_and_kwargs_pass_through():
    env = gym.make("rt/Chain-v0", N=5, T=7, slip=0.3)
    check_env(env.unwrapped)
    assert env.observation_space.n == 5 and env.unwrapped.mdp.T == 7
    puddle = gym.make("rt/PuddleWorld-v0", slip=0.1, T=30).unwrapped
    assert puddle.mdp.T == 30 and puddle.grid == paper_puddle_grid()
    assert gym.make("rt/PuddleWorldAuthors-v0").unwrapped.grid.S == 36


def test_every_registry_world_is_registered_with_its_defaults():
    from rt.tabular.worlds import WORLDS

    assert ENV_IDS == {w.env_id: name for name, w in WORLDS.items()}
    for env_id, name in ENV_IDS.items():
        env = gym.make(env_id).unwrapped
        mdp, grid = WORLDS[name].build()
        assert env.grid == grid
        assert (env.mdp.S, env.mdp.A, env.mdp.T) == (mdp.S, mdp.A, mdp.T)
        np.testing.assert_array_equal(env.mdp.R, mdp.R)
    assert gym.make("rt/Chain-v0").unwrapped.mdp.T == 20  # the chain's T = 2 N
    with pytest.raises(ValueError, match="world 'chain' has no parameter 'grid'"):
        gym.make("rt/Chain-v0", grid=paper_puddle_grid())


def test_registration_is_idempotent_and_module_prefixed_ids_work():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(envs)
        envs.register_envs()
    assert all(env_id in gym.registry for env_id in ENV_IDS)
    env = gym.make("rt.tabular.envs:rt/FourState-v0")
    assert env.observation_space.n == 4


def test_same_seed_same_episode():
    mdp = puddle_world(slip=0.5)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 4, size=mdp.T)

    def trace(seed):
        env = TabularMDPEnv(mdp)
        out = [env.reset(seed=seed)[0]]
        for a in actions:
            s, r, te, tr, _ = env.step(int(a))
            out += [s, r]
            if te or tr:
                break
        return out

    assert trace(3) == trace(3)
    assert trace(3) != trace(4)


def test_episode_flags_and_errors():
    env = TabularMDPEnv(chain_mdp(3, 5))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action = 2"):
        env.step(2)
    _, r1, te, tr, _ = env.step(0)
    _, r2, te, tr, info = env.step(0)
    assert (r1, r2, te, tr, info) == (-1.0, -1.0, True, False, {"t": 2, "tail_reward": 0.0})
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    for _ in range(5):
        _, _, te, tr, _ = env.step(1)  # back: never arrives
    assert (te, tr) == (False, True)
    with pytest.raises(ValueError, match="grid has S"):
        TabularMDPEnv(chain_mdp(3, 5), grid=paper_puddle_grid())


def test_action_dependent_reward_in_a_terminal_state_is_refused():
    mdp = chain_mdp(3, 4)
    r = np.array(mdp.R[0])
    r[2, 1] = 5.0  # terminal S_N pays for 'back' only
    with pytest.raises(ValueError, match="terminal state 2"):
        TabularMDPEnv(mdp.with_reward(r, reward_kind="state_action"))


# ---------------------------------------------------------------------------------- returns
@pytest.mark.parametrize(
    "mdp, gamma",
    [
        (puddle_world(), 0.5),  # stays in the puddle: -11
        (puddle_world(), 0.9),  # optimal: -6.5
        (puddle_world(), 0.0),  # ties, smallest index: up the left wall, -19
        (puddle_world_authors(), 1.0),
        (chain_mdp(6, 10), 1.0),
        (chain_mdp(6, 3), 1.0),  # truncated before S_N
    ],
)
def test_deterministic_worlds_return_exactly_the_policy_value(mdp, gamma):
    policy = backward_induction(mdp, gamma).policy
    total, _ = run_episode(TabularMDPEnv(mdp), policy, seed=0)
    assert total == policy_value(mdp, policy, 1.0)


def test_terminal_and_final_rewards_are_paid_as_the_tail():
    # state reward with a non-zero goal reward and R_T: tail = (T - k) r_goal + r_goal
    mdp = puddle_world(r_goal=2.0, T=12)
    policy = backward_induction(mdp, 1.0).policy
    env = TabularMDPEnv(mdp)
    env.reset(seed=0)
    rewards, tails = [], []
    for t in range(mdp.T):
        _, r, te, tr, info = env.step(int(policy[t, env.state]))
        rewards.append(r)
        tails.append(info["tail_reward"])
        if te or tr:
            break
    k = len(rewards)  # reached the wall after k moves
    assert te and tails[:-1] == [0.0] * (k - 1) and tails[-1] == (mdp.T - k + 1) * 2.0
    assert sum(rewards) == policy_value(mdp, policy, 1.0)


@settings(max_examples=40)
@given(mdp=mdps(max_S=4, max_A=3, max_T=4, deterministic=True))
def test_random_deterministic_mdps_match_exactly(mdp):
    policy = backward_induction(mdp, 0.7).policy
    env = TabularMDPEnv(mdp)
    for s0 in np.flatnonzero(mdp.mu):
        # start in s0: reuse the MDP with a point mass, values compared from s0
        point = MDP(P=mdp.P, R=mdp.R, R_T=mdp.R_T, T=mdp.T, mu=np.eye(mdp.S)[s0],
                    terminal=mdp.terminal)
        env = TabularMDPEnv(point)
        total, steps = run_episode(env, policy, seed=0)
        assert steps == mdp.T
        assert total == pytest.approx(evaluate(mdp, policy)[0, s0], abs=1e-12)


N_EPISODES = 3000
Z = 4.5  # a correct env fails with probability < 1e-5 per seed (normal approximation)


@pytest.mark.parametrize(
    "mdp, stochastic_policy",
    [
        (puddle_world(slip=0.3), False),
        (puddle_world_authors(slip=0.2), False),
        (chain_mdp(6, 12, slip=0.4), True),
        (chain_mdp(5, 8, step_reward=0.0, goal_reward=1.0, slip=0.3), True),
    ],
)
def test_stochastic_worlds_sample_the_policy_value(mdp, stochastic_policy):
    """Sample mean within Z standard errors of the exact mean; sample variance close to the
    exact variance (the per-seed outcome is fixed, the bound says why it is not luck)."""
    if stochastic_policy:
        policy = np.full((mdp.T, mdp.S, mdp.A), 1.0 / mdp.A)
        policy[:, :, 0] += 0.2
        policy /= policy.sum(axis=2, keepdims=True)
    else:
        policy = backward_induction(mdp, 0.9).policy
    mean, var = return_moments(mdp, policy)
    assert var > 0
    env = TabularMDPEnv(mdp)
    rng = np.random.default_rng(1)
    returns = np.array([run_episode(env, policy, seed=i, rng=rng)[0] for i in range(N_EPISODES)])
    assert mean == pytest.approx(policy_value(mdp, policy, 1.0))
    assert abs(returns.mean() - mean) <= Z * np.sqrt(var / N_EPISODES)
    assert returns.var(ddof=1) == pytest.approx(var, rel=0.15)
