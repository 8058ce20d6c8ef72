"""Training loop: Hopper smoke run with tweaking, run folder, determinism, resume.

Tiny configurations (16-32 unit networks, small batches, learning from step 100-200) so the
file runs in well under a minute on one core.
"""

import json
import math

import numpy as np
import pytest
import torch

from rt.cli import main as cli_main
from rt.deep import checkpoints, run_files, runs
from rt.deep.config import TrainConfig
from rt.deep.train import Trainer, train
from tests.conftest import TINY

torch.set_num_threads(1)



def final_params(run_dir):
    state = checkpoints.load(run_dir / runs.CHECKPOINT)
    return state["step"], state["td3"], state["tweaker"]


def assert_same_params(a, b, path=""):
    """Equal nested dicts of tensors / numbers (a TD3 state, a state_dict)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_same_params(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    else:
        assert a == b, path


def first_actor_weight(td3_state):
    """The actor's first weight matrix in a TD3 state (``TD3Agent.get_state``)."""
    return td3_state["actor"]["net.0.weight"]


def test_hopper_smoke_run_writes_the_run_folder(tmp_path):
    run_dir = tmp_path / "hopper"
    rc = cli_main(["deep", "train", "--env", "Hopper-v5", "--gamma", "0.97", "--tweak",
                   "--total-steps", "300", "--start-steps", "100", "--hidden", "16", "16",
                   "--batch-size", "16", "--eval-every", "150", "--eval-episodes", "2",
                   "--final-episodes", "2", "--tweak-segments", "8", "--tweak-max-len", "20",
                   "--tweak-pairs", "64", "--tweak-hidden", "16", "--tweak-warmup", "150",
                   "--checkpoint-every", "150", "--no-progress", "--run-dir", str(run_dir)])
    assert rc == 0
    config = json.loads((run_dir / runs.CONFIG).read_text())
    assert config["config"]["env"] == "Hopper-v5" and config["config"]["tweak"] is True
    assert set(config["versions"]) >= {"gymnasium", "mujoco", "torch", "rt"}
    assert config["machine"]["auto_precision"] in ("fp32", "bf16")
    assert isinstance(config["machine"]["cpu"], str)
    rows = run_files.read_evals(run_dir)
    assert [r["step"] for r in rows] == [150.0, 300.0]
    for r in rows:  # the ranking diagnostics are there and are numbers in range
        assert 0.0 <= r["rank_accuracy"] <= 1.0 and 0.0 <= r["tie_fraction"] <= 1.0
        assert -1.0 <= r["return_correlation"] <= 1.0
        assert r["return_min"] <= r["return_mean"] <= r["return_max"]
        assert 0.0 <= r["rank_accuracy_constant"] <= 1.0
        # what tells standing from hopping: episode length and forward travel (x_position)
        assert 1 <= r["episode_length"] <= 1000 and math.isfinite(r["forward_distance"])
        assert r["mean_speed"] == pytest.approx(
            r["forward_distance"] / (r["episode_length"] * 0.008), rel=0.5)
        # r~ on the last TD3 batch, beside the true reward
        assert r["r_tilde_min"] <= r["r_tilde_mean"] <= r["r_tilde_max"]
        assert r["r_tilde_std"] >= 0 and -1 <= r["r_tilde_r_correlation"] <= 1
        # ... and on the evaluation episodes, against Hopper's forward velocity
        assert -1 <= r["r_tilde_velocity_correlation"] <= 1
    assert (run_dir / runs.CURVE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any(p.name.startswith("events.out.tfevents") for p in (run_dir / runs.TB).iterdir())
    final = json.loads((run_dir / runs.FINAL).read_text())
    assert final["best"]["episodes"] == final["last"]["episodes"] == 2
    assert final["best"]["step"] in (150, 300)
    for name in ("best", "last"):  # Hopper reports x_position: a forward distance
        assert 1 <= final[name]["length"] <= 1000 and math.isfinite(final[name]["distance"])
    state = checkpoints.load(run_dir / runs.CHECKPOINT)
    assert state["step"] == 300
    # Hopper observation 11 + time feature; the buffer holds every transition.
    assert state["buffer"]["obs"].shape == (300, 12)
    assert state["tweaker"] is not None


def test_same_seed_same_run_and_other_seed_differs(tmp_path):
    a = train(TrainConfig.flat(**TINY, seed=3, run_dir=str(tmp_path / "a")))
    b = train(TrainConfig.flat(**TINY, seed=3, run_dir=str(tmp_path / "b")))
    c = train(TrainConfig.flat(**TINY, seed=4, run_dir=str(tmp_path / "c")))
    assert (a / runs.EVALS).read_text() == (b / runs.EVALS).read_text()
    sa, agent_a, tw_a = final_params(a)
    sb, agent_b, tw_b = final_params(b)
    assert sa == sb == TINY["total_steps"]
    assert_same_params(agent_a, agent_b)
    assert_same_params(tw_a, tw_b)
    _, agent_c, _ = final_params(c)
    assert not torch.equal(first_actor_weight(agent_a), first_actor_weight(agent_c))


def test_resume_after_kill_gives_the_uninterrupted_numbers(tmp_path):
    full = train(TrainConfig.flat(**TINY, seed=5, run_dir=str(tmp_path / "full")))
    cfg = TrainConfig.flat(**TINY, seed=5, run_dir=str(tmp_path / "killed"))
    # "Kill" 150 steps after the checkpoint at step 300: mid-episode, after the evaluation
    # row of step 400 was written; resume must drop that row and redo steps 300..450.
    train(cfg, stop_at=450)
    assert checkpoints.load(tmp_path / "killed" / runs.CHECKPOINT)["step"] == 300
    assert [r["step"] for r in run_files.read_evals(tmp_path / "killed")] == [200.0, 400.0]
    resumed = train(cfg.replace(resume=True))
    assert (resumed / runs.EVALS).read_text() == (full / runs.EVALS).read_text()
    assert (resumed / runs.FINAL).read_text() == (full / runs.FINAL).read_text()
    _, agent_f, tw_f = final_params(full)
    _, agent_r, tw_r = final_params(resumed)
    assert_same_params(agent_f, agent_r)
    assert_same_params(tw_f, tw_r)


def test_resume_records_its_machine_and_warns_when_auto_precision_resolves_otherwise(
        tmp_path, monkeypatch, capsys):
    """A checkpoint may travel to another machine (studies/carry_unfinished.sh): the resume
    is recorded in config.json, and an "auto" precision that resolves differently there
    (bf16 on AMX, fp32 without) is said, not silently switched."""
    cfg = TrainConfig.flat(**TINY, seed=0, tweak_precision="auto",
                           run_dir=str(tmp_path / "r"))
    train(cfg, stop_at=310)
    first = json.loads((tmp_path / "r" / runs.CONFIG).read_text())
    other = "bf16" if first["machine"]["auto_precision"] == "fp32" else "fp32"
    real = run_files.machine
    monkeypatch.setattr(run_files, "machine", lambda: {**real(), "auto_precision": other})
    capsys.readouterr()
    train(cfg.replace(resume=True), stop_at=310)  # already past 310: resumes, stops at once
    saved = json.loads((tmp_path / "r" / runs.CONFIG).read_text())
    assert saved["machine"] == first["machine"]  # where it started, unchanged
    assert [(r["step"], r["machine"]["auto_precision"]) for r in saved["resumed"]] == \
        [(300, other)]
    err = capsys.readouterr().err
    assert f"tweak_precision='auto' resolved to {first['machine']['auto_precision']}" in err
    assert f"resolves to {other} here" in err
    monkeypatch.setattr(run_files, "machine", real)
    train(cfg.replace(resume=True, tweak_precision="auto"))  # last ran with `other`: warns again
    assert "resolved to " + other in capsys.readouterr().err


def test_resume_rejects_a_changed_config(tmp_path):
    cfg = TrainConfig.flat(**TINY, seed=0, run_dir=str(tmp_path / "r"))
    train(cfg, stop_at=310)
    with pytest.raises(ValueError, match="gamma: saved 0.9 vs now 0.5"):
        train(cfg.replace(gamma=0.5, resume=True))


def test_config_validation():
    with pytest.raises(ValueError, match="mode='episodic'"):
        TrainConfig(mode="episodic")
    with pytest.raises(ValueError, match="gamma=1.2"):
        TrainConfig(gamma=1.2)
    with pytest.raises(ValueError, match="eval_every=0"):
        TrainConfig.flat(eval_every=0)


def test_hopper_checkpoint_restores_the_mid_episode_state(tmp_path):
    """The env state is rebuilt from the episode's reset seed and actions (no env pickling)."""
    cfg = TrainConfig.flat(env="Hopper-v5", total_steps=1000, start_steps=1000, hidden=(8,),
                           progress=False)
    a = Trainer(cfg, tmp_path)
    for _ in range(40):
        a.env_step()
        a.step += 1
    assert a.ep_len > 0  # mid-episode
    b = Trainer(cfg.replace(seed=1), tmp_path)
    b.load_state_dict(a.state_dict())
    assert (b.ep_len, b.ep_return, b.ep_seed) == (a.ep_len, a.ep_return, a.ep_seed)
    assert torch.equal(torch.as_tensor(b.obs), torch.as_tensor(a.obs))
    for _ in range(20):
        a.env_step()
        b.env_step()
    assert torch.equal(torch.as_tensor(b.obs), torch.as_tensor(a.obs))
    assert b.ep_return == a.ep_return


def test_refuses_to_overwrite_a_run(tmp_path):
    cfg = TrainConfig.flat(**TINY, seed=0, run_dir=str(tmp_path / "r"))
    train(cfg, stop_at=310)
    with pytest.raises(ValueError, match="already holds a run"):
        train(cfg)


def test_resume_check_treats_options_missing_from_an_old_config_as_defaults(tmp_path):
    import json

    from rt.deep import run_files, runs

    cfg = TrainConfig.flat(**TINY, seed=0, run_dir=str(tmp_path / "r"))
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    run_files.write_config(run_dir, cfg)
    payload = json.loads((run_dir / runs.CONFIG).read_text())
    del payload["config"]["td3"]["precision"]  # as if written before the option existed
    (run_dir / runs.CONFIG).write_text(json.dumps(payload))
    run_files.check_resumable(run_dir, cfg)  # the default "fp32" is what the old run used
    changed = TrainConfig.flat(**{**TINY, "td3_precision": "bf16"}, seed=0,
                               run_dir=str(run_dir))
    with pytest.raises(ValueError, match="td3_precision: saved 'fp32' vs now 'bf16'"):
        run_files.check_resumable(run_dir, changed)


def test_sigterm_writes_a_checkpoint_and_resume_loses_nothing(tmp_path, monkeypatch, capsys):
    import os
    import signal

    from rt.deep import train as train_mod

    full = train(TrainConfig.flat(**TINY, seed=7, run_dir=str(tmp_path / "full")))
    cfg = TrainConfig.flat(**TINY, seed=7, run_dir=str(tmp_path / "term"))
    real_step = train_mod.Trainer.env_step

    def env_step_then_sigterm_at_437(self):
        real_step(self)
        if self.step == 436:  # counted after this call: SIGTERM arrives during step 437
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(train_mod.Trainer, "env_step", env_step_then_sigterm_at_437)
    before = signal.getsignal(signal.SIGTERM)
    train(cfg)  # returns instead of dying; the last periodic checkpoint was at step 300
    assert checkpoints.load(tmp_path / "term" / runs.CHECKPOINT)["step"] == 437
    assert not (tmp_path / "term" / runs.FINAL).exists()
    assert "stopped by signal 15 at step 437" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is before  # handler restored
    monkeypatch.setattr(train_mod.Trainer, "env_step", real_step)
    resumed = train(cfg.replace(resume=True))
    assert (resumed / runs.EVALS).read_text() == (full / runs.EVALS).read_text()
    assert (resumed / runs.FINAL).read_text() == (full / runs.FINAL).read_text()
    assert_same_params(final_params(full)[1], final_params(resumed)[1])
    assert_same_params(final_params(full)[2], final_params(resumed)[2])


def test_train_applies_the_cpu_setup_the_benchmarks_measure_with(tmp_path, monkeypatch):
    from rt.deep import train as train_mod

    calls = []
    monkeypatch.setattr(train_mod, "setup_cpu", lambda threads: calls.append(threads))
    train(TrainConfig.flat(**{**TINY, "total_steps": 200}, run_dir=str(tmp_path / "r")))
    assert calls == [1]


def test_the_critic_gets_r_tilde_after_the_warmup_and_r_before(tmp_path, monkeypatch):
    """The wiring of reward tweaking (Algorithm 2): from tweak_warmup on, the reward given to
    the TD3 update is r~(s_t) of the batch's states; before it, none (the env's r_t)."""
    from rt.deep.td3 import TD3Agent

    seen = []
    real = TD3Agent.update

    def spy(self, batch, gamma, reward=None, **kw):
        seen.append((batch.obs.clone(), None if reward is None else reward.clone()))
        return real(self, batch, gamma, reward, **kw)

    monkeypatch.setattr(TD3Agent, "update", spy)
    cfg = TrainConfig.flat(**{**TINY, "total_steps": 400}, run_dir=str(tmp_path / "r"))
    trainer = Trainer(cfg, tmp_path / "r")
    while trainer.step < 400:
        trainer.env_step()
        trainer.learn()
        trainer.step += 1
        if trainer.step == TINY["tweak_warmup"] + 1:
            n_before = len(seen)
    before, after = seen[:n_before - 1], seen[n_before:]
    assert before and all(r is None for _, r in before)
    assert after and all(r is not None for _, r in after)
    obs, r = after[-1]
    with torch.no_grad():
        torch.testing.assert_close(r, trainer.tweaker(obs), rtol=0, atol=0)


def test_best_actor_file_holds_the_tweaker_of_its_time(tmp_path):
    run_dir = train(TrainConfig.flat(**TINY, run_dir=str(tmp_path / "r")))
    best = checkpoints.load(run_dir / runs.BEST)
    assert set(best) == {"actor", "tweaker", "step", "return_mean", "reward_affine", "env"}
    assert best["env"] == {"id": TINY["env"], "mode": "finite", "obs_shape": [3],
                           "action_shape": [2]}  # checked against config.json by load_run
    assert best["reward_affine"] is None  # no standardization in the paper's r~
    assert best["tweaker"] is not None and best["tweaker"].keys() == \
        checkpoints.load(run_dir / runs.CHECKPOINT)["tweaker"].keys()
    plain = train(TrainConfig.flat(**{**TINY, "tweak": False}, run_dir=str(tmp_path / "p")))
    assert checkpoints.load(plain / runs.BEST)["tweaker"] is None


def test_evaluation_logs_length_and_leaves_distance_blank_without_a_position(tmp_path):
    run_dir = train(TrainConfig.flat(**TINY, run_dir=str(tmp_path / "r")))
    header, first = (run_dir / runs.EVALS).read_text().splitlines()[:2]
    row = dict(zip(header.split(","), first.split(","), strict=True))
    assert row["forward_distance"] == "" and row["mean_speed"] == ""  # puddle: no x_position
    assert 1 <= float(row["episode_length"]) <= 100


def test_reward_from_trains_a_fresh_agent_on_a_frozen_r_tilde(tmp_path, td3_rewards):
    """``--reward-from RUN``: the critic gets the source run's best r~ from the first
    update on, r~ never changes, and a stop + resume gives the uninterrupted numbers."""
    from rt.deep.load import load_run

    source = train(TrainConfig.flat(**TINY, seed=1, run_dir=str(tmp_path / "src")))
    frozen = load_run(source, "best").reward.tweaker
    plain = {**TINY, "tweak": False, "total_steps": 400}
    seen = td3_rewards
    seen.clear()  # the source run's updates
    cfg = TrainConfig.flat(**plain, seed=2, reward_from=str(source),
                           run_dir=str(tmp_path / "fresh"))
    full = train(cfg)
    assert seen and all(r is not None for _, r in seen)  # from the first update on
    with torch.no_grad():
        assert torch.equal(seen[0][1], frozen(seen[0][0]))
        assert torch.equal(seen[-1][1], frozen(seen[-1][0]))  # never updated
    assert_same_params(checkpoints.load(full / runs.CHECKPOINT)["tweaker"], frozen.state_dict())
    rows = run_files.read_evals(full)
    assert all(math.isfinite(r["r_tilde_mean"]) for r in rows if r["step"] > 150)
    cut = cfg.replace(run_dir=str(tmp_path / "cut"))
    train(cut, stop_at=350)  # checkpoint at 300
    train(cut.replace(resume=True))
    assert (tmp_path / "cut" / runs.EVALS).read_text() == (full / runs.EVALS).read_text()


@pytest.mark.parametrize("change, match", [
    ({"tweak": True}, "drop --tweak"),
    ({"env": "Hopper-v5"}, "was trained on env='rt/ContinuousPuddle-v0'"),
])
def test_reward_from_refuses_what_cannot_work(tmp_path, change, match):
    source = train(TrainConfig.flat(**{**TINY, "total_steps": 200}, run_dir=str(tmp_path / "s")))
    cfg = TrainConfig.flat(**{**TINY, "tweak": False, **change}, reward_from=str(source),
                           run_dir=str(tmp_path / "r"))
    with pytest.raises(ValueError, match=match):
        train(cfg)
    assert not (tmp_path / "r").exists()
    untweaked = train(TrainConfig.flat(**{**TINY, "total_steps": 200, "tweak": False},
                                       run_dir=str(tmp_path / "u")))
    with pytest.raises(ValueError, match="has no r~"):
        train(TrainConfig.flat(**{**TINY, "tweak": False}, reward_from=str(untweaked),
                               run_dir=str(tmp_path / "r2")))


@pytest.mark.parametrize("change", ["edit", "move"])
def test_reward_from_resume_needs_nothing_of_the_source(tmp_path, change):
    """A resumed ``--reward-from`` run takes its r~ and how it is used (combine, beta,
    standardize, bound) from its own checkpoint: editing the source's config.json, or moving
    the source away, between the stop and the resume changes nothing."""
    import json
    import shutil

    source = train(TrainConfig.flat(**{**TINY, "total_steps": 400}, seed=1,
                                    run_dir=str(tmp_path / "src")))
    cfg = TrainConfig.flat(**{**TINY, "tweak": False, "total_steps": 400}, seed=2,
                           reward_from=str(source), run_dir=str(tmp_path / "full"))
    full = train(cfg)
    cut = cfg.replace(run_dir=str(tmp_path / "cut"))
    train(cut, stop_at=350)  # checkpoint at 300
    if change == "edit":  # the source now says r~ is added to r, scaled by 5, standardized
        saved = json.loads((source / runs.CONFIG).read_text())
        saved["config"]["tweaker"].update(combine="add", beta=5.0, standardize=True)
        (source / runs.CONFIG).write_text(json.dumps(saved))
    else:
        shutil.move(str(source), str(tmp_path / "elsewhere"))
    train(cut.replace(resume=True))
    assert (tmp_path / "cut" / runs.EVALS).read_text() == (full / runs.EVALS).read_text()


def test_evaluation_reset_seeds_never_collide_across_runs_or_purposes():
    """Scheme 1 (``seed * 1_000_003 + 10_000_000 / 20_000_000 + i``) gave seed 10's
    training evaluations the reset seeds of seed 0's final one; scheme 2 is injective."""
    from rt.deep.evaluate import eval_seeds

    old = set(eval_seeds(10, 100, scheme=1)) & set(eval_seeds(0, 100, final=True, scheme=1))
    assert old  # the collision the issue found
    seen: list[int] = []
    for seed in range(40):
        for final in (False, True):
            seen += eval_seeds(seed, 200, final=final)
    assert len(set(seen)) == len(seen)
    assert eval_seeds(2**32 - 1, 3, final=True)[-1] < 2**63  # the largest run seed


def test_a_run_keeps_its_evaluation_seeding_when_resumed(tmp_path, monkeypatch):
    """A run started under scheme 1 (no ``eval_seeding`` in config.json, e.g. a pilot run
    checkpointed before the change) resumes and finishes under scheme 1: the stop + resume
    equals the uninterrupted run under scheme 1."""
    import json

    from rt.deep import evaluate
    from rt.deep import train as train_mod

    schemes: list[int] = []
    real = evaluate.eval_seeds

    def recorded(seed, n, final=False, scheme=2):
        schemes.append(scheme)
        return real(seed, n, final, scheme)

    # the training evaluations (rt.deep.train) and the final one (rt.deep.evaluate)
    monkeypatch.setattr(train_mod, "eval_seeds", recorded)
    monkeypatch.setattr(evaluate, "eval_seeds", recorded)
    opts = {**TINY, "tweak": False, "total_steps": 400}
    monkeypatch.setattr(run_files, "EVAL_SEEDING", 1)
    full = train(TrainConfig.flat(**opts, run_dir=str(tmp_path / "full")))
    cut = TrainConfig.flat(**opts, run_dir=str(tmp_path / "cut"))
    train(cut, stop_at=350)
    payload = json.loads((tmp_path / "cut" / runs.CONFIG).read_text())
    payload.pop("eval_seeding")  # as the configs written before the key existed
    (tmp_path / "cut" / runs.CONFIG).write_text(json.dumps(payload))
    monkeypatch.setattr(run_files, "EVAL_SEEDING", 2)
    schemes.clear()
    train(cut.replace(resume=True))
    assert schemes and set(schemes) == {1}  # the evaluations after the resume, the final one
    assert (tmp_path / "cut" / runs.EVALS).read_text() == (full / runs.EVALS).read_text()
    assert (tmp_path / "cut" / runs.FINAL).read_text() == (full / runs.FINAL).read_text()
    assert run_files.read_eval_seeding(full) == 1
    schemes.clear()
    fresh = train(TrainConfig.flat(**opts, run_dir=str(tmp_path / "fresh")))
    assert run_files.read_eval_seeding(fresh) == 2 and set(schemes) == {2}


def test_a_run_too_short_for_its_budget_says_so(tmp_path, capsys):
    """``rt deep train --tweak --total-steps 4000`` with the paper's defaults (25k random
    steps, r~ from 50k) learned nothing, silently."""
    from rt.deep.train import budget_warnings

    short = TrainConfig.flat(tweak=True, total_steps=4000)
    assert [w.split(":")[0] for w in budget_warnings(short)] == [
        "start_steps=25000 >= total_steps=4000", "tweak_warmup=50000 >= total_steps=4000"]
    assert budget_warnings(TrainConfig.flat(**TINY)) == []
    train(TrainConfig.flat(**{**TINY, "total_steps": 100}, run_dir=str(tmp_path / "r")))
    assert "warning: start_steps=150 >= total_steps=100" in capsys.readouterr().err


def test_tensorboard_separates_training_diagnostics_and_logs_training_returns(tmp_path):
    """Training losses were logged under ``eval/`` and no training episode return was logged
    (SB3's ``rollout/ep_rew_mean``)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = train(TrainConfig.flat(**TINY, run_dir=str(tmp_path / "r")))
    acc = EventAccumulator(str(run_dir / runs.TB))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/critic_loss", "train/q1", "eval/return_mean", "rollout/ep_rew_mean",
            "rollout/ep_len_mean"} <= tags
    assert not {"eval/critic_loss", "eval/q1"} & tags
    lens = [e.value for e in acc.Scalars("rollout/ep_len_mean")]
    assert all(1 <= v <= 100 for v in lens)  # the puddle's T = 100


def test_a_finished_run_records_its_tweaker_compute_and_its_time(tmp_path):
    """final.json's ``tweak_rows`` (the states the tweaker's updates evaluated; a subsample
    evaluates fewer) and timing.json's seconds, summed over a kill and a resume, beside a
    final.json that stays the uninterrupted run's."""
    full = train(TrainConfig.flat(**TINY, run_dir=str(tmp_path / "full")))
    rows = run_files.read_final(full / runs.FINAL)["tweak_rows"]
    sub = train(TrainConfig.flat(**TINY, tweak_subsample=2, run_dir=str(tmp_path / "sub")))
    assert 0 < run_files.read_final(sub / runs.FINAL)["tweak_rows"] < rows
    plain = train(TrainConfig.flat(**{**TINY, "tweak": False}, run_dir=str(tmp_path / "p")))
    assert "tweak_rows" not in run_files.read_final(plain / runs.FINAL)
    timing = json.loads((full / runs.TIMING).read_text())
    assert timing["steps"] == TINY["total_steps"] and timing["train_seconds"] > 0
    assert timing["seeds_in_process"] == 1
    assert timing["steps_per_second"] == pytest.approx(
        timing["steps"] / timing["train_seconds"])
    cfg = TrainConfig.flat(**TINY, run_dir=str(tmp_path / "killed"))
    train(cfg, stop_at=450)
    before = checkpoints.load(tmp_path / "killed" / runs.CHECKPOINT)["train_seconds"]
    assert before > 0 and not (tmp_path / "killed" / runs.TIMING).exists()
    resumed = train(cfg.replace(resume=True))
    assert json.loads((resumed / runs.TIMING).read_text())["train_seconds"] > before
    assert run_files.read_final(resumed / runs.FINAL)["tweak_rows"] == rows


def test_the_committed_runs_configs_still_load():
    """Every ``config.json`` of an ``rt deep train`` run kept under studies/results (nested
    configs) reads into today's TrainConfig and writes back unchanged."""
    import json
    from pathlib import Path

    from rt.config import flatten

    results = Path(__file__).resolve().parents[1] / "studies" / "results"
    files = [f for f in sorted(results.glob("**/config.json"))
             if isinstance(json.loads(f.read_text()).get("config"), dict)]
    if not files:
        pytest.skip("no committed runs here")
    for f in files:
        cfg = TrainConfig.from_saved(run_files.read_config(f.parent))
        assert TrainConfig.flat(**flatten(cfg)) == cfg, f


def test_r_tilde_against_the_forward_velocity_of_the_evaluation_steps():
    """evaluate_episodes(reward=...) correlates r~(s_t) with info["x_velocity"] of the step
    from s_t, over every step; the episodes themselves are unchanged by it."""
    import gymnasium as gym

    from rt.deep.evaluate import ActionScale, evaluate_episodes
    from rt.deep.nets import Actor

    class Walker(gym.Env):
        """x_velocity = 2 * obs[0] of the state the step starts from."""

        observation_space = gym.spaces.Box(-1.0, 1.0, (2,))
        action_space = gym.spaces.Box(-1.0, 1.0, (1,))

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            self.s, self.t = self.np_random.uniform(-1, 1, 2).astype(np.float32), 0
            return self.s, {}

        def step(self, a):
            v, self.t = 2.0 * float(self.s[0]), self.t + 1
            self.s = self.np_random.uniform(-1, 1, 2).astype(np.float32)
            return self.s, v, False, self.t >= 20, {"x_velocity": v}

    env = Walker()
    torch.manual_seed(0)
    actor, scale = Actor(2, 1, (8,)), ActionScale.from_space(env.action_space)
    plain = evaluate_episodes(actor, env, scale, [1, 2, 3])
    assert math.isnan(plain.velocity_correlation)
    ahead = evaluate_episodes(actor, env, scale, [1, 2, 3], reward=lambda s: s[:, 0])
    back = evaluate_episodes(actor, env, scale, [1, 2, 3], reward=lambda s: -3 * s[:, 0] + 1)
    other = evaluate_episodes(actor, env, scale, [1, 2, 3], reward=lambda s: s[:, 1])
    assert ahead.velocity_correlation == pytest.approx(1.0)
    assert back.velocity_correlation == pytest.approx(-1.0)
    assert abs(other.velocity_correlation) < 0.3  # the other coordinate: unrelated
    np.testing.assert_array_equal(ahead.returns, plain.returns)
    # an env without the velocity (the testbed): NaN, not a number made up
    from rt.deep.envs import PUDDLE_ID, make_env

    puddle = make_env(PUDDLE_ID, "finite")
    actor3 = Actor(3, 2, (8,))
    ep = evaluate_episodes(actor3, puddle, ActionScale.from_space(puddle.action_space), [0],
                           reward=lambda s: s[:, 0])
    assert math.isnan(ep.velocity_correlation)


def test_evals_csv_of_a_resumed_run_keeps_rows_from_before_a_column(tmp_path):
    """A run resumed with a newer version writes rows with a column its old rows lack: the
    old rows leave it blank (read as NaN), the file stays readable."""
    rows = [{"step": 100.0, "return_mean": -5.0},
            {"step": 200.0, "return_mean": -4.0, "r_tilde_velocity_correlation": 0.5}]
    run_files.write_evals(tmp_path, rows)
    back = run_files.read_evals(tmp_path)
    assert math.isnan(back[0]["r_tilde_velocity_correlation"])
    assert back[1]["r_tilde_velocity_correlation"] == 0.5


def test_reward_diagnostics_are_those_of_r_tilde_on_the_last_batch(tmp_path):
    """The logged r~ statistics are computed on the last TD3 batch's states s_t against its
    true rewards: a tweaker equal to 2 r(s_t) gives correlation +1 and twice r's mean, its
    negative -1 (a sign flip in the diagnostics would pass the range checks above)."""
    from rt.deep.buffer import Batch

    cfg = TrainConfig.flat(**{**TINY, "env": "rt/ContinuousPuddle-v0", "tweak": True})
    tr = Trainer(cfg, tmp_path / "run")
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(32, tr.obs_dim, generator=g)
    reward = obs[:, 0] - 0.5  # a function of s_t alone
    tr._last_batch = Batch(obs=obs, action=torch.zeros(32, tr.act_dim), reward=reward,
                           next_obs=torch.rand(32, tr.obs_dim, generator=g),
                           not_done=torch.ones(32))
    for sign in (1.0, -1.0):
        tr.tweaker = lambda s, sign=sign: sign * 2.0 * (s[:, 0] - 0.5)
        d = tr.reward_diagnostics()
        assert d["r_tilde_r_correlation"] == pytest.approx(sign)
        assert d["r_tilde_mean"] == pytest.approx(sign * 2.0 * float(reward.mean()), abs=1e-6)
        assert d["r_mean"] == pytest.approx(float(reward.mean()), abs=1e-6)
        lo, hi = sorted((sign * 2.0 * float(reward.min()), sign * 2.0 * float(reward.max())))
        assert (d["r_tilde_min"], d["r_tilde_max"]) == (pytest.approx(lo), pytest.approx(hi))
