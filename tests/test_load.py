"""rt.deep.load_run, rt.deep.wrappers.LearnedReward and ``rt deep eval`` on a tiny run.

One TINY continuous-puddle run with tweaking (and one shorter without) is trained once; the
loaded policy and r~ are compared bit for bit with the trainer's own networks, rebuilt from
the run's checkpoint by :class:`rt.deep.train.Trainer`.
"""

import copy
import json
import math
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from rt.cli import main as cli_main
from rt.deep import checkpoints, load_run, run_files, runs
from rt.deep.commands.eval import check_video, evaluate_run
from rt.deep.config import TrainConfig
from rt.deep.envs import PUDDLE_ID, make_env
from rt.deep.evaluate import ActionScale, eval_seeds, evaluate
from rt.deep.load import Policy, with_time
from rt.deep.nets import policy_action
from rt.deep.train import Trainer, train
from rt.deep.wrappers import LearnedReward
from tests.conftest import TINY

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tweak_run(tiny_run, tmp_path_factory):
    """(run folder, Trainer holding the run's last state, rebuilt from checkpoint.pt)."""
    base = tmp_path_factory.mktemp("load")
    run_dir = tiny_run
    cfg = TrainConfig.flat(**TINY, seed=1, run_dir=str(run_dir))
    (base / "scratch").mkdir()
    trainer = Trainer(cfg.replace(run_dir=str(base / "scratch")), base / "scratch")
    trainer.load_state_dict(checkpoints.load(run_dir / runs.CHECKPOINT))
    return run_dir, trainer


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("plain")
    opts = {**TINY, "tweak": False, "total_steps": 200, "start_steps": 100, "eval_every": 200}
    return train(TrainConfig.flat(**opts, seed=2, run_dir=str(base / "run")))


def rollout(seed=0, steps=30):
    """Base-env observations, their step numbers and the time-augmented observations of
    make_env (what training stores), along one random-action episode prefix."""
    rng = np.random.default_rng(seed)
    base, wrapped = gym.make(PUDDLE_ID), make_env(PUDDLE_ID, "finite")
    o, _ = base.reset(seed=seed)
    w, _ = wrapped.reset(seed=seed)
    raw, aug, ts, actions = [o], [w], [0], []
    for t in range(1, steps):
        a = rng.uniform(-1, 1, 2).astype(np.float32) * np.float32(0.3)
        o, _, term, trunc, _ = base.step(a)
        w, *_ = wrapped.step(a)
        raw.append(o), aug.append(w), ts.append(t), actions.append(a)
        assert not (term or trunc)
    return np.array(raw), np.array(aug), np.array(ts), actions


def test_time_feature_is_the_one_of_training(tweak_run):
    _, trainer = tweak_run
    raw, aug, ts, _ = rollout()
    assert np.array_equal(with_time(raw, ts, trainer.T), aug)
    stored = trainer.buffer.obs[: trainer.buffer.size]  # s_t as the critic target sees them
    t = np.rint((1 - stored[:, -1]) * trainer.T).astype(int)
    assert np.array_equal(with_time(stored[:, :-1], t, trainer.T), stored)


def test_last_policy_is_the_trainers_actor(tweak_run):
    run_dir, trainer = tweak_run
    run = load_run(run_dir, "last")
    assert run.step == trainer.step == TINY["total_steps"] and run.which == "last"
    assert run.config == TrainConfig.from_saved(run_files.read_config(run_dir))
    rows = run_files.read_evals(run_dir)
    assert [r.keys() for r in run.evals] == [r.keys() for r in rows]
    for got, row in zip(run.evals, rows, strict=True):
        np.testing.assert_array_equal(list(got.values()), list(row.values()))  # NaN == NaN
    assert run.final["best"]["episodes"] == 2
    raw, aug, ts, _ = rollout()
    for o, w, t in zip(raw, aug, ts, strict=True):
        want = trainer.scale(policy_action(trainer.agent.actor, w))
        assert np.array_equal(run.policy.act(o, t), want)
        assert np.array_equal(run.policy.act(w), want)  # time feature already there
    with pytest.raises(ValueError, match="size 5"):
        run.policy.act(np.zeros(5), 0)
    with pytest.raises(ValueError, match="needs its time step t"):
        run.policy.act(raw[0])
    # Stable-Baselines3's shape: (actions, state), one observation or a batch of them
    action, state = run.policy.predict(aug[0])
    assert state is None and np.array_equal(action, run.policy.act(aug[0]))
    batch, state = run.policy.predict(np.stack(aug), state="s", deterministic=False)
    assert state == "s" and batch.shape == (len(aug), len(action)) and batch.dtype == np.float32
    np.testing.assert_allclose(batch, np.stack([run.policy.act(w) for w in aug]), rtol=1e-5,
                               atol=1e-6)
    with pytest.raises(ValueError, match=r"make_env\(id, 'finite'\), or use Policy.act"):
        run.policy.predict(raw[0])


def test_a_saved_policy_loads_back_acting_bit_for_bit(tweak_run, tmp_path):
    """Policy.save writes a plain torch file (torch.load opens it); Policy.load gives the
    same actions on a batch and one at a time; other files and damage are refused."""
    run_dir, _ = tweak_run
    policy = load_run(run_dir, which="last").policy
    path = policy.save(tmp_path / "policy.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["kind"] == Policy.__module__ + ".Policy" and raw["T"] == policy.T
    assert set(raw["actor"]) == set(policy.actor.state_dict())
    assert (raw["hidden"], raw["act_dim"]) == (list(TINY["hidden"]), 2)
    again = Policy.load(path)
    env = make_env(PUDDLE_ID, "finite")
    obs = np.stack([env.observation_space.sample() for _ in range(16)]).astype(np.float32)
    np.testing.assert_array_equal(again.predict(obs)[0], policy.predict(obs)[0])
    np.testing.assert_array_equal(again.act(obs[0]), policy.act(obs[0]))
    with pytest.raises(checkpoints.CheckpointError, match="holds no policy written by"):
        Policy.load(run_dir / runs.LAST)  # a run folder's file: load_run reads it
    data = bytearray(path.read_bytes())
    data[-200] ^= 1
    (tmp_path / "bad.pt").write_bytes(bytes(data))
    with pytest.raises(checkpoints.CheckpointError, match="bad.pt"):
        Policy.load(tmp_path / "bad.pt")


def test_action_scale_maps_the_box_and_names_bad_input():
    space = gym.spaces.Box(np.float32([-2.0, 0.0]), np.float32([2.0, 1.0]))
    scale = ActionScale.from_space(space)
    np.testing.assert_array_equal(scale.mid, [0.0, 0.5])
    np.testing.assert_array_equal(scale.half, [2.0, 0.5])
    np.testing.assert_array_equal(scale(np.array([-1.0, 1.0])), np.float32([-2.0, 1.0]))
    again = ActionScale(scale.mid, scale.half)
    np.testing.assert_array_equal(again(np.array([0.5, -0.5])), scale(np.array([0.5, -0.5])))
    with pytest.raises(ValueError, match="half must be finite and > 0"):
        ActionScale([0.0, 0.0], [1.0, 0.0])
    with pytest.raises(ValueError, match="mid must be finite"):
        ActionScale([math.nan, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"same shape, got mid \(2,\) and half \(3,\)"):
        ActionScale([0.0, 0.0], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="must be bounded"):
        ActionScale.from_space(gym.spaces.Box(-np.inf, np.inf, (2,)))
    with pytest.raises(ValueError, match="high > low"):
        ActionScale.from_space(gym.spaces.Box(np.float32([0.0, -1.0]), np.float32([0.0, 1.0])))


def test_reward_is_the_trainers_tweaker(tweak_run):
    run_dir, trainer = tweak_run
    reward = load_run(run_dir, "last").reward
    raw, aug, ts, _ = rollout()
    with torch.no_grad():
        want = trainer.tweaker(torch.from_numpy(aug)).numpy()
        single = [float(trainer.tweaker(torch.from_numpy(w[None]))[0]) for w in aug]
    assert np.array_equal(reward(raw, ts), want)
    assert [reward(o, t) for o, t in zip(raw, ts, strict=True)] == single
    batch = trainer.buffer.sample(16, np.random.default_rng(0))  # what learn() feeds r~
    with torch.no_grad():
        assert np.array_equal(reward(batch.obs.numpy()), trainer.tweaker(batch.obs).numpy())


def test_best_holds_the_tweaker_of_its_evaluation(tweak_run):
    run_dir, trainer = tweak_run
    best = load_run(run_dir)  # which="best" is the default
    assert best.step == trainer.best_state["step"]
    actor = copy.deepcopy(trainer.agent.actor)
    actor.load_state_dict(trainer.best_state["actor"])
    tweaker = copy.deepcopy(trainer.tweaker)
    tweaker.load_state_dict(trainer.best_state["tweaker"])
    _, aug, _, _ = rollout()
    assert np.array_equal(best.policy.act(aug[3]),
                          trainer.scale(policy_action(actor, aug[3])))
    with torch.no_grad():
        assert np.array_equal(best.reward(aug), tweaker(torch.from_numpy(aug)).numpy())


@pytest.mark.parametrize("on", ["base", "make_env"])
def test_learned_reward_pays_r_tilde_of_s_t(tweak_run, on):
    run_dir, trainer = tweak_run
    run = load_run(run_dir, "last")
    _, aug, _, actions = rollout(seed=3)
    env = gym.make(PUDDLE_ID) if on == "base" else make_env(PUDDLE_ID, "finite")
    replace = LearnedReward(env, run, mode="replace")
    add = LearnedReward(copy.deepcopy(env), run.reward, mode="add")
    # a base env gets the remaining time appended: the agent sees what r~ depends on
    assert replace.observation_space.shape == add.observation_space.shape == (3,)
    obs, _ = replace.reset(seed=3)
    add.reset(seed=3)
    np.testing.assert_array_equal(obs, aug[0])  # (x, y, (T - t) / T), as rt's runs saw it
    with torch.no_grad():
        batched = trainer.tweaker(torch.from_numpy(aug[:-1])).numpy()
    for i, a in enumerate(actions):
        _, r1, *_, info1 = replace.step(a)
        _, r2, *_, info2 = add.step(a)
        with torch.no_grad():  # the critic target's r~(s_t), s_t the state acted in
            want = float(trainer.tweaker(torch.from_numpy(aug[i][None]))[0])
        assert r1 == want == info1["learned_reward"]
        assert r1 == pytest.approx(float(batched[i]), rel=1e-6, abs=1e-7)
        assert info1["true_reward"] == info2["true_reward"] in (-1.0, -0.5)
        assert r2 == info2["true_reward"] + want


def test_learned_reward_from_a_folder_or_a_tweaker(tweak_run):
    run_dir, trainer = tweak_run
    _, aug, _, actions = rollout(seed=4)
    a = LearnedReward(gym.make(PUDDLE_ID), run_dir)  # a folder: its best r~
    b = LearnedReward(gym.make(PUDDLE_ID), load_run(run_dir).reward.tweaker,
                      time_limit=trainer.T)
    a.reset(seed=4), b.reset(seed=4)
    for act in actions[:5]:
        assert a.step(act)[1] == b.step(act)[1]
    with pytest.raises(ValueError, match="mode='both'"):
        LearnedReward(gym.make(PUDDLE_ID), run_dir, mode="both")
    with pytest.raises(ValueError, match="Discrete"):
        LearnedReward(gym.make("FrozenLake-v1"), trainer.tweaker, time_limit=trainer.T)
    with pytest.raises(ValueError, match="time limit 50 is not r~'s T = 100"):
        LearnedReward(gym.make(PUDDLE_ID, max_episode_steps=50), run_dir)


def test_a_run_without_tweaking_has_no_reward(plain_run):
    run = load_run(plain_run)
    assert run.reward is None and "tweak=False" in run.reward_note
    assert run.policy.act(np.zeros(2, np.float32), 0).shape == (2,)
    with pytest.raises(ValueError, match="no learned r~.*tweak=False"):
        LearnedReward(gym.make(PUDDLE_ID), run)


def test_last_actor_file_equals_the_checkpoint(tweak_run, tmp_path):
    """A finished run's last_actor.pt alone (no checkpoint.pt, as a study keeps it in git)
    loads the same last policy and r~ as its checkpoint.pt alone."""
    run_dir, _ = tweak_run
    only_last, only_ckpt = tmp_path / "only-last", tmp_path / "only-checkpoint"
    shutil.copytree(run_dir, only_last)
    shutil.copytree(run_dir, only_ckpt)
    for f in (runs.CHECKPOINT, runs.PREVIOUS):
        (only_last / f).unlink(missing_ok=True)
    (only_ckpt / runs.LAST).unlink()
    a, b = load_run(only_last, "last"), load_run(only_ckpt, "last")
    assert a.step == b.step == TINY["total_steps"]
    _, aug, _, _ = rollout(seed=5)
    for w in aug:
        assert np.array_equal(a.policy.act(w), b.policy.act(w))
    assert np.array_equal(a.reward(aug), b.reward(aug))
    r = np.linspace(-1, 0, len(aug)).astype(np.float32)
    assert np.array_equal(a.reward.used(aug, None, r), b.reward.used(aug, None, r))
    assert checkpoints.load(only_last / runs.LAST)["return_mean"] == \
        run_files.read_evals(run_dir)[-1]["return_mean"]


def test_missing_or_old_files_are_named(tweak_run, tmp_path):
    run_dir, _ = tweak_run
    for name, which in ((runs.BEST, "best"), (runs.CHECKPOINT, "last"), (runs.CONFIG, "best")):
        d = tmp_path / name
        shutil.copytree(run_dir, d)
        (d / name).unlink()
        (d / runs.LAST).unlink()  # "last" falls back to checkpoint.pt only without it
        with pytest.raises(runs.RunFolderError, match=name.replace(".", r"\.")):
            load_run(d, which)
    d = tmp_path / "old"
    shutil.copytree(run_dir, d)
    old = checkpoints.load(d / runs.BEST)
    # files of earlier rt versions: named, with the one-off that converts them
    checkpoints.save_atomic({k: old[k] for k in ("actor", "step", "return_mean")}, d / runs.BEST)
    with pytest.raises(runs.RunFolderError, match=r"no key 'tweaker'.*rt deep migrate"):
        load_run(d)
    checkpoints.save_atomic({"step": 3}, d / runs.BEST)
    with pytest.raises(runs.RunFolderError, match="no key 'actor'"):
        load_run(d)
    (d / runs.LAST).unlink()
    state = checkpoints.load(d / runs.CHECKPOINT)
    del state["td3"]
    checkpoints.save_atomic(state, d / runs.CHECKPOINT)
    with pytest.raises(runs.RunFolderError, match="no key 'td3'"):
        load_run(d, "last")


def test_rt_deep_eval_prints_what_evaluate_gives(tweak_run, capsys):
    run_dir, trainer = tweak_run
    seeds = eval_seeds(5, 3, final=True)
    want = evaluate(trainer.agent.actor, trainer.eval_env, trainer.scale, seeds)
    out = evaluate_run(load_run(run_dir, "last"), seeds)
    assert np.array_equal(out["returns"], want) and np.isnan(out["distances"]).all()
    assert (out["mean"], out["std"]) == (want.mean(), want.std())
    assert cli_main(["deep", "eval", "--run", str(run_dir), "--which", "last",
                     "--episodes", "3", "--seed", "5"]) == 0
    line = capsys.readouterr().out.splitlines()[-1].split()
    assert [float(v) for v in line[:4]] == pytest.approx(
        [want.mean(), want.std(), want.min(), want.max()], abs=1e-4)
    assert float(line[4]) == out["length"] and len(line) == 5  # distance blank
    # the defaults (best, the run's seed) with final_episodes episodes: final.json's numbers
    final = json.loads((run_dir / runs.FINAL).read_text())["best"]
    best = evaluate_run(load_run(run_dir), eval_seeds(1, TINY["final_episodes"], final=True))
    assert best["mean"] == final["mean"] and best["std"] == final["std"]


def test_video_without_a_renderer_is_a_clear_error():
    """An env that draws no frames is refused naming rgb_array (the testbeds draw theirs,
    tests/test_video.py); Hopper renders here, or names what is missing."""
    import rt.tabular.envs  # noqa: F401 - registers the tabular worlds (they draw no frames)

    with pytest.raises(ValueError, match="rgb_array"):
        check_video("rt/FourState-v0", "finite")
    try:
        env = check_video("Hopper-v5", "finite")
    except ValueError as e:  # no imageio-ffmpeg, or no offscreen OpenGL context
        assert "imageio-ffmpeg" in str(e) or "MUJOCO_GL" in str(e)
    else:  # rendering works here: a frame of the right kind comes back
        assert env.render().ndim == 3
        env.close()


def test_eval_reports_the_forward_distance_where_the_env_has_x(capsys):
    from rt.deep.load import Policy, Run
    from rt.deep.nets import Actor

    torch.manual_seed(0)
    env = make_env("Hopper-v5", "finite")
    policy = Policy(Actor(12, 3, (16,)), ActionScale.from_space(env.action_space), T=1000)
    run = Run(config=TrainConfig.flat(env="Hopper-v5"), path=Path("hopper-by-hand"), which="last",
              step=0, evals=[], final=None, policy=policy, reward=None)
    out = evaluate_run(run, [7, 8])
    for i, seed in enumerate((7, 8)):  # by hand: x at the end minus x at reset
        obs, info = env.reset(seed=seed)
        x0, done, n = info["x_position"], False, 0
        while not done:
            obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
            done, n = term or trunc, n + 1
        assert out["distances"][i] == info["x_position"] - x0 and out["lengths"][i] == n
    assert out["distance"] == out["distances"].mean()


def test_a_frozen_r_tilde_run_loads_the_r_tilde_it_was_paid(tmp_path):
    """A run paid a frozen r~ (--reward-from) loads that r~ with its source's options (here a
    bound and combine='add', so the frozen run's own default options would give other
    values); without the source's config it says so; and it is not itself a source."""
    opts = {**TINY, "total_steps": 300, "start_steps": 100, "eval_every": 300}
    source = train(TrainConfig.flat(**opts, seed=3, tweak_bound=0.05, tweak_combine="add",
                                    tweak_beta=0.5, run_dir=str(tmp_path / "src")))
    frozen = train(TrainConfig.flat(**{**opts, "tweak": False}, seed=4,
                                    reward_from=str(source), reward_from_which="last",
                                    run_dir=str(tmp_path / "frozen")))
    want, got = load_run(source, "last").reward, load_run(frozen, "last")
    assert got.reward is not None and got.reward_note == ""
    assert (got.reward.combine, got.reward.beta, got.reward.tweaker.bound) == ("add", 0.5, 0.05)
    obs, ts = np.random.default_rng(0).uniform(-1, 1, (20, 2)).astype(np.float32), \
        np.arange(20)
    r = np.linspace(-1, 0, 20, dtype=np.float32)
    np.testing.assert_array_equal(got.reward(obs, ts), want(obs, ts))
    assert np.abs(want(obs, ts)).max() <= 0.05  # the bound is in the rebuilt network
    np.testing.assert_array_equal(got.reward.used(obs, ts, r), want.used(obs, ts, r))
    with pytest.raises(ValueError, match="did not learn r~.*pass that run"):
        train(TrainConfig.flat(**{**opts, "tweak": False}, reward_from=str(frozen),
                               run_dir=str(tmp_path / "again")))
    source.rename(tmp_path / "moved")
    gone = load_run(frozen, "last")
    assert gone.reward is None and "config.json is not found" in gone.reward_note
