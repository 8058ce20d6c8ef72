"""The Stable-Baselines3 plug-in of reward tweaking (:mod:`rt.deep.sb3`).

Tiny budgets on the continuous puddle (rt.deep.envs, mode "finite"): SB3's TD3 and SAC with
a 16-16 tweaker for a few hundred steps. What is checked:

* the rewards SB3's ``train()`` receives from its replay buffer are ``r~(s_t)`` of the
  batch's observations (computed here from the batch, with the model's current tweaker),
  transformed as :func:`rt.deep.tweaker.reward_as_used` says -- and the env's reward,
  recomputed from the puddle's geometry, before the warm-up ends; a tweaked model before
  its warm-up is SB3's plain algorithm, parameter for parameter;
* the tweaker's parameters change, and every update is rt's: its loss is
  :func:`rt.deep.tweaker.ranking_loss` recomputed on the same segments and pairs, its
  segments are consecutive stored transitions of one training episode with the relabelled
  remaining time;
* SAC runs with it; save / load (and the replay buffer's) keep r~, its optimizer and its
  streams; and the refusals.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

pytestmark = pytest.mark.deep

LEARNING_STARTS = 100


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _tweak(**kw):
    from rt.deep.config import TweakerConfig

    opts = {"every": 2, "segments": 16, "max_len": 20, "pairs": 128, "hidden": (16, 16),
            "warmup": 200, "holdout_every": 0, "precision": "fp32", **kw}
    return TweakerConfig(**opts)


def _env():
    from rt.deep.envs import PUDDLE_ID, make_env

    return make_env(PUDDLE_ID, "finite")


def _sb3_kwargs(**kw):
    return {"learning_starts": LEARNING_STARTS, "batch_size": 32, "gamma": 0.5,
            "policy_kwargs": {"net_arch": [16, 16]}, "seed": 0, "device": "cpu",
            "verbose": 0, **kw}


def _model(algo_name="TD3", tweak=None, **kw):
    import stable_baselines3

    from rt.deep.sb3 import tweaked

    algo = getattr(stable_baselines3, algo_name)
    return tweaked(algo, "MlpPolicy", _env(), tweak=tweak or _tweak(), **_sb3_kwargs(**kw))


def _env_reward(next_obs: np.ndarray) -> np.ndarray:
    """The puddle's reward of entering ``s_{t+1}``: -1 ordinary, -0.5 puddle, 0 goal."""
    size = 8.0
    pos = next_obs[:, :2] * size
    puddle = (pos[:, 0] >= 1) & (pos[:, 0] <= 5) & (pos[:, 1] >= 1) & (pos[:, 1] <= 5)
    return np.where(pos[:, 0] >= size, 0.0, np.where(puddle, -0.5, -1.0))


def _spy_batches(model, tweaker=None) -> list[dict]:
    """Record every minibatch SB3's ``train()`` draws, with r~ of its observations computed
    at that moment by ``tweaker`` (default: a copy of the model's current tweaker)."""
    seen: list[dict] = []
    buf = model.replay_buffer
    sample = buf.sample

    def spy(*args, **kwargs):
        out = sample(*args, **kwargs)
        with torch.no_grad():
            net = copy.deepcopy(model.tweaker) if tweaker is None else tweaker
            r_tilde = net(out.observations).numpy()
        seen.append({"t": model.num_timesteps - 1, "reward": out.rewards.numpy()[:, 0],
                     "r_tilde": r_tilde, "next_obs": out.next_observations.numpy()})
        return out

    buf.sample = spy
    return seen


# ---------------------------------------------------------------------------- (a) wiring
@pytest.mark.parametrize("combine,standardize", [("replace", False), ("add", False),
                                                 ("replace", True)])
def test_td3_trains_on_r_tilde_of_the_batch_states_after_the_warmup(combine, standardize):
    tweak = _tweak(combine=combine, standardize=standardize)
    model = _model(tweak=tweak)
    seen = _spy_batches(model)
    n = 400
    model.learn(total_timesteps=n)

    assert len(seen) == n - LEARNING_STARTS  # one batch per env step after learning_starts
    before = [b for b in seen if b["t"] < tweak.warmup]
    after = [b for b in seen if b["t"] >= tweak.warmup]
    assert len(before) == tweak.warmup - LEARNING_STARTS and len(after) == n - tweak.warmup
    for b in before:  # the env's reward, as plain SB3
        np.testing.assert_allclose(b["reward"], _env_reward(b["next_obs"]), atol=1e-6)
    for b in after:
        r, rt_ = _env_reward(b["next_obs"]), b["r_tilde"].astype(np.float64)
        if standardize:
            rt_ = (rt_ - rt_.mean()) / rt_.std() * r.std() + r.mean()
        want = rt_ if combine == "replace" else r + rt_
        np.testing.assert_allclose(b["reward"], want, rtol=1e-5, atol=1e-5)
        assert not np.allclose(b["reward"], r, atol=1e-3)  # not the env's reward
    assert model.replay_buffer.r_tilde_active
    assert (model.replay_buffer.reward_affine is not None) == standardize


def test_before_its_warmup_a_tweaked_td3_is_sb3s_td3():
    from stable_baselines3 import TD3

    n = 250
    tweaked = _model(tweak=_tweak(warmup=n))
    tweaked.learn(total_timesteps=n)
    plain = TD3("MlpPolicy", _env(), **_sb3_kwargs(
        replay_buffer_kwargs={"handle_timeout_termination": False}))
    plain.learn(total_timesteps=n)
    assert tweaked.tweak_updates > 0  # r~ was trained, with its own random streams ...
    for (k, a), b in zip(plain.policy.state_dict().items(),
                         tweaked.policy.state_dict().values(), strict=True):
        assert torch.equal(a, b), k  # ... and SB3's run is unchanged, draw for draw


# ---------------------------------------------------------------------- (b) the tweaker
def test_tweaker_updates_are_rts_ranking_steps_on_stored_segments(monkeypatch):
    import rt.deep.sb3 as sb3
    from rt.deep.pairs import PairSampler
    from rt.deep.tweaker import evaluate_on_segments, ranking_loss

    tweak = _tweak(holdout_every=3, every=4)
    model = _model(tweak=tweak)
    calls = []
    real = sb3.tweaker_update

    def spy(tweaker, optimizer, segments, gamma, n_pairs, generator, **kw):
        before = copy.deepcopy(tweaker)
        gen = torch.Generator()
        gen.set_state(generator.get_state())
        st = real(tweaker, optimizer, segments, gamma, n_pairs, generator, **kw)
        calls.append((before, gen, segments, gamma, n_pairs, kw, st))
        return st

    monkeypatch.setattr(sb3, "tweaker_update", spy)
    p0 = [p.detach().clone() for p in model.tweaker.parameters()]
    n = 300
    model.learn(total_timesteps=n)

    # one step every 4 env steps from SB3's first gradient step on
    assert len(calls) == model.tweak_updates == len(range(LEARNING_STARTS, n, tweak.every))
    assert any(not torch.equal(a, b) for a, b in zip(p0, model.tweaker.parameters(),
                                                    strict=True))
    buf = model.replay_buffer
    T = model.tweak_time_limit
    assert T == 100
    obs, rew, ep = buf.observations[:n, 0], buf.rewards[:n, 0], buf.episode_ids[:n]
    for before, gen, segs, gamma, n_pairs, kw, st in calls[::10]:
        assert gamma == model.gamma and n_pairs == tweak.pairs
        assert kw["sampler"] == PairSampler(tweak.pairing)
        assert kw["subsample"] == tweak.subsample
        with torch.no_grad():
            loss, ref = ranking_loss(evaluate_on_segments(before, segs), segs.reward,
                                     segs.mask, gamma, n_pairs, None,
                                     pairs=kw["sampler"].draw(segs, n_pairs, gen))
        assert st.n_pairs == ref.n_pairs > 0
        assert st.loss == pytest.approx(float(loss), rel=1e-6)
        for i in range(segs.obs.shape[0]):  # consecutive stored steps of one train episode
            length = int(segs.length[i])
            s = segs.obs[i, :length].numpy()
            np.testing.assert_allclose(s[:, -1], (length - np.arange(length)) / T, rtol=1e-6)
            starts = [g for g in range(n - length + 1)
                      if np.array_equal(obs[g:g + length, :-1], s[:, :-1])
                      and np.array_equal(rew[g:g + length], segs.reward[i, :length].numpy())
                      and len(set(ep[g:g + length])) == 1 and ep[g] % 3 != 0]
            assert starts, f"segment {i} is not a run of stored transitions of a train episode"


# -------------------------------------------------------------------------------- (c) SAC
def test_sac_with_the_plug_in():
    tweak = _tweak(warmup=150)
    model = _model("SAC", tweak=tweak)
    seen = _spy_batches(model)
    model.learn(total_timesteps=250)
    after = [b for b in seen if b["t"] >= tweak.warmup]
    assert after and model.tweak_updates == len(range(LEARNING_STARTS, 250, tweak.every))
    for b in after:
        np.testing.assert_allclose(b["reward"], b["r_tilde"], rtol=1e-5, atol=1e-6)
    assert model._n_updates == 250 - LEARNING_STARTS


# -------------------------------------------------------------------------- (d) save/load
def test_save_and_load_keep_r_tilde_its_optimizer_and_streams(tmp_path):
    from rt.deep.sb3 import TweakedTD3

    model = _model(tweak=_tweak(warmup=150))
    model.learn(total_timesteps=250)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")

    loaded = TweakedTD3.load(tmp_path / "model.zip", env=_env(), device="cpu")
    assert loaded.tweak == model.tweak and loaded.tweak_time_limit == 100
    assert loaded.tweak_updates == model.tweak_updates > 0
    for k, v in model.tweaker.state_dict().items():
        assert torch.equal(v, loaded.tweaker.state_dict()[k]), k
    a, b = model.tweak_optimizer.state_dict(), loaded.tweak_optimizer.state_dict()
    assert a["param_groups"] == b["param_groups"]
    for i, s in a["state"].items():
        assert torch.equal(s["exp_avg"], b["state"][i]["exp_avg"])
        assert torch.equal(s["exp_avg_sq"], b["state"][i]["exp_avg_sq"])
    assert torch.equal(model.tweak_gen.get_state(), loaded.tweak_gen.get_state())
    assert model.tweak_rng.bit_generator.state == loaded.tweak_rng.bit_generator.state
    # the fresh (empty) buffer of the loaded model uses the loaded r~
    assert loaded.replay_buffer.tweaker is loaded.tweaker

    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    buf = loaded.replay_buffer
    assert buf.tweaker is loaded.tweaker  # re-attached, not a pickled copy
    np.testing.assert_array_equal(buf.episode_ids, model.replay_buffer.episode_ids)
    assert buf.transitions_added == 250 and buf.next_episode == model.replay_buffer.next_episode
    with open(tmp_path / "buffer.pkl", "rb") as f:
        assert pickle.load(f).tweaker is None
    assert buf.has_split("train", 0) and buf.has_split("heldout", 3)

    # the loaded model continues with that r~ (no ranking step in these 20 steps): its
    # batches are r~ of the saved model
    loaded.tweak = dataclasses.replace(loaded.tweak, every=10_000)
    loaded.replay_buffer.tweak = loaded.tweak
    seen = _spy_batches(loaded, copy.deepcopy(model.tweaker))
    loaded.learn(total_timesteps=20, reset_num_timesteps=False)
    assert len(seen) == 20 and loaded.num_timesteps == 270
    for b in seen:
        np.testing.assert_allclose(b["reward"], b["r_tilde"], rtol=1e-6)
    buf.reset()  # SB3's reset empties the episode bookkeeping too
    assert buf.transitions_added == buf.next_episode == 0 and not buf.has_split("all", 0)


# ------------------------------------------------------------------------- (e) refusals
def test_refusals():
    import gymnasium as gym
    from stable_baselines3 import PPO, TD3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.her import HerReplayBuffer

    from rt.deep.envs import PUDDLE_ID
    from rt.deep.sb3 import tweaked, tweaked_class

    kw = _sb3_kwargs()
    for env in (gym.make(PUDDLE_ID), PUDDLE_ID):  # no remaining-time feature
        with pytest.raises(ValueError, match=r"env='rt/ContinuousPuddle-v0'.*remaining-time"
                                             r".*make_env\('rt/ContinuousPuddle-v0', 'finite'\)"):
            tweaked(TD3, "MlpPolicy", env, tweak=_tweak(), **kw)
    with pytest.raises(ValueError, match="n_envs=2"):
        tweaked(TD3, "MlpPolicy", make_vec_env(_env, n_envs=2), tweak=_tweak(), **kw)
    with pytest.raises(ValueError, match="algo=PPO.*off-policy"):
        tweaked_class(PPO)
    with pytest.raises(ValueError, match="replay_buffer_class=HerReplayBuffer"):
        tweaked(TD3, "MlpPolicy", _env(), tweak=_tweak(), replay_buffer_class=HerReplayBuffer,
                **kw)
    with pytest.raises(ValueError, match="n_steps=3"):
        tweaked(TD3, "MlpPolicy", _env(), tweak=_tweak(), n_steps=3, **kw)
    with pytest.raises(ValueError, match="tweak_holdout_every=1"):
        tweaked(TD3, "MlpPolicy", _env(), tweak=_tweak(holdout_every=1), **kw)
    with pytest.raises(ValueError, match="tweak=.*TweakerConfig"):
        tweaked(TD3, "MlpPolicy", _env(), tweak={"lr": 1e-3}, **kw)
    # gymnasium's elapsed time t / T is not rt's remaining time (T - t) / T, though the
    # spaces are equal: refused at construction and by set_env
    elapsed = gym.wrappers.TimeAwareObservation(gym.make(PUDDLE_ID), normalize_time=True)
    assert elapsed.observation_space == _env().observation_space
    with pytest.raises(ValueError, match="env='rt/ContinuousPuddle-v0'.*remaining-time"):
        tweaked(TD3, "MlpPolicy", elapsed, tweak=_tweak(), **kw)
    model = _model()
    with pytest.raises(ValueError, match="env='rt/ContinuousPuddle-v0'.*remaining-time"):
        model.set_env(elapsed)
