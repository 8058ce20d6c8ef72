"""TD3 update: the bootstrap contract at the time limit, the reward override, learning,
validation of every option.

Small networks (32-32), batch 64, lr 2e-3 and Polyak rate 0.1 (paper: 256-256, 256, 3e-4,
0.005) in the critic-fit tests so that they run in seconds; the update itself is the
production ``TD3Agent.update``.  Equality with the
per-network reference (``tests/td3_reference.py``) is in ``tests/test_fast_paths.py``.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from rt.deep.buffer import EpisodeReplayBuffer
from rt.deep.config import TD3Config, TrainConfig
from rt.deep.envs import PUDDLE_ID, RemainingTime, bootstrap_mask
from rt.deep.nets import policy_action
from rt.deep.td3 import TD3Agent
from rt.deep.train import train
from tests.test_device import flat_state

torch.set_num_threads(1)


class ConstantReward(gym.Env):
    """Reward 1 every step, never terminates; a 1-D observation that carries no information."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), 1.0, False, False, {}


def filled_buffer(mode: str, T: int, episodes: int, seed: int = 0):
    env = TimeLimit(ConstantReward(), T)
    if mode == "finite":
        env = RemainingTime(env, T)
    d = env.observation_space.shape[0]
    buf = EpisodeReplayBuffer(d, 1, T * episodes, time_feature=mode == "finite",
                              time_limit=T if mode == "finite" else None)
    rng = np.random.default_rng(seed)
    for _ in range(episodes):
        obs, _ = env.reset()
        done = False
        while not done:
            a = rng.uniform(-1, 1, 1).astype(np.float32)
            nxt, r, terminated, truncated, _ = env.step(a)
            no_bootstrap = bootstrap_mask(terminated, truncated, mode) == 0.0
            buf.add(obs, a, r, nxt, terminated=no_bootstrap, episode_end=terminated or truncated)
            obs = nxt
            done = terminated or truncated
    return buf, d


def fit_critic(mode: str, gamma: float, T: int, updates: int, reward_scale: float = 1.0):
    torch.manual_seed(0)
    buf, d = filled_buffer(mode, T, episodes=20)
    agent = TD3Agent(d, 1, TD3Config(hidden=(32, 32), lr=2e-3, tau=0.1))
    rng, gen = np.random.default_rng(1), torch.Generator().manual_seed(1)
    for i in range(updates):
        batch = buf.sample(64, rng)
        reward = None if reward_scale == 1.0 else reward_scale * torch.ones_like(batch.reward)
        agent.update(batch, gamma, reward, update_actor=i % 2 == 1, generator=gen)
    return agent


def critic_at(agent, obs: np.ndarray) -> np.ndarray:
    o = torch.as_tensor(obs, dtype=torch.float32)
    q = agent.q_values(o, torch.zeros(len(o), 1))
    assert q.shape == (2, len(o))
    return torch.min(q[0], q[1]).numpy()


@pytest.mark.parametrize("reward_scale", [1.0, 0.5])
def test_finite_horizon_critic_matches_truncated_geometric_sum(reward_scale):
    """With the time feature and no bootstrap at T: Q(s_t) -> c (1 - gamma^(T-t)) / (1 - gamma).

    ``reward_scale = 0.5`` passes the reward as TD3Agent.update's override (the r~ path): the
    critic must follow the override, not the stored reward 1.
    """
    gamma, T = 0.9, 10
    agent = fit_critic("finite", gamma, T, updates=1000, reward_scale=reward_scale)
    t = np.arange(T)
    obs = np.stack([np.zeros(T), (T - t) / T], axis=1)
    expected = reward_scale * (1 - gamma ** (T - t)) / (1 - gamma)
    np.testing.assert_allclose(critic_at(agent, obs), expected, atol=0.25 * reward_scale)


def test_infinite_horizon_critic_bootstraps_through_time_limit():
    """Without the time feature, the time limit bootstraps: Q -> 1 / (1 - gamma) = 10,
    far from the finite-horizon value at t = 0, (1 - 0.9^10) / 0.1 = 6.51."""
    gamma, T = 0.9, 10
    agent = fit_critic("infinite", gamma, T, updates=1000)
    np.testing.assert_allclose(critic_at(agent, np.zeros((1, 1))), [1 / (1 - gamma)], atol=0.3)


def test_policy_delay_only_touches_actor_and_targets_when_asked():
    torch.manual_seed(0)
    buf, d = filled_buffer("finite", 5, episodes=4)
    agent = TD3Agent(d, 1, TD3Config(hidden=(16, 16)))
    rng = np.random.default_rng(0)
    snap = flat_state(agent)
    info = agent.update(buf.sample(32, rng), 0.9, update_actor=False)
    assert "actor_loss" not in info
    now = flat_state(agent)
    changed = {k.split(".")[0] for k in snap if not torch.equal(snap[k], now[k])}
    assert changed == {"critic", "critic_opt"}
    info = agent.update(buf.sample(32, rng), 0.9, update_actor=True)
    assert "actor_loss" in info
    now = flat_state(agent)
    changed = {k.split(".")[0] for k in snap if not torch.equal(snap[k], now[k])}
    assert changed == {"actor", "critic", "actor_target", "critic_target", "actor_opt",
                       "critic_opt"}
    assert agent.get_state()["critic_opt"]["step"] == 2
    assert agent.get_state()["actor_opt"]["step"] == 1


def test_td3_update_validates():
    buf, d = filled_buffer("finite", 5, episodes=1)
    agent = TD3Agent(d, 1, TD3Config(hidden=(8,)))
    batch = buf.sample(4, np.random.default_rng(0))
    with pytest.raises(ValueError, match="gamma=1.5"):
        agent.update(batch, 1.5)
    with pytest.raises(ValueError, match=r"reward has shape \(3,\)"):
        agent.update(batch, 0.9, reward=torch.ones(3))
    with pytest.raises(ValueError, match="obs_dim=0"):
        TD3Agent(0, 1)


@pytest.mark.parametrize("options, message", [
    (dict(hidden=()), "hidden=()"),
    (dict(hidden=(32, 0)), "hidden=0"),
    (dict(hidden=(32, 1.5)), "hidden=1.5"),
    (dict(lr=0.0), "lr=0.0"),
    (dict(lr=float("nan")), "lr=nan"),
    (dict(tau=2.0), r"tau=2.0, expected 0.0 < tau <= 1.0"),
    (dict(tau=0.0), "tau=0.0"),
    (dict(policy_noise=-0.1), "policy_noise=-0.1"),
    (dict(policy_noise=float("inf")), "policy_noise=inf"),
    (dict(noise_clip=-1.0), "noise_clip=-1.0"),
    (dict(expl_noise=float("-inf")), "expl_noise=-inf"),
    (dict(policy_delay=0), "policy_delay=0"),
    (dict(policy_delay=2.0), "policy_delay=2.0"),
    (dict(precision="fp16"), "precision='fp16'"),
    (dict(compile=1), "compile=1"),
])
def test_td3_config_validates_every_option(options, message):
    with pytest.raises(ValueError, match=message):
        TD3Config(**options)


def test_td3_config_defaults_are_the_td3_papers():
    cfg = TD3Config(hidden=[64, 64])  # a list (command line) becomes a tuple
    assert cfg.hidden == (64, 64)
    d = TD3Config()
    assert (d.hidden, d.lr, d.tau, d.policy_noise, d.noise_clip, d.policy_delay,
            d.expl_noise, d.precision, d.compile) == ((256, 256), 3e-4, 0.005, 0.2, 0.5, 2,
                                                      0.1, "fp32", False)


def random_policy_return(episodes: int = 50) -> float:
    env = gym.make(PUDDLE_ID)
    rng = np.random.default_rng(0)
    totals = []
    for i in range(episodes):
        env.reset(seed=i)
        total, done = 0.0, False
        while not done:
            _, r, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2))
            total += r
            done = terminated or truncated
        totals.append(total)
    return float(np.mean(totals))


def test_td3_learns_the_puddle_testbed(tmp_path):
    """gamma = 0.99 (above gamma_crit ~ 0.707): the deterministic policy reaches the goal.
    Random actions score about -80; the best path -4.5, straight along the bottom -7."""
    random_return = random_policy_return()
    assert random_return < -60
    cfg = TrainConfig.flat(env=PUDDLE_ID, gamma=0.99, total_steps=4000, start_steps=500,
                           hidden=(32, 32), batch_size=64, eval_every=1000,
                           eval_episodes=1, final_episodes=2, run_dir=str(tmp_path / "run"),
                           progress=False, checkpoint_every=10_000)
    run_dir = train(cfg)
    import json

    final = json.loads((run_dir / "final.json").read_text())
    assert final["last"]["mean"] >= -10.0 > random_return + 50


@pytest.mark.parametrize("hidden", [(8,), (16, 16), (32, 8, 4)])
def test_policy_action_is_the_actor_module(hidden):
    """The per-step fast path gives exactly the module's numbers, also after an update."""
    torch.manual_seed(0)
    agent = TD3Agent(5, 2, TD3Config(hidden=hidden))
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs = rng.standard_normal(5)  # float64, as gymnasium returns it
        with torch.no_grad():
            want = agent.actor(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
        got = policy_action(agent.actor, obs)
        assert got.dtype == np.float32 and got.shape == (2,)
        np.testing.assert_array_equal(got, want)
        with torch.no_grad():  # parameters change in place between steps, as in training
            for p in agent.actor.parameters():
                p.add_(0.1 * torch.randn_like(p))
