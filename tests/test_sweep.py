"""``rt deep sweep``: the grid's runs equal direct ``rt deep train`` runs; re-runs continue.

Two tiny continuous-puddle runs (gamma 0.9, seed 3, with and without r~) as subprocesses,
compared with the same configurations trained in this process.
"""

import json

import pytest
import torch

from rt.deep import runs
from rt.deep.commands import sweep
from rt.deep.envs import PUDDLE_ID
from rt.deep.train import TrainConfig, train

torch.set_num_threads(1)

TINY = dict(start_steps=150, hidden=(16, 16), batch_size=32, eval_every=200, eval_episodes=2,
            final_episodes=2, tweak_every=4, tweak_segments=8, tweak_max_len=10,
            tweak_pairs=64, tweak_hidden=(16,), tweak_warmup=300, checkpoint_every=300)
TRAIN_ARGS = ("--start-steps 150 --hidden 16 16 --batch-size 32 --eval-every 200 "
              "--eval-episodes 2 --final-episodes 2 --tweak-every 4 --tweak-segments 8 "
              "--tweak-max-len 10 --tweak-pairs 64 --tweak-hidden 16 --tweak-warmup 300 "
              "--checkpoint-every 300")


def config(out, **kw):
    base = dict(env=PUDDLE_ID, gammas=(0.9,), seeds=(3,), tweak="both", total_steps=600,
                jobs=2, out=str(out), train_args=TRAIN_ARGS)
    return sweep.Config(**{**base, **kw})


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    assert sweep.run(config(out)) == 0
    return out


def test_sweep_runs_equal_direct_train_runs(swept, tmp_path):
    names = sorted(p.name for p in swept.iterdir() if p.is_dir() and p.name != "logs")
    assert names == ["g0.9-no-tweak-s3", "g0.9-tweak-s3"]
    for tweak in (True, False):
        name = f"g0.9-{'tweak' if tweak else 'no-tweak'}-s3"
        direct = train(TrainConfig.flat(env=PUDDLE_ID, gamma=0.9, seed=3, tweak=tweak,
                                   total_steps=600, progress=False,
                                   run_dir=str(tmp_path / name), **TINY))
        assert (swept / name / runs.EVALS).read_text() == (direct / runs.EVALS).read_text()
        saved = json.loads((swept / name / runs.CONFIG).read_text())["config"]
        assert saved["tweak"] is tweak and saved["td3"]["hidden"] == [16, 16]
        assert (swept / "logs" / f"{name}.log").exists()
    assert json.loads((swept / "sweep.json").read_text())["train_args"] == TRAIN_ARGS
    assert (swept / "learning_curves.png").read_bytes()[:4] == b"\x89PNG"


def test_rerun_reuses_finished_runs_and_resumes_interrupted_ones(swept, capsys):
    finals = {p.parent.name: p.stat().st_mtime_ns for p in swept.glob("*/final.json")}
    assert len(finals) == 2
    # An interrupted run: its checkpoint is there, final.json is not.
    evals_before = (swept / "g0.9-tweak-s3" / runs.EVALS).read_text()
    (swept / "g0.9-tweak-s3" / runs.FINAL).unlink()
    status = {r.name: (r.status, r.argv[-1]) for r in sweep.plan(config(swept))}
    assert status == {"g0.9-tweak-s3": ("resume", "--resume"),
                      "g0.9-no-tweak-s3": ("done", "300")}
    capsys.readouterr()
    assert sweep.run(config(swept)) == 0
    assert "1 done, 1 to resume, 0 new" in capsys.readouterr().out
    assert (swept / "g0.9-no-tweak-s3" / runs.FINAL).stat().st_mtime_ns == \
        finals["g0.9-no-tweak-s3"]
    assert (swept / "g0.9-tweak-s3" / runs.FINAL).exists()
    assert (swept / "g0.9-tweak-s3" / runs.EVALS).read_text() == evals_before


def test_finished_run_with_another_config_is_an_error(swept):
    with pytest.raises(ValueError, match="batch_size"):
        sweep.plan(config(swept, train_args=TRAIN_ARGS.replace("--batch-size 32",
                                                               "--batch-size 16")))


@pytest.mark.parametrize("args, match", [
    ("--gamma 0.5", "sets gamma itself"),
    ("--no-tweak", "sets tweak itself"),
    ("--run-dir=x", "sets run_dir itself"),
    ("--bogus 1", "no option '--bogus'"),
    ("--batch-size many", "rejects it"),
])
def test_bad_train_args_are_named(tmp_path, args, match):
    with pytest.raises(ValueError, match=match):
        sweep.plan(config(tmp_path / "out", train_args=args))


@pytest.mark.parametrize("field, value", [("gammas", ()), ("seeds", ()), ("tweak", "maybe"),
                                          ("total_steps", 0), ("jobs", 0)])
def test_bad_config_is_named(tmp_path, field, value):
    with pytest.raises(ValueError, match=field):
        config(tmp_path, **{field: value})


def test_dry_run_runs_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert sweep.run(config(out, seeds=(0, 1), dry_run=True)) == 0
    text = capsys.readouterr().out
    assert "4 runs" in text and text.count("   new  rt deep train") == 4
    assert "--gamma 0.9 --seed 1 --no-tweak" in text
    assert not out.exists()


def test_command_line_takes_train_args_as_one_string(tmp_path, capsys):
    from rt.cli import main as cli_main

    out = tmp_path / "out"
    assert cli_main(["deep", "sweep", "--gammas", "0.97", "--seeds", "5", "--tweak", "on",
                     "--train-args", "--td3-compile --batch-size 64", "--out", str(out),
                     "--dry-run"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "rt deep train" in ln]
    assert len(lines) == 1
    assert "--gamma 0.97 --seed 5 --tweak" in lines[0]
    assert lines[0].endswith("--td3-compile --batch-size 64")


@pytest.mark.parametrize("args", ["--see 5", "--gam 0.5", "--no-tw", "--run-d X"])
def test_abbreviated_train_args_are_refused(tmp_path, args):
    """Abbreviations used to override the grid silently (two "seeds" were one run)."""
    with pytest.raises(ValueError, match="no option"):
        sweep.plan(config(tmp_path / "out", train_args=args))


def test_a_single_option_as_train_args_is_accepted(tmp_path, capsys):
    """``--train-args "--td3-compile"`` used to be rejected by argparse."""
    from rt.cli import main as cli_main

    assert cli_main(["deep", "sweep", "--gammas", "0.9", "--seeds", "1", "--tweak", "off",
                     "--train-args", "--td3-compile", "--out", str(tmp_path / "o"),
                     "--dry-run"]) == 0
    assert capsys.readouterr().out.rstrip().endswith("--td3-compile")


def test_the_sweep_skips_a_run_whose_trainer_holds_its_lock(tmp_path, capsys):
    """After a kill -9 of a sweep its orphan held the folder: a new sweep started a second
    trainer there and reported a false failure. Now the run's own lock is respected."""
    out = tmp_path / "out"
    cfg = config(out, tweak="off")
    run_dir = sweep.plan(cfg)[0].run_dir
    with runs.RunLock(run_dir):
        assert sweep.run(cfg) == 0
    text = capsys.readouterr().out
    assert "skip   g0.9-no-tweak-s3: another process is training it" in text
    assert not (run_dir / runs.CONFIG).exists()


def test_training_children_die_with_the_sweep(tmp_path):
    """A kill -9 of the sweep used to leave its children training as orphans."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    code = ("from rt.deep.commands import sweep; import sys; sys.exit(sweep.run(sweep.Config("
            f"env={PUDDLE_ID!r}, gammas=(0.9,), seeds=(1,), tweak='off', total_steps=10**7, "
            f"jobs=1, out={str(out)!r}, train_args='--start-steps 100 --hidden 8 "
            "--batch-size 8 --eval-every 1000000')))")
    parent = subprocess.Popen([sys.executable, "-c", code])
    run_dir = out / "g0.9-no-tweak-s1"
    deadline = time.time() + 120
    while time.time() < deadline and not (run_dir / runs.TB).exists():
        time.sleep(0.2)
    child = int((run_dir / runs.LOCK).read_text())
    time.sleep(3.0)  # training
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 60
    while time.time() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail("the training child outlived the killed sweep")
    assert runs.load(out / "g0.9-no-tweak-s1" / runs.CHECKPOINT)["step"] > 0  # it checkpointed
