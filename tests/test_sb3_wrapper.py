"""A learned r~ used by another library: Stable-Baselines3's TD3 on the wrapped testbed.

:class:`rt.deep.wrappers.LearnedReward` is the way users of other libraries apply a run's r~.
This trains SB3's TD3 for a few hundred steps on the continuous puddle wrapped with a
(seeded, untrained) tweaker and checks that what SB3 learned from -- the rewards in its
replay buffer -- is r~ of the state each action was taken in, computed independently from
the stored observations, and not the env's reward.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

pytestmark = pytest.mark.deep


def _tweaker(obs_dim: int):
    from rt.deep.tweaker import RewardTweaker

    torch.manual_seed(3)
    return RewardTweaker(obs_dim, (16, 16))


@pytest.mark.parametrize("mode", ["replace", "add"])
def test_sb3_td3_learns_from_r_tilde_of_the_wrapped_testbed(mode):
    from stable_baselines3 import TD3

    from rt.deep.envs import PUDDLE_ID, make_env
    from rt.deep.wrappers import LearnedReward

    torch.set_num_threads(1)
    env = make_env(PUDDLE_ID, "finite")  # observations carry the remaining time
    tweaker = _tweaker(int(env.observation_space.shape[0]))
    wrapped = LearnedReward(env, tweaker, mode, time_limit=100)
    n = 300
    model = TD3("MlpPolicy", wrapped, learning_starts=100, train_freq=1, gradient_steps=1,
                batch_size=32, policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu",
                verbose=0)
    model.learn(total_timesteps=n)

    buf = model.replay_buffer
    obs = buf.observations[:n, 0].astype(np.float32)  # s_t of each stored transition
    nxt = buf.next_observations[:n, 0].astype(np.float32)
    stored = buf.rewards[:n, 0]
    with torch.no_grad():
        r_tilde = tweaker(torch.from_numpy(obs)).numpy()
        r_tilde_next = tweaker(torch.from_numpy(nxt)).numpy()
    # the env's own reward of entering s_{t+1}: -1 ordinary, -0.5 puddle, 0 goal
    size = 8.0
    pos = nxt[:, :2] * size
    in_puddle = (pos[:, 0] >= 1) & (pos[:, 0] <= 5) & (pos[:, 1] >= 1) & (pos[:, 1] <= 5)
    r_env = np.where(pos[:, 0] >= size, 0.0, np.where(in_puddle, -0.5, -1.0))
    want = r_tilde if mode == "replace" else r_env + r_tilde
    np.testing.assert_allclose(stored, want, rtol=1e-5, atol=1e-6)
    # and not r~ of the next state, nor the env's reward alone
    assert not np.allclose(stored, r_tilde_next if mode == "replace" else r_env + r_tilde_next,
                           atol=1e-4)
    assert not np.allclose(stored, r_env, atol=1e-4)
    assert model.num_timesteps == n and model._n_updates > 0  # SB3 did train on them
