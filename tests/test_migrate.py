"""``rt deep migrate``: run folders of earlier versions of rt rewritten into the current layout.

The old folder ``tests/data/run_112cbb3`` was written by ``rt deep train`` of commit
``112cbb39ed9b2c1bc2a66244b20d259c9733fe9d`` (the last commit before the nested
``TrainConfig``, d2dbed4; no run folder of that time is in git history: ``studies/results``
is tracked from 64b4ca8 on, all nested), with ``--env rt/ContinuousPuddle-v0 --gamma 0.5
--total-steps 600 --start-steps 200 --eval-every 300 --eval-episodes 2 --final-episodes 2
--checkpoint-every 300 --hidden 32 32 --buffer-size 600 --batch-size 32 --run-dir
/tmp/hC_oldrun --no-progress`` (``tb/`` and ``learning_curve.png`` left out). It has what
today's loaders no longer read: a flat ``config.json`` (``td3_impl``, ``compile``), the
two-critic agent's checkpoint (``"agent"``, ``"agent_optim"``), a ``best_actor.pt`` without
``"tweaker"``, no ``last_actor.pt``, and ``.pt`` files of the format before the digest
(plain ``torch.save``).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from rt.cli import main as cli_main
from rt.deep import checkpoints, load_run, run_files, runs
from rt.deep.commands.migrate import MigrationError, flat_config, migrate
from rt.deep.config import TrainConfig
from rt.deep.envs import PUDDLE_ID, make_env, time_limit
from rt.deep.evaluate import ActionScale
from rt.deep.load import Policy
from rt.deep.nets import Actor
from rt.deep.train import Trainer, train
from tests.conftest import TINY

OLD = Path(__file__).resolve().parent / "data" / "run_112cbb3"

#: The options of OLD's flat config.json, by today's names (``compile`` -> both).
OLD_OPTIONS = dict(env=PUDDLE_ID, gamma=0.5, mode="finite", total_steps=600, seed=0,
                   start_steps=200, batch_size=32, hidden=(32, 32), lr=3e-4, tau=0.005,
                   policy_noise=0.2, noise_clip=0.5, policy_delay=2, expl_noise=0.1,
                   buffer_size=600, eval_every=300, eval_episodes=2, final_episodes=2,
                   tweak=False, tweak_every=4, tweak_segments=256, tweak_max_len=100,
                   tweak_pairs=4096, tweak_lr=3e-4, tweak_hidden=(256, 256, 256),
                   tweak_warmup=50_000, tweak_holdout_every=10, tweak_precision="auto",
                   td3_precision="fp32", td3_compile=False, tweak_compile=False,
                   run_dir="/tmp/hC_oldrun", resume=False, checkpoint_every=300, threads=1,
                   progress=False)


def _contents(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def _old_policy(actor_sd: dict) -> Policy:
    """A policy of the old file's actor weights, built by hand (not through load_run)."""
    env = make_env(PUDDLE_ID, "finite")
    actor = Actor(int(env.observation_space.shape[0]), int(env.action_space.shape[0]), (32, 32))
    actor.load_state_dict(actor_sd)
    policy = Policy(actor.requires_grad_(False).eval(), ActionScale.from_space(env.action_space),
                    time_limit(env))
    env.close()
    return policy


@pytest.fixture
def old(tmp_path) -> Path:
    d = tmp_path / "old"
    shutil.copytree(OLD, d)
    return d


@pytest.fixture(scope="module")
def current(tmp_path_factory) -> Path:
    """A finished TINY run of today's rt (tweaking: best, last, checkpoint)."""
    base = tmp_path_factory.mktemp("migrate")
    return train(TrainConfig.flat(**TINY, seed=2, run_dir=str(base / "run")))


def test_an_old_run_folder_is_rewritten_and_loads_as_the_old_files_said(old, capsys):
    with pytest.raises(runs.RunFolderError):  # what today's loaders make of it
        load_run(old)
    before = _contents(old)
    assert cli_main(["deep", "migrate", str(old), "--dry-run"]) == 0
    assert "would rewrite best_actor.pt, checkpoint.pt, config.json, last_actor.pt" in \
        capsys.readouterr().out
    assert _contents(old) == before  # --dry-run writes nothing
    assert [p.name for p in migrate(old)] == [runs.BEST, runs.CHECKPOINT, runs.CONFIG,
                                              runs.LAST]
    # the config: the old converter's (compile -> both, td3_impl dropped), now nested
    cfg = TrainConfig.from_saved(run_files.read_config(old))
    assert cfg == TrainConfig.flat(**OLD_OPTIONS)
    assert cfg == flat_config(json.loads((OLD / runs.CONFIG).read_text())["config"])
    # the policies: those of the old files' actor weights
    best_sd = torch.load(OLD / runs.BEST, weights_only=True)["actor"]
    agent = torch.load(OLD / runs.CHECKPOINT, weights_only=True)["agent"]
    last_sd = {k[len("actor."):]: v for k, v in agent.items() if k.startswith("actor.")}
    obs = np.random.default_rng(0).uniform(0, 1, size=(20, 2)).astype(np.float32)
    t = np.arange(20) * 4
    for which, sd, step in (("best", best_sd, 300), ("last", last_sd, 600)):
        run = load_run(old, which)
        assert run.step == step and run.reward is None and run.final is not None
        mine = _old_policy(sd)
        for o, k in zip(obs, t, strict=True):
            assert np.array_equal(run.policy.act(o, int(k)), mine.act(o, int(k)))
    # the checkpoint loads into today's Trainer (the two-critic agent's layout converted)
    trainer = Trainer(cfg.replace(resume=True), old)
    trainer.load_state_dict(checkpoints.load(old / runs.CHECKPOINT))
    assert trainer.step == 600 and [r["step"] for r in trainer.evals] == [300.0, 600.0]
    got = trainer.agent.get_state()["actor"]
    assert all(torch.equal(got[k], last_sd[k]) for k in last_sd)
    # once current, a second migration leaves it as it is
    after = _contents(old)
    assert migrate(old) == [] and _contents(old) == after
    assert cli_main(["deep", "migrate", str(old)]) == 0
    assert capsys.readouterr().out.strip() == f"{old}: already current"


def test_the_flat_config_converter():
    """``compile`` meant both compile flags; ``td3_impl`` chose between two equal updates."""
    saved = {**{k: list(v) if isinstance(v, tuple) else v for k, v in OLD_OPTIONS.items()
                if not k.endswith("_compile")}, "td3_impl": "fused", "compile": True}
    cfg = flat_config(saved)
    assert cfg.td3.compile and cfg.tweaker.compile
    assert cfg.replace(td3_compile=False, tweak_compile=False) == TrainConfig.flat(
        **OLD_OPTIONS)
    with pytest.raises(ValueError, match="no option 'nonsense'"):
        flat_config({**saved, "nonsense": 1})


def test_a_current_folder_is_left_as_it_is(current, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(current, d)
    before = _contents(d)
    assert migrate(d) == [] and migrate(d, dry_run=True) == []
    assert _contents(d) == before


def test_what_cannot_be_converted_is_refused_naming_the_file(old):
    payload = json.loads((old / runs.CONFIG).read_text())
    payload["config"]["tweak"] = True  # a tweaking run: its best policy's r~ is unknown
    (old / runs.CONFIG).write_text(json.dumps(payload))
    before = _contents(old)
    with pytest.raises(MigrationError) as e:
        migrate(old)
    assert str(e.value).startswith(f"{old / runs.BEST} has no key 'tweaker'")
    assert "\n" not in str(e.value) and "cannot convert" in str(e.value)
    assert _contents(old) == before  # nothing of the folder written
    payload["config"]["nonsense"] = 1
    (old / runs.CONFIG).write_text(json.dumps(payload))
    with pytest.raises(MigrationError, match=rf"{old / runs.CONFIG}: saved config cannot be "
                                             r"converted \(.*'nonsense'"):
        migrate(old)
    (old / runs.CHECKPOINT).write_bytes(b"PK\x03\x04 damaged")
    payload["config"].pop("nonsense")
    payload["config"]["tweak"] = False
    (old / runs.CONFIG).write_text(json.dumps(payload))
    with pytest.raises(MigrationError, match=rf"{old / runs.CHECKPOINT} cannot be read"):
        migrate(old)
    with pytest.raises(ValueError, match="runs is empty"):
        cli_main(["deep", "migrate"])


def test_last_actor_is_written_from_the_checkpoint_of_a_run_finished_before_it(current,
                                                                               tmp_path):
    """What ``rt.deep.load.write_last_actor`` did: the layout of the trainer's own file; a
    checkpoint without the env record gives that of the config."""
    d = tmp_path / "run"
    shutil.copytree(current, d)
    (d / runs.LAST).unlink()
    state = checkpoints.load(d / runs.CHECKPOINT)
    del state["env"]  # a checkpoint written before the record
    checkpoints.save_atomic(state, d / runs.CHECKPOINT)
    assert [p.name for p in migrate(d)] == [runs.LAST]
    written, now = checkpoints.load(d / runs.LAST), checkpoints.load(current / runs.LAST)
    assert written.keys() == now.keys() and written["env"] == now["env"]
    for key in ("actor", "tweaker"):
        assert all(torch.equal(written[key][k], now[key][k]) for k in now[key])
    assert (written["step"], written["return_mean"], written["reward_affine"]) == \
        (now["step"], now["return_mean"], now["reward_affine"])
    (d / runs.LAST).unlink()
    (d / runs.FINAL).unlink()  # a run that stopped: its last policy is not final
    assert migrate(d) == []


def test_a_checkpoint_from_before_the_tweaker_streams_gets_fresh_ones(tmp_path):
    """What the trainer did with such a checkpoint (keep its freshly seeded streams)."""
    cfg = TrainConfig.flat(**{**TINY, "total_steps": 200}, run_dir=str(tmp_path))
    a = Trainer(cfg, tmp_path)
    run_files.write_config(tmp_path, cfg)
    for _ in range(170):
        a.env_step()
        a.learn()
        a.step += 1
    old = a.state_dict()
    for key in ("tweak_rng", "tweak_gen", "reward_affine", "tweak_rows", "train_seconds",
                "recent_episodes", "frozen_use"):
        del old[key]
    checkpoints.save_atomic(old, tmp_path / runs.CHECKPOINT)
    assert [p.name for p in migrate(tmp_path)] == [runs.CHECKPOINT]
    b = Trainer(cfg, tmp_path)
    fresh = b.tweak_rng.bit_generator.state, b.tweak_gen.get_state()
    b.load_state_dict(checkpoints.load(tmp_path / runs.CHECKPOINT))
    assert b.tweak_rng.bit_generator.state == fresh[0]
    assert torch.equal(b.tweak_gen.get_state(), fresh[1]) and b.reward_affine is None
    assert b.step == a.step and b.rng.bit_generator.state == a.rng.bit_generator.state
    assert (b.tweak_rows, b.recent_episodes) == (0, []) and np.isnan(b.train_seconds)
