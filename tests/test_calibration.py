"""Calibration options of the reward tweaker and the alive-bonus control (issue 14).

Validation (contradictory options name themselves), the pairings of the ranking loss, the
bound, the standardization and combination of r~ in the critic's reward, the remaining-time
labels of segments, old configs, ``--help``, ``final.json`` and the presets.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from rt.cli import main as cli_main
from rt.deep import run_files, runs
from rt.deep.buffer import EpisodeReplayBuffer
from rt.deep.config import TrainConfig, TweakerConfig
from rt.deep.pairs import PAPER, PairSampler, draw_pairs
from rt.deep.presets import PRESETS, get_preset, method_of, preset_argv
from rt.deep.train import train
from rt.deep.tweaker import (
    RewardTweaker,
    ranking_loss,
    reward_as_used,
    standardization,
)
from tests.conftest import TINY

torch.set_num_threads(1)

NEW_TWEAK = ("weight_decay", "pairing", "bound", "standardize", "combine", "beta",
             "time_labels")


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize("opts, match", [
    ({"tweak_weight_decay": -1e-3}, "tweak_weight_decay=-0.001"),
    ({"tweak_bound": -1.0}, "tweak_bound=-1.0"),
    ({"tweak_beta": -2.0}, "tweak_beta=-2.0"),
    ({"tweak_pairing": "diagonal"}, "tweak_pairing='diagonal'"),
    ({"tweak_combine": "multiply"}, "tweak_combine='multiply'"),
    ({"tweak_time_labels": "fake"}, "tweak_time_labels='fake'"),
    ({"tweak_combine": "add", "tweak_beta": 0.0, "tweak_bound": 2.0},
     "tweak_combine='add' with tweak_beta=0.0.*tweak_bound=2.0"),
    ({"tweak_beta": 2.0}, "tweak_beta=2.0 with tweak_combine='replace'"),
    ({"tweak_pairing": "equal-length", "tweak_max_len": 1},
     "tweak_pairing='equal-length' with tweak_max_len=1"),
    ({"tweak": True, "alive_bonus": 1.0}, "alive_bonus=1.0 with tweak=True"),
    ({"reward_from": "runs/x", "alive_bonus": 0.5}, "alive_bonus=0.5 with reward_from"),
    ({"alive_bonus": math.inf}, "alive_bonus"),
    ({"tweak": True, "reward_scale": 0.0, "alive_bonus": 0.0}, "reward_scale=0.0 with tweak"),
    ({"reward_from": "runs/x", "reward_scale": 2.0}, "reward_scale=2.0 with reward_from"),
    ({"reward_scale": 0.0}, "reward_scale=0.0 with alive_bonus=0.0"),
    ({"reward_scale": math.nan}, "reward_scale"),
    ({"tweak": True, "mode": "infinite", "tweak_pairing": "same-time"},
     "tweak_pairing='same-time' with mode='infinite'"),
])
def test_bad_or_contradictory_options_name_themselves(opts, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig.flat(**opts)


def test_the_defaults_are_the_papers():
    tw = TweakerConfig()
    assert (tw.weight_decay, tw.pairing, tw.bound, tw.standardize, tw.combine, tw.beta,
            tw.time_labels) == (0.0, "paper", 0.0, False, "replace", 1.0, "relabel")
    assert (TrainConfig().alive_bonus, TrainConfig().reward_scale) == (0.0, 1.0)


def test_help_lists_every_new_option_with_its_paper_default(capsys):
    with pytest.raises(SystemExit):
        cli_main(["deep", "train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for flag, default in (("--tweak-weight-decay", "0.0"), ("--tweak-pairing", "paper"),
                          ("--tweak-bound", "0.0"), ("--tweak-combine", "replace"),
                          ("--tweak-beta", "1.0"), ("--tweak-time-labels", "relabel"),
                          ("--alive-bonus", "0.0"), ("--reward-scale", "1.0")):
        assert flag in text
        start = text.rindex(flag + " ")
        assert f"(default: {default})" in text[start:start + 700], flag
    assert "--tweak-standardize" in text
    assert text.count("paper") >= 8  # each new option says which setting is the paper's


def test_an_old_config_without_the_new_options_loads_as_their_defaults(tmp_path):
    cfg = TrainConfig.flat(**TINY, run_dir=str(tmp_path / "r"))
    (tmp_path / "r").mkdir()
    run_files.write_config(tmp_path / "r", cfg)
    payload = json.loads((tmp_path / "r" / runs.CONFIG).read_text())
    for name in NEW_TWEAK:
        del payload["config"]["tweaker"][name]
    del payload["config"]["alive_bonus"], payload["config"]["reward_scale"]
    assert TrainConfig.from_saved(payload["config"]) == cfg
    run_files.check_resumable(tmp_path / "r", cfg)  # an old run folder still resumes
    changed = cfg.replace(tweak_pairing="same-time")
    with pytest.raises(ValueError, match="tweak_pairing: saved 'paper' vs now 'same-time'"):
        (tmp_path / "r" / runs.CONFIG).write_text(json.dumps(payload))
        run_files.check_resumable(tmp_path / "r", changed)


# ---------------------------------------------------------------------- pairings
def segments_mask(lengths, L=None):
    lengths = torch.tensor(lengths)
    L = int(lengths.max()) if L is None else L
    return torch.arange(L)[None, :] < lengths[:, None]


def test_paper_pairs_are_the_old_draw_bit_for_bit():
    mask = segments_mask([5, 3, 7, 1])
    got = draw_pairs(mask, 500, torch.Generator().manual_seed(3))
    assert torch.equal(PAPER(mask, 500, torch.Generator().manual_seed(3)), got)
    valid = mask.reshape(-1).nonzero().squeeze(1)
    k = torch.randint(valid.numel(), (2, 500), generator=torch.Generator().manual_seed(3))
    flat = valid[k]
    L = mask.shape[1]
    want = torch.stack([flat[0] // L, flat[0] % L, flat[1] // L, flat[1] % L], dim=1)
    assert torch.equal(got, want)


def test_equal_length_pairs_join_suffixes_of_equal_length_and_cover_every_end():
    mask = segments_mask([6, 3, 9, 1, 4])
    p = PairSampler("equal-length")(mask, 4000, torch.Generator().manual_seed(0))
    lengths = mask.sum(1)
    assert torch.equal(lengths[p[:, 0]] - p[:, 1], lengths[p[:, 2]] - p[:, 3])
    assert bool(mask[p[:, 0], p[:, 1]].all() and mask[p[:, 2], p[:, 3]].all())
    assert len({(int(i), int(n)) for i, n in p[:, :2]}) == int(mask.sum())  # all first ends
    # a second end is not always the first one: equal-length pairs across segments occur
    assert bool((p[:, 0] != p[:, 2]).any())


def test_same_time_pairs_start_at_the_same_remaining_time():
    g = torch.Generator().manual_seed(1)
    mask = segments_mask([5, 5, 3, 8])
    time = torch.randint(0, 4, mask.shape, generator=g).float() / 100
    same_time = PairSampler("same-time")
    p = same_time(mask, 3000, torch.Generator().manual_seed(2), time=time)
    assert torch.equal(time[p[:, 0], p[:, 1]], time[p[:, 2], p[:, 3]])
    with pytest.raises(ValueError, match="same-time"):
        same_time(mask, 10, torch.Generator())


def test_an_unknown_pairing_is_refused_naming_the_option():
    with pytest.raises(ValueError, match=r"tweak_pairing='diagonal', expected one of"):
        PairSampler("diagonal")


def test_start_pairs_compare_whole_segments():
    mask = segments_mask([5, 2, 7])
    p = PairSampler("start")(mask, 300, torch.Generator().manual_seed(0))
    assert bool((p[:, 1] == 0).all() and (p[:, 3] == 0).all())
    assert set(p[:, 0].tolist()) == {0, 1, 2}


def test_equal_length_pairing_removes_the_constant_baseline():
    """With all-offset pairs a constant r~ > 0 wins on suffix length; equal-length pairs
    give it only ties in U (all equal_length_fraction), so it cannot."""
    g = torch.Generator().manual_seed(0)
    mask = segments_mask([10, 7, 10, 4, 9, 10])
    reward = torch.where(mask, torch.randn(mask.shape, generator=g), 0.0)
    ones = mask.double()
    _, paper = ranking_loss(ones, reward, mask, 0.9, 2000, torch.Generator().manual_seed(1))
    pairs = PairSampler("equal-length")(mask, 2000, torch.Generator().manual_seed(1))
    _, equal = ranking_loss(ones, reward, mask, 0.9, 2000, None, pairs=pairs)
    assert paper.equal_length_fraction < 0.5 and equal.equal_length_fraction == 1.0
    assert equal.accuracy == 0.0 and paper.accuracy > 0.3  # equal U: never strictly right


# ---------------------------------------------------------------------- bound, used reward
def test_bound_is_b_tanh_f_over_b_and_inside_the_module():
    torch.manual_seed(0)
    free = RewardTweaker(3, (8,))
    bounded = RewardTweaker(3, (8,), bound=0.5)
    bounded.load_state_dict(free.state_dict())
    x = torch.randn(200, 3) * 50
    with torch.no_grad():
        f, b = free(x), bounded(x)
    torch.testing.assert_close(b, 0.5 * torch.tanh(f / 0.5))
    assert float(b.abs().max()) <= 0.5 < float(f.abs().max())
    with pytest.raises(ValueError, match="bound"):
        RewardTweaker(3, (8,), bound=-1.0)


def test_standardized_r_tilde_has_the_batch_mean_and_std_of_r():
    g = torch.Generator().manual_seed(0)
    rt_, r = torch.randn(256, generator=g) * 7 + 3, torch.randn(256, generator=g) * 0.5 - 1
    x, affine = reward_as_used(rt_, r, standardize=True)
    assert affine == standardization(rt_, r)
    torch.testing.assert_close(x.double().mean(), r.double().mean(), atol=1e-5, rtol=0)
    torch.testing.assert_close(x.double().std(unbiased=False), r.double().std(unbiased=False),
                               atol=1e-5, rtol=0)
    # independent formula
    want = (rt_ - rt_.mean()) / rt_.std(unbiased=False) * r.std(unbiased=False) + r.mean()
    torch.testing.assert_close(x, want, atol=1e-5, rtol=1e-5)
    # a constant r~ (std 0) becomes the batch mean of r; a constant r leaves its value
    c, _ = reward_as_used(torch.full((5,), 2.0), r[:5], standardize=True)
    torch.testing.assert_close(c, torch.full((5,), float(r[:5].double().mean())))
    k, _ = reward_as_used(rt_[:5], torch.full((5,), -1.0), standardize=True)
    torch.testing.assert_close(k, torch.full((5,), -1.0))
    # add: r + beta x; replace without standardize: r~ itself, no affine
    a, _ = reward_as_used(rt_, r, combine="add", beta=3.0)
    torch.testing.assert_close(a, r + 3.0 * rt_)
    same, none = reward_as_used(rt_, r)
    assert same is rt_ and none is None


# ---------------------------------------------------------------------- time labels
def test_true_time_labels_keep_the_stored_remaining_time():
    T = 50
    buf = EpisodeReplayBuffer(2, 1, 500, time_feature=True, time_limit=T)
    for ep in range(4):
        for t in range(T if ep % 2 else 30):  # full episodes and ones that end at t = 29
            obs = np.array([ep, (T - t) / T], np.float32)
            nxt = np.array([ep, (T - t - 1) / T], np.float32)
            end = t == (T - 1 if ep % 2 else 29)
            buf.add(obs, [0.0], -1.0, nxt, terminated=end, episode_end=end)
    true = buf.sample_segments(64, 10, np.random.default_rng(0), relabel_time=False)
    rel = buf.sample_segments(64, 10, np.random.default_rng(0))
    m = true.mask
    assert torch.equal(true.obs[..., 0], rel.obs[..., 0]) and torch.equal(true.reward, rel.reward)
    # relabelled: (l - j) / T, at most L / T; true: the stored (T - t) / T, up to 1
    j = torch.arange(m.shape[1])
    want_rel = (true.length[:, None] - j[None, :]) / T
    assert torch.equal(rel.obs[..., 1][m], want_rel.float()[m])
    assert float(rel.obs[..., 1][m].max()) <= 10 / T + 1e-6
    assert float(true.obs[..., 1][m].max()) > 10 / T
    stored = set(np.round(buf.obs[: buf.size, 1] * T).astype(int).tolist())
    assert set(torch.round(true.obs[..., 1][m] * T).long().tolist()) <= stored


# ---------------------------------------------------------------------- runs
def test_final_json_reports_length_and_distance(tmp_path):
    run_dir = train(TrainConfig.flat(**{**TINY, "tweak": False, "total_steps": 200,
                                        "start_steps": 100}, run_dir=str(tmp_path / "r")))
    final = json.loads((run_dir / runs.FINAL).read_text())
    for name in ("best", "last"):
        assert 1 <= final[name]["length"] <= 100
        assert final[name]["distance"] is None  # the puddle has no x_position


def test_presets_are_valid_and_recognised():
    assert {"td3", "rt", "rt-authors", "alive-bonus", "rt-calibrated"} <= set(PRESETS)
    for name in PRESETS:
        opts = get_preset(name)
        TrainConfig.flat(**opts)
        assert method_of(opts) == name
        assert preset_argv(name)
    authors = TrainConfig.flat(**get_preset("rt-authors")).tweaker
    assert (authors.lr, authors.weight_decay, authors.pairing, authors.every,
            authors.max_len, authors.hidden) == (1e-5, 1e-3, "start", 4, 100, (256, 256, 256))
    assert TrainConfig.flat(**get_preset("alive-bonus")).alive_bonus == 1.0
    assert method_of({"tweak": True, "tweak_pairing": "equal-length"}) == "custom"


def test_the_alive_bonus_reaches_the_critic_only(tmp_path):
    """The puddle's rewards are <= 0 and the bonus 1 makes every step's r + c >= 0: the
    stored rewards and the evaluated returns stay the true, non-positive ones."""
    from rt.deep.train import Trainer

    cfg = TrainConfig.flat(**{**TINY, "tweak": False, "alive_bonus": 1.0, "total_steps": 250},
                           run_dir=str(tmp_path))
    trainer = Trainer(cfg, tmp_path)
    while trainer.step < 250:
        trainer.env_step()
        trainer.learn()
        trainer.step += 1
    row = trainer.evaluate_now()
    assert row["return_max"] <= 0.0 and row["return_min"] >= -100.0
    assert float(trainer.buffer.reward[: trainer.buffer.size].max()) <= 0.0
