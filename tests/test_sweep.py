"""``rt deep sweep``: the grid's runs equal direct ``rt deep train`` runs; re-runs continue.

Two tiny continuous-puddle runs (gamma 0.9, seed 3, methods td3 and rt) as subprocesses,
compared with the same configurations trained in this process. Grid parsing, study files,
names and study.json without training: tests/test_study.py; the Ray engine: tests/test_ray.py.
"""

import json

import pytest
import torch

from rt.deep import checkpoints, run_files, runs
from rt.deep.commands import sweep
from rt.deep.config import TrainConfig
from rt.deep.envs import PUDDLE_ID
from rt.deep.train import train
from tests.conftest import TINY_UNSWEPT

torch.set_num_threads(1)

#: :data:`tests.conftest.TINY_UNSWEPT`, learning from step 100 on; the same as TRAIN_ARGS.
RUN = {**TINY_UNSWEPT, "start_steps": 100, "tweak_warmup": 200, "checkpoint_every": 200}
TRAIN_ARGS = (f"--env {PUDDLE_ID} --total-steps 400 --start-steps 100 --hidden 16 16 "
              "--batch-size 32 --eval-every 200 --eval-episodes 2 --final-episodes 2 "
              "--tweak-every 4 --tweak-segments 8 --tweak-max-len 10 --tweak-pairs 64 "
              "--tweak-hidden 16 --tweak-warmup 200 --checkpoint-every 200")
NAMES = ["rt-g0.9-s3", "td3-g0.9-s3"]


def config(out, **kw):
    base = dict(grid=("gamma=0.9", "method=td3,rt"), seeds=("3",), jobs=2, out=str(out),
                train_args=TRAIN_ARGS)
    return sweep.Config(**{**base, **kw})


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    import sys

    out = tmp_path_factory.mktemp("sweep")
    ray = sys.modules.get("ray", False)
    sys.modules["ray"] = None  # the local engine never imports ray (an import would fail)
    try:
        assert sweep.run(config(out)) == 0
    finally:
        if ray is False:
            del sys.modules["ray"]
        else:
            sys.modules["ray"] = ray
    return out


def test_sweep_runs_equal_direct_train_runs(swept, tmp_path, capsys):
    names = sorted(p.name for p in swept.iterdir() if p.is_dir() and p.name != "logs")
    assert names == NAMES
    # (the td3 run equals the Ray engine's in tests/test_ray.py)
    direct = train(TrainConfig.flat(env=PUDDLE_ID, gamma=0.9, seed=3, tweak=True,
                                    total_steps=400, progress=False,
                                    run_dir=str(tmp_path / "rt"), **RUN))
    assert (swept / "rt-g0.9-s3" / runs.EVALS).read_text() == (direct / runs.EVALS).read_text()
    assert (swept / "rt-g0.9-s3" / runs.FINAL).read_text() == (direct / runs.FINAL).read_text()
    for name, tweak in (("rt-g0.9-s3", True), ("td3-g0.9-s3", False)):
        saved = json.loads((swept / name / runs.CONFIG).read_text())["config"]
        assert saved["tweak"] is tweak and saved["td3"]["hidden"] == [16, 16]
        assert (swept / "logs" / f"{name}.log").exists()
    study = json.loads((swept / "study.json").read_text())
    assert study["version"] == 1 and study["env"] == PUDDLE_ID
    assert study["axes"] == {"gamma": [0.9], "method": ["td3", "rt"]}
    assert study["fixed"]["batch_size"] == 32 and study["seeds"] == [3]
    assert [(r["name"], r["run_dir"], r["method"], r["gamma"], r["seed"]) for r in
            study["runs"]] == [("td3-g0.9-s3", "td3-g0.9-s3", "td3", 0.9, 3),
                               ("rt-g0.9-s3", "rt-g0.9-s3", "rt", 0.9, 3)]
    assert study["command"].startswith("rt deep sweep --grid gamma=0.9 method=td3,rt")
    assert (swept / "learning_curves.png").read_bytes()[:4] == b"\x89PNG"


def test_rerun_reuses_finished_runs_and_resumes_interrupted_ones(swept, capsys):
    finals = {p.parent.name: p.stat().st_mtime_ns for p in swept.glob("*/final.json")}
    assert len(finals) == 2
    # An interrupted run: its checkpoint is there, final.json is not.
    evals_before = (swept / "rt-g0.9-s3" / runs.EVALS).read_text()
    (swept / "rt-g0.9-s3" / runs.FINAL).unlink()
    status = {r.name: (r.status, r.argv[-1]) for r in sweep.plan(config(swept))}
    assert status == {"rt-g0.9-s3": ("resume", "--resume"),
                      "td3-g0.9-s3": ("done", "200")}
    capsys.readouterr()
    assert sweep.run(config(swept)) == 0
    text = capsys.readouterr().out
    assert "1 done, 1 to resume, 0 new" in text
    assert f"rt deep report {swept} --out {swept / 'report'}" in text
    assert (swept / "td3-g0.9-s3" / runs.FINAL).stat().st_mtime_ns == finals["td3-g0.9-s3"]
    assert (swept / "rt-g0.9-s3" / runs.FINAL).exists()
    assert (swept / "rt-g0.9-s3" / runs.EVALS).read_text() == evals_before


def test_a_run_carried_in_parts_is_not_started_again(tmp_path):
    """A checkpoint carried in parts (studies/carry_unfinished.sh) but not yet joined: the
    sweep refuses to start the run anew (which would drop the carried steps) and says how."""
    cfg = config(tmp_path / "out", grid=("gamma=0.9", "method=td3"))
    run_dir = sweep.plan(cfg)[0].run_dir
    run_dir.mkdir(parents=True)
    (run_dir / runs.CARRIED).write_text("0" * 64 + "  checkpoint.pt\n")
    with pytest.raises(ValueError, match="carry_unfinished.sh restore"):
        sweep.plan(cfg)
    (run_dir / runs.CARRIED).unlink()
    assert sweep.plan(cfg)[0].status == "new"


def test_finished_run_with_another_config_is_an_error(swept):
    with pytest.raises(ValueError, match="td3-g0.9-s3.*batch_size"):
        sweep.plan(config(swept, train_args=TRAIN_ARGS.replace("--batch-size 32",
                                                               "--batch-size 16")))


def test_a_study_json_with_other_grid_values_is_an_error(swept, tmp_path):
    """Same folder names, other study: the stored study.json names the run and option."""
    stored = json.loads((swept / "study.json").read_text())
    stored["runs"][0]["values"]["gamma"] = 0.5
    (swept / "study.json").write_text(json.dumps(stored))
    try:
        with pytest.raises(ValueError, match=r"td3-g0.9-s3 belongs to the study.*grid gamma: "
                                             r"stored 0.5 vs now 0.9"):
            sweep.plan(config(swept))
    finally:
        stored["runs"][0]["values"]["gamma"] = 0.9
        (swept / "study.json").write_text(json.dumps(stored))


def test_the_sweep_skips_a_run_whose_trainer_holds_its_lock(tmp_path, capsys):
    """After a kill -9 of a sweep its orphan held the folder: a new sweep started a second
    trainer there and reported a false failure. Now the run's own lock is respected."""
    out = tmp_path / "out"
    cfg = config(out, grid=("gamma=0.9", "method=td3"))
    run_dir = sweep.plan(cfg)[0].run_dir
    with runs.RunLock(run_dir):
        assert sweep.run(cfg) == 3  # not 0: the run is not finished
    captured = capsys.readouterr()
    text = captured.out
    assert "skip   td3-g0.9-s3: another process is training it" in text
    assert "1 run(s) skipped" in captured.err
    assert "FAILED" not in text
    assert not (run_dir / runs.CONFIG).exists()


def test_training_children_die_with_the_sweep(tmp_path):
    """A kill -9 of the sweep used to leave its children training as orphans; the restarted
    sweep then resumes the run (no second trainer, no false failure)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    args = (f"--env {PUDDLE_ID} --start-steps 100 --hidden 8 --batch-size 8 "
            "--eval-every 1000000 --final-episodes 1 --eval-episodes 1")
    code = ("from rt.deep.commands import sweep; import sys; sys.exit(sweep.run(sweep.Config("
            f"grid=('gamma=0.9', 'method=td3'), seeds=('1',), jobs=1, out={str(out)!r}, "
            f"train_args={args + ' --total-steps 10000000'!r})))")
    parent = subprocess.Popen([sys.executable, "-c", code])
    run_dir = out / "td3-g0.9-s1"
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
    assert checkpoints.load(run_dir / runs.CHECKPOINT)["step"] > 0  # it checkpointed
    # the restarted sweep resumes it (the same folder, the same config)
    cfg = sweep.Config(grid=("gamma=0.9", "method=td3"), seeds=("1",), out=str(out),
                       train_args=args + " --total-steps 10000000")
    [r] = sweep.plan(cfg)
    assert r.status == "resume" and r.argv[-1] == "--resume"


def test_a_child_whose_sweep_died_before_its_prctl_does_not_train():
    """A sweep killed between fork and the child's prctl(PR_SET_PDEATHSIG) sent no signal;
    the child sees another parent than the sweep and exits before exec."""
    import functools
    import os
    import subprocess
    import sys

    from rt.deep import engines

    code = [sys.executable, "-c", "print('trained')"]
    ok = subprocess.run(code, capture_output=True, text=True,
                        preexec_fn=functools.partial(engines._die_with_parent, os.getpid()))
    assert (ok.returncode, ok.stdout) == (0, "trained\n")
    orphan = subprocess.run(code, capture_output=True, text=True,
                            preexec_fn=functools.partial(engines._die_with_parent, 2**22 + 7))
    assert (orphan.returncode, orphan.stdout) == (1, "")


def test_stack_seeds_trains_each_cell_in_one_process_into_single_run_folders(tmp_path,
                                                                           capsys):
    """``--stack-seeds``: one ``rt deep train --seeds`` process per cell, each seed in the
    folder, with the config, a single run of the sweep would have; a second sweep finds
    them done."""
    out = tmp_path / "stacked"
    assert sweep.run(config(out, seeds=("3-4",), stack_seeds=True)) == 0
    log = capsys.readouterr().out
    assert "start  rt-g0.9-s3,4 (new; 2 seeds in one process)" in log
    assert "start  td3-g0.9-s3,4 (new; 2 seeds in one process)" in log
    assert sorted(p.name for p in (out / "logs").iterdir()) == ["rt-g0.9-s3,4.log",
                                                               "td3-g0.9-s3,4.log"]
    plan = sweep.plan(config(out, seeds=("3-4",)))
    assert [r.status for r in plan] == ["done"] * 4
    for r in plan:
        saved = TrainConfig.from_saved(run_files.read_config(r.run_dir))
        assert saved == r.config.replace(run_dir=str(r.run_dir))  # a single run's config
        assert not (r.run_dir / runs.LOCK).exists()
        assert not (r.run_dir / ".sweep.lock").exists()
    with pytest.raises(ValueError, match="stack_seeds=True needs --engine local"):
        config(out, stack_seeds=True, engine="ray")


def test_a_frozen_r_tilde_study_is_a_sweep_axis(swept, tmp_path, capsys):
    """``reward_from_study`` + a ``reward_from`` axis of source methods: each run is a fresh
    agent (no tweaker) paid the frozen r~ of the source study's run of its env, gamma and
    seed (or of a ``reward_from_seed`` axis); a re-run is done; bad sources are refused
    before anything is written."""
    import numpy as np

    from rt.config import flatten
    from rt.deep import load_run
    from rt.deep.presets import method_of

    out = tmp_path / "frozen"
    args = TRAIN_ARGS + " --reward-from-which last"
    cfg = sweep.Config(grid=("gamma=0.9", "reward_from=rt", "reward_from_seed=3"),
                       seeds=("0", "2"), jobs=2, out=str(out), train_args=args,
                       reward_from_study=str(swept))
    assert sweep.run(cfg) == 0
    names = sorted(p.name for p in out.iterdir() if p.is_dir() and p.name != "logs")
    assert names == ["frozen-last-g0.9-from-rt-r3-s0", "frozen-last-g0.9-from-rt-r3-s2"]
    src = swept / "rt-g0.9-s3"
    for name, seed in zip(names, (0, 2), strict=True):
        c = TrainConfig.from_saved(run_files.read_config(out / name))
        assert (c.tweak, c.reward_from, c.reward_from_which, c.seed) == \
            (False, str(src), "last", seed)
        assert method_of(flatten(c)) == "frozen-last"
        frozen = checkpoints.load(out / name / runs.LAST)["tweaker"]  # the r~ it was paid
        want = checkpoints.load(src / runs.LAST)["tweaker"]
        assert frozen.keys() == want.keys() and all(torch.equal(frozen[k], want[k])
                                                    for k in want)
        obs = np.zeros((3, 2), np.float32)
        np.testing.assert_array_equal(load_run(out / name, "last").reward(obs, np.arange(3)),
                                      load_run(src, "last").reward(obs, np.arange(3)))
    stored = json.loads((out / "study.json").read_text())
    assert stored["reward_from_study"] == str(swept)
    assert stored["runs"][0]["values"] == {"gamma": 0.9, "reward_from": "rt",
                                           "reward_from_seed": 3}
    # the default source seed is the run's own; a second sweep finds every run done
    own = sweep.Config(**{**cfg.__dict__, "grid": ("gamma=0.9", "reward_from=rt"),
                          "seeds": ("3",), "dry_run": True})
    [r] = sweep.plan(own)
    assert r.name == "frozen-last-g0.9-from-rt-s3" and r.config.reward_from == str(src)
    capsys.readouterr()
    assert sweep.run(cfg) == 0
    assert "(2 done, 0 to resume, 0 new)" in capsys.readouterr().out
    bad = [(dict(grid=("gamma=0.9", "reward_from=rt-calibrated")),
            "holds no rt-calibrated run of env="),
           (dict(grid=("gamma=0.95", "reward_from=rt")), "gamma=0.95, seed=0"),
           (dict(grid=("gamma=0.9", "reward_from=rtt")), "did you mean rt"),
           (dict(grid=("gamma=0.9",)), "needs a reward_from axis"),
           (dict(reward_from_study=str(tmp_path / "nowhere")), "is not a folder"),
           (dict(reward_from_study=""), "'reward_from_seed' needs reward_from_study"),
           (dict(train_args=args + " --reward-from x", grid=("gamma=0.9",)),
            "needs a reward_from axis")]
    for change, message in bad:
        with pytest.raises(ValueError, match=message):
            sweep.plan(sweep.Config(**{**cfg.__dict__, "out": str(tmp_path / "x"), **change}))
    assert not (tmp_path / "x").exists()
    # a source run that has not finished is named
    (swept / "rt-g0.9-s3" / runs.FINAL).rename(tmp_path / "final.json")
    try:
        with pytest.raises(ValueError, match="rt-g0.9-s3 has not finished"):
            sweep.plan(sweep.Config(**{**cfg.__dict__, "out": str(tmp_path / "y")}))
    finally:
        (tmp_path / "final.json").rename(swept / "rt-g0.9-s3" / runs.FINAL)
