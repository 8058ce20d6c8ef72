"""Wiring of reward tweaking (paper Algorithm 1; issue 14): tests that fail when it breaks.

* the critic target gets r (or r + c) before the warm-up and r~(s_t), transformed by the
  run's options, after it -- on s_t, not s_{t+1};
* the fused tweaker update equals the reference one for every pairing, and the trainer
  hands it the options and the tweaker's own generator;
* the tweaker draws from its own streams: with and without ``--tweak`` TD3 is identical
  until the warm-up;
* ``load_run(...).reward.used`` and ``LearnedReward`` pay what the critic was paid;
* a frozen hand-made r~ changes what TD3 learns.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from rt.deep import checkpoints, run_files, runs
from rt.deep.buffer import EpisodeReplayBuffer
from rt.deep.config import PAIRINGS, TrainConfig, TweakerConfig
from rt.deep.envs import PUDDLE_ID, make_env
from rt.deep.load import load_run
from rt.deep.nets import policy_action
from rt.deep.pairs import PairSampler
from rt.deep.td3 import TD3Agent
from rt.deep.train import Trainer
from rt.deep.tweaker import RewardTweaker, tweaker_update
from rt.deep.wrappers import LearnedReward
from tests.conftest import TINY
from tests.test_train import assert_same_params
from tests.tweaker_reference import naive_ranking_loss

torch.set_num_threads(1)

WARMUP = TINY["tweak_warmup"]  # 300; learning from start_steps = 150


def run_steps(trainer: Trainer, n: int, every: int | None = None) -> list[dict]:
    rows = []
    while trainer.step < n:
        trainer.env_step()
        trainer.learn()
        trainer.step += 1
        if every and trainer.step % every == 0:
            rows.append(trainer.evaluate_now())
    return rows


@pytest.fixture
def spy(monkeypatch):
    """Record (step, batch, reward given to TD3, r~(s_t), r~(s_{t+1})) of every update."""
    seen: list[tuple] = []
    holder: dict = {}
    real = TD3Agent.update

    def update(self, batch, gamma, reward=None, **kw):
        tr = holder["trainer"]
        with torch.no_grad():
            on_s = None if tr.tweaker is None else tr.tweaker(batch.obs)
            on_next = None if tr.tweaker is None else tr.tweaker(batch.next_obs)
        seen.append((tr.step, copy.deepcopy(batch), None if reward is None else reward.clone(),
                     on_s, on_next))
        return real(self, batch, gamma, reward, **kw)

    monkeypatch.setattr(TD3Agent, "update", update)
    return seen, holder


def expected_reward(mode: str, batch, on_s: torch.Tensor) -> torch.Tensor:
    """The critic's reward of each mode, computed independently of rt.deep.tweaker."""
    r = batch.reward
    if mode == "add":
        return r + 5.0 * on_s
    if mode == "standardize":
        z = (on_s.double() - on_s.double().mean()) / on_s.double().std(unbiased=False)
        return (z * r.double().std(unbiased=False) + r.double().mean()).float()
    return on_s  # replace, bound (the bound is inside r~)


MODES = {"replace": {}, "add": {"tweak_combine": "add", "tweak_beta": 5.0},
         "standardize": {"tweak_standardize": True}, "bound": {"tweak_bound": 0.05}}


CONTROLS = {"alive-bonus": ({"tweak": False, "alive_bonus": 1.0}, lambda r: r + 1.0),
            "constant-cost": ({"tweak": False, "reward_scale": 0.0, "alive_bonus": -1.0},
                              lambda r: torch.full_like(r, -1.0)),
            "scaled": ({"tweak": False, "reward_scale": 0.5, "alive_bonus": 0.25},
                       lambda r: 0.5 * r + 0.25)}


@pytest.mark.parametrize("mode", [*MODES, *CONTROLS])
def test_the_critic_gets_r_before_the_warmup_and_r_tilde_of_s_t_after(tmp_path, spy, mode):
    seen, holder = spy
    opts = CONTROLS[mode][0] if mode in CONTROLS else MODES[mode]
    cfg = TrainConfig.flat(**{**TINY, **opts, "total_steps": 340}, run_dir=str(tmp_path))
    trainer = holder["trainer"] = Trainer(cfg, tmp_path)
    run_steps(trainer, 340)
    before = [s for s in seen if s[0] < WARMUP]
    after = [s for s in seen if s[0] >= WARMUP]
    assert len(before) == WARMUP - TINY["start_steps"] and len(after) == 40
    if mode in CONTROLS:  # k r + c at every update, before and after "warm-up"
        for _, batch, reward, _, _ in seen:
            torch.testing.assert_close(reward, CONTROLS[mode][1](batch.reward), rtol=0, atol=0)
        assert len({float(b.reward.std()) for _, b, _, _, _ in seen}) > 1  # r did vary
        return
    assert all(reward is None for _, _, reward, _, _ in before)  # TD3 uses r itself
    for _, batch, reward, on_s, on_next in after:
        want = expected_reward(mode, batch, on_s)
        torch.testing.assert_close(reward, want, rtol=1e-5, atol=1e-6)
        # r~ is evaluated on s_t: the same transformation of r~(s_{t+1}) is not what it got
        assert not torch.allclose(reward, expected_reward(mode, batch, on_next), atol=1e-7)
    last = after[-1][2]
    if mode == "bound":
        assert float(last.abs().max()) <= 0.05
        with torch.no_grad():
            f = trainer.tweaker.net(after[-1][1].obs).squeeze(-1)
        torch.testing.assert_close(last, 0.05 * torch.tanh(f / 0.05))
    if mode == "standardize":
        r = after[-1][1].reward.double()
        assert abs(float(last.double().mean() - r.mean())) < 1e-5
        assert abs(float(last.double().std(unbiased=False) - r.std(unbiased=False))) < 1e-5


# ---------------------------------------------------------------------- tweaker updates
def time_buffer(seed: int = 0) -> EpisodeReplayBuffer:
    """Episodes of lengths 5..40 (T = 40) with random rewards and the true time feature."""
    rng = np.random.default_rng(seed)
    T = 40
    buf = EpisodeReplayBuffer(3, 1, 2000, time_feature=True, time_limit=T)
    for _ in range(30):
        n = int(rng.integers(5, T + 1))
        for t in range(n):
            obs = np.array([*rng.standard_normal(2), (T - t) / T], np.float32)
            nxt = np.array([*rng.standard_normal(2), (T - t - 1) / T], np.float32)
            end = t == n - 1
            buf.add(obs, [0.0], float(rng.integers(-1, 2)), nxt, terminated=end,
                    episode_end=end)
    return buf


@pytest.mark.parametrize("pairing", PAIRINGS)
def test_the_update_is_the_reference_step_for_every_pairing(pairing):
    """tweaker_update with a pair sampler = one Adam step on eq. (loss) computed literally
    (tests/tweaker_reference.py: per pair, Python loops) on the sampler's pairs, r~ taken
    on every state of every segment (no sharing of distinct states)."""
    segs = time_buffer().sample_segments(24, 12, np.random.default_rng(1), relabel_time=False)
    sampler = PairSampler(pairing)
    torch.manual_seed(0)
    tw = RewardTweaker(3, (16, 16))
    ref, paper = copy.deepcopy(tw), copy.deepcopy(tw)
    opts = [torch.optim.Adam(m.parameters(), lr=1e-2, weight_decay=1e-3)
            for m in (tw, ref, paper)]
    gens = [torch.Generator().manual_seed(5) for _ in range(3)]
    for _ in range(3):
        st = tweaker_update(tw, opts[0], segs, 0.9, 256, gens[0], sampler=sampler)
        pairs = sampler.draw(segs, 256, gens[1])
        r = torch.where(segs.mask, ref(segs.obs), 0.0)
        loss = naive_ranking_loss(r, segs.reward, segs.mask, 0.9, pairs)
        opts[1].zero_grad()
        loss.backward()
        opts[1].step()
        assert st.loss == pytest.approx(float(loss.detach()), rel=1e-5)
        tweaker_update(paper, opts[2], segs, 0.9, 256, gens[2])
    for a, b in zip(tw.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    assert torch.equal(gens[0].get_state(), gens[1].get_state())  # the same draws
    if pairing != "paper":  # the pairing matters: other pairs, other weights
        assert not torch.equal(tw.net[0].weight, paper.net[0].weight)
    if pairing == "equal-length":
        assert st.equal_length_fraction == 1.0


def test_the_trainer_hands_the_update_its_options_and_own_generator(tmp_path, monkeypatch):
    from rt.deep import train as train_mod

    calls = []
    real = train_mod.tweaker_update

    def record(tweaker, opt, segs, gamma, n_pairs, generator, **kw):
        calls.append((segs, generator, kw, copy.deepcopy(opt.param_groups[0]["weight_decay"])))
        return real(tweaker, opt, segs, gamma, n_pairs, generator, **kw)

    monkeypatch.setattr(train_mod, "tweaker_update", record)
    cfg = TrainConfig.flat(**{**TINY, "total_steps": 200, "tweak_pairing": "equal-length",
                              "tweak_time_labels": "true", "tweak_weight_decay": 0.01},
                           run_dir=str(tmp_path))
    trainer = Trainer(cfg, tmp_path)
    run_steps(trainer, 200)
    assert len(calls) == (200 - 150) // TINY["tweak_every"]
    for _segs, gen, kw, wd in calls:
        assert gen is trainer.tweak_gen and gen is not trainer.gen
        assert kw["sampler"] == PairSampler("equal-length") and wd == 0.01
    # true time labels: the states' stored remaining time, beyond max_len / T
    segs = calls[-1][0]
    assert float(segs.obs[..., -1][segs.mask].max()) > (TINY["tweak_max_len"] + 1) / trainer.T


def test_the_tweakers_initial_weights_come_from_its_own_seed(tmp_path):
    """Not from the global torch RNG after TD3's networks: other TD3 widths, same r~."""
    from rt.deep.train import tweak_seeds

    a = Trainer(TrainConfig.flat(**{**TINY, "hidden": (16, 16)}, run_dir=str(tmp_path)),
                tmp_path)
    b = Trainer(TrainConfig.flat(**{**TINY, "hidden": (8,)}, run_dir=str(tmp_path)), tmp_path)
    assert_same_params(a.tweaker.state_dict(), b.tweaker.state_dict())
    torch.manual_seed(tweak_seeds(TINY.get("seed", 0))[2])
    fresh = RewardTweaker(a.obs_dim, TINY["tweak_hidden"])
    assert_same_params(a.tweaker.state_dict(), fresh.state_dict())
    c = Trainer(TrainConfig.flat(**TINY, seed=1, run_dir=str(tmp_path)), tmp_path)
    assert not torch.equal(a.tweaker.net[0].weight, c.tweaker.net[0].weight)


# ---------------------------------------------------------------------- random streams
TD3_COLUMNS = ("return_mean", "return_std", "episodes", "episode_length", "critic_loss", "q1")


def test_tweaking_leaves_td3_untouched_until_the_warmup(tmp_path):
    """Its own streams: the tweaker's segments, pairs, held-out diagnostics and initial
    weights never draw from TD3's; the two runs part only once r~ is used."""
    opts = {**TINY, "eval_every": 50, "total_steps": 400}
    plain = Trainer(TrainConfig.flat(**{**opts, "tweak": False}, run_dir=str(tmp_path)),
                    tmp_path)
    tweak = Trainer(TrainConfig.flat(**opts, run_dir=str(tmp_path)), tmp_path)
    rows_p, rows_t = run_steps(plain, WARMUP, 50), run_steps(tweak, WARMUP, 50)
    assert tweak.last_rank and not plain.last_rank  # the tweaker did learn meanwhile
    assert [[r[c] for c in TD3_COLUMNS] for r in rows_p] == \
        [[r[c] for c in TD3_COLUMNS] for r in rows_t]
    assert_same_params(plain.agent.get_state(), tweak.agent.get_state())
    assert plain.rng.bit_generator.state == tweak.rng.bit_generator.state
    assert torch.equal(plain.gen.get_state(), tweak.gen.get_state())
    assert torch.equal(plain.agent.actor.net[0].weight, tweak.agent.actor.net[0].weight)
    run_steps(plain, WARMUP + 20)
    run_steps(tweak, WARMUP + 20)  # r~ now replaces r: the critics part
    assert not torch.equal(first_critic_weight(plain), first_critic_weight(tweak))


def first_critic_weight(trainer: Trainer) -> torch.Tensor:
    state = trainer.agent.get_state()["critic"]
    return state[sorted(state)[0]]


def test_checkpoint_restores_the_tweaker_streams(tmp_path):
    cfg = TrainConfig.flat(**{**TINY, "total_steps": 320, "tweak_standardize": True},
                           run_dir=str(tmp_path))
    a = Trainer(cfg, tmp_path)
    run_steps(a, 310)
    b = Trainer(cfg.replace(seed=9), tmp_path)
    b.load_state_dict(a.state_dict())
    # the standardization of the last batch, what a loaded r~ applies (until the next update)
    assert b.reward_affine == a.reward_affine and a.reward_affine is not None
    assert a.tweak_rng.bit_generator.state == b.tweak_rng.bit_generator.state
    assert torch.equal(a.tweak_gen.get_state(), b.tweak_gen.get_state())
    sa = a.buffer.sample_segments(8, 10, a.tweak_rng)
    sb = b.buffer.sample_segments(8, 10, b.tweak_rng)
    assert torch.equal(sa.obs, sb.obs)
    assert torch.equal(torch.randint(99, (5,), generator=a.tweak_gen),
                       torch.randint(99, (5,), generator=b.tweak_gen))


# ---------------------------------------------------------------------- r~ as used
@pytest.mark.parametrize("mode", list(MODES))
def test_loaded_reward_and_wrapper_pay_what_the_critic_got(tmp_path, spy, mode):
    seen, holder = spy
    cfg = TrainConfig.flat(**{**TINY, **MODES[mode], "total_steps": 320},
                           run_dir=str(tmp_path))
    trainer = holder["trainer"] = Trainer(cfg, tmp_path)
    run_steps(trainer, 320)
    run_files.write_config(tmp_path, cfg)
    trainer.save_checkpoint()
    fn = load_run(tmp_path, "last").reward
    _, batch, got, _, _ = seen[-1]  # the last TD3 batch and the reward the critic got
    used = fn.used(batch.obs.numpy(), None, batch.reward.numpy())  # stored affine
    np.testing.assert_array_equal(used, got.numpy())
    np.testing.assert_array_equal(fn.used(batch.obs.numpy(), None, batch.reward.numpy(),
                                          affine="batch"), got.numpy())
    # per step: the wrapper pays the critic's reward of (s_t, r_t)
    env = LearnedReward(make_env(PUDDLE_ID, "finite"), fn)
    obs, _ = env.reset(seed=0)
    tw = trainer.tweaker
    rng = np.random.default_rng(0)
    for _ in range(15):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        with torch.no_grad():
            r_tilde = tw(torch.from_numpy(np.asarray(obs, np.float32)[None]))
        obs, paid, *_, info = env.step(a)
        r = torch.tensor([info["true_reward"]], dtype=torch.float32)
        if mode == "add":
            want = r + 5.0 * r_tilde
        elif mode == "standardize":
            a_, b_ = trainer.reward_affine
            want = r_tilde * a_ + b_
        else:
            want = r_tilde
        assert paid == pytest.approx(float(want[0]), abs=1e-6)
        if mode != "replace" and mode != "bound":
            assert paid != pytest.approx(info["learned_reward"], abs=1e-6)


# ---------------------------------------------------------------------- r~ matters
class Upward(torch.nn.Module):
    """A hand-made r~(s) = 10 y: pays for going up (the goal is to the right)."""

    obs_dim = 3

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return 10.0 * obs[..., 1]


def test_a_frozen_hand_made_r_tilde_changes_the_learned_policy(tmp_path):
    opts = {**TINY, "tweak": False, "total_steps": 700, "lr": 3e-3}
    plain = Trainer(TrainConfig.flat(**opts, run_dir=str(tmp_path)), tmp_path)
    shaped = Trainer(TrainConfig.flat(**opts, run_dir=str(tmp_path)), tmp_path)
    shaped.tweaker, shaped.frozen, shaped.use = Upward(), True, TweakerConfig()
    run_steps(plain, 700)
    run_steps(shaped, 700)

    def up_moves(trainer):
        env = make_env(PUDDLE_ID, "finite")
        obs, _ = env.reset(seed=0)
        ys = []
        for _ in range(20):
            a = policy_action(trainer.agent.actor, obs)
            ys.append(float(a[1]))
            obs, *_ = env.step(trainer.scale(a))
        return np.array(ys)

    up_plain, up_shaped = up_moves(plain), up_moves(shaped)
    assert not np.array_equal(up_plain, up_shaped)
    assert up_shaped.mean() > up_plain.mean() + 0.4, (up_shaped.mean(), up_plain.mean())


def test_a_calibrated_run_resumes_bit_for_bit(tmp_path):
    """The new options and streams survive a kill + resume (checkpoint at 300, kill at 450)."""
    from rt.deep.train import train

    opts = {**TINY, "tweak_pairing": "same-time", "tweak_time_labels": "true",
            "tweak_standardize": True, "tweak_bound": 2.0, "tweak_weight_decay": 1e-3}
    full = train(TrainConfig.flat(**opts, seed=5, run_dir=str(tmp_path / "full")))
    cfg = TrainConfig.flat(**opts, seed=5, run_dir=str(tmp_path / "killed"))
    train(cfg, stop_at=450)
    resumed = train(cfg.replace(resume=True))
    assert (resumed / runs.EVALS).read_text() == (full / runs.EVALS).read_text()
    assert (resumed / runs.FINAL).read_text() == (full / runs.FINAL).read_text()
    a, b = checkpoints.load(full / runs.CHECKPOINT), checkpoints.load(resumed / runs.CHECKPOINT)
    assert_same_params(a["tweaker"], b["tweaker"])
    assert a["reward_affine"] == b["reward_affine"] and a["reward_affine"] is not None
    assert checkpoints.load(full / runs.BEST)["reward_affine"] is not None


def test_reward_from_uses_the_frozen_r_tilde_as_its_run_did(tmp_path, spy):
    """--reward-from a run with --tweak-combine add: the fresh critic gets r + beta r~."""
    from rt.deep.train import train

    seen, holder = spy
    src_cfg = TrainConfig.flat(**{**TINY, **MODES["add"], "total_steps": 320},
                               run_dir=str(tmp_path / "src"))
    holder["trainer"] = Trainer(src_cfg, tmp_path / "scratch")  # for the spy during training
    source = train(src_cfg)
    cfg = TrainConfig.flat(**{**TINY, "tweak": False, "total_steps": 200},
                           reward_from=str(source), run_dir=str(tmp_path / "fresh"))
    trainer = holder["trainer"] = Trainer(cfg, tmp_path / "fresh")
    seen.clear()
    run_steps(trainer, 200)
    assert (trainer.use.combine, trainer.use.beta) == ("add", 5.0)
    for _, batch, reward, on_s, _ in seen:
        torch.testing.assert_close(reward, batch.reward + 5.0 * on_s, rtol=0, atol=0)


def test_plain_td3_is_the_td3_of_before_issue_14(tmp_path, spy):
    """The invariant: without tweaking and alive bonus, TD3 gets r itself (``reward=None``)
    and its numbers are those of the code before issue 14 (pinned on this TINY run; the
    testbed's plain TD3 run was checked identical, evals.csv byte for byte)."""
    from rt.deep.train import train

    seen, holder = spy
    cfg = TrainConfig.flat(**{**TINY, "tweak": False, "total_steps": 400, "eval_every": 100},
                           seed=0, run_dir=str(tmp_path / "p"))
    holder["trainer"] = Trainer(cfg, tmp_path / "scratch")
    rows = run_files.read_evals(train(cfg))
    assert len(seen) == 250 and all(reward is None for _, _, reward, _, _ in seen)
    assert [r["return_mean"] for r in rows] == [-100.0] * 4
    assert [r["critic_loss"] for r in rows[1:]] == pytest.approx(
        [1.7232847213745117, 1.166368007659912, 0.4748010039329529], rel=1e-4)
    assert [r["q1"] for r in rows[1:]] == pytest.approx(
        [-0.08420109748840332, -0.3147565424442291, -0.7161384224891663], rel=1e-4)


@pytest.mark.parametrize("pairing", ["paper", "same-time"])
def test_the_own_pairing_diagnostic_draws_nothing_from_the_training_streams(tmp_path, pairing):
    """``rank_accuracy_own`` is r~'s accuracy on held-out pairs of the run's own pairing
    (recomputed here from the same segments and the diagnostic generator); for the paper's
    pairing it is ``rank_accuracy``; either way the tweaker streams advance exactly as they
    do for the paper's diagnostics alone."""
    from rt.deep.tweaker import ranking_diagnostics

    cfg = TrainConfig.flat(**{**TINY, "tweak_pairing": pairing, "tweak_time_labels": "true",
                              "total_steps": 400}, run_dir=str(tmp_path))
    trainer = Trainer(cfg, tmp_path)
    run_steps(trainer, WARMUP + 40)
    tw = cfg.tweaker
    rng0, gen0 = copy.deepcopy(trainer.tweak_rng.bit_generator.state), \
        trainer.tweak_gen.get_state()
    row = trainer.heldout_diagnostics()
    # the draws of the paper's diagnostics alone, replayed from the same stream states
    trainer.tweak_rng.bit_generator.state = copy.deepcopy(rng0)
    trainer.tweak_gen.set_state(gen0)
    segs = trainer.buffer.sample_segments(tw.segments, tw.max_len, trainer.tweak_rng,
                                          split="heldout", holdout_every=tw.holdout_every,
                                          relabel_time=False)
    paper = ranking_diagnostics(trainer.tweaker, segs, cfg.gamma, tw.pairs, trainer.tweak_gen)
    after_rng, after_gen = trainer.tweak_rng.bit_generator.state, trainer.tweak_gen.get_state()
    trainer.tweak_rng.bit_generator.state = copy.deepcopy(rng0)
    trainer.tweak_gen.set_state(gen0)
    trainer.heldout_diagnostics()
    assert trainer.tweak_rng.bit_generator.state == after_rng
    assert torch.equal(trainer.tweak_gen.get_state(), after_gen)
    assert row["rank_accuracy"] == paper.accuracy
    if pairing == "paper":
        assert row["rank_accuracy_own"] == row["rank_accuracy"]
        return
    own = ranking_diagnostics(trainer.tweaker, segs, cfg.gamma, tw.pairs,
                              trainer.diagnostics_generator(),
                              sampler=PairSampler("same-time"))
    assert (row["rank_accuracy_own"], row["rank_accuracy_constant_own"]) == \
        (own.accuracy, own.constant_accuracy)
    assert row["rank_accuracy_own"] != row["rank_accuracy"]
