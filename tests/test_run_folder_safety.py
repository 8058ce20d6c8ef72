"""Nothing lost and nothing silently wrong: run folders, locks, checksums, signals, options.

Each test reproduces a hole found by trying ``rt deep train`` adversarially (issue "Nothing
lost and nothing silently wrong", items 1-5 and 8) and checks the fix. The random
fault-injection study is ``benchmarks/faults.py`` (summary in ``docs/reliability.md``).
"""

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from rt.cli import console_main
from rt.cli import main as cli_main
from rt.deep import atomic, checkpoints, run_files, runs
from rt.deep.config import TrainConfig
from rt.deep.train import train
from tests.conftest import TINY

torch.set_num_threads(1)

SMALL = {**TINY, "total_steps": 400, "checkpoint_every": 100, "eval_every": 200}
ROOT = Path(__file__).resolve().parents[1]


def small(tmp_path, name="r", **kw) -> TrainConfig:
    return TrainConfig.flat(**{**SMALL, **kw}, run_dir=str(tmp_path / name))


# ---------------------------------------------------------------- 1. data loss
@pytest.mark.parametrize("left", [runs.CONFIG, runs.EVALS, runs.FINAL])
def test_a_fresh_run_refuses_a_folder_with_a_runs_files(tmp_path, left):
    """With checkpoint.pt deleted, a fresh run used to replace the finished run's files."""
    run_dir = train(small(tmp_path))
    for name in runs.existing_run_files(run_dir):
        if name != left:
            p = run_dir / name
            p.unlink() if p.is_file() else None
    before = (run_dir / left).read_bytes()
    with pytest.raises(runs.RunFolderError, match=f"already holds a run.*{left}.*--overwrite"):
        train(small(tmp_path, lr=1e-3))
    assert (run_dir / left).read_bytes() == before


def test_overwrite_replaces_a_finished_run(tmp_path):
    run_dir = train(small(tmp_path, seed=1))
    old = (run_dir / runs.EVALS).read_text()
    train(small(tmp_path, seed=2, overwrite=True))
    assert (run_dir / runs.EVALS).read_text() != old
    assert run_files.read_config(run_dir)["seed"] == 2
    with pytest.raises(ValueError, match="resume=True and overwrite=True"):
        small(tmp_path, resume=True, overwrite=True)


def test_default_folder_names_differ_in_every_option():
    """The default folder used to omit most options: another --lr landed in the same one."""
    a = TrainConfig()
    assert a.default_run_dir() == Path("runs/Hopper-v5-td3-g0.99-s0")
    names = {a.default_run_dir(), a.replace(lr=1e-3).default_run_dir(),
             a.replace(tweak_lr=1e-5).default_run_dir(), a.replace(seed=1).default_run_dir(),
             a.replace(tweak=True).default_run_dir(), a.replace(batch_size=100).default_run_dir(),
             a.replace(mode="infinite").default_run_dir()}
    assert len(names) == 7
    assert TrainConfig.flat(env="rt/ContinuousPuddle-v0", gamma=0.5, tweak=True
                            ).default_run_dir().name == "ContinuousPuddle-v0-rt-g0.5-s0"
    # options that do not change the numbers do not change the folder
    assert a.replace(progress=False).default_run_dir() == a.default_run_dir()


# ---------------------------------------------------------------- 2. two writers
def test_a_run_holds_a_lock_that_a_second_start_respects(tmp_path):
    cfg, pid = small(tmp_path), os.getpid()
    with runs.RunLock(tmp_path / "r"):
        with pytest.raises(runs.RunFolderError, match=f"in use by another process .pid {pid}"):
            train(cfg)
    assert runs.existing_run_files(tmp_path / "r") == []  # the refused start wrote nothing
    train(cfg)  # released: the run goes ahead


def test_lock_is_held_during_training_and_released_after(tmp_path, monkeypatch):
    from rt.deep import train as train_mod

    seen = []
    real = train_mod._train_step

    def step_and_try_the_lock(trainer, *a):
        real(trainer, *a)
        if trainer.step == 250:
            try:
                runs.RunLock(trainer.run_dir).acquire()
                seen.append("acquired")
            except runs.RunFolderError:
                seen.append("refused")

    monkeypatch.setattr(train_mod, "_train_step", step_and_try_the_lock)
    train(small(tmp_path))
    assert seen == ["refused"]
    runs.RunLock(tmp_path / "r").acquire().release()


def test_temporary_files_are_private_to_a_process(tmp_path):
    """Two writers used to share checkpoint.pt.tmp."""
    code = "from pathlib import Path; from rt.deep import atomic; import sys; " \
           "print(atomic.temporary_path(Path(sys.argv[1])))"
    out = {subprocess.run([sys.executable, "-c", code, str(tmp_path / "checkpoint.pt")],
                          capture_output=True, text=True, check=True).stdout for _ in range(2)}
    assert len(out) == 2


# ---------------------------------------------------------------- 3. corrupted files
@pytest.fixture(scope="module")
def checkpointed(tmp_path_factory) -> Path:
    """A run stopped at step 300 (checkpoints every 100, the previous one kept): a template
    that tests copy before they damage it."""
    d = tmp_path_factory.mktemp("ckpt")
    run_dir = train(TrainConfig.flat(**SMALL, run_dir=str(d / "r")), stop_at=300)
    return run_dir


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_every_single_byte_flip_of_a_checkpoint_is_detected(checkpointed, tmp_path):
    """165 of 200 single-byte flips used to load without error. Now each flip is refused,
    or loads exactly the content written (a flip in zip bytes that hold none: CRC fields,
    padding); and every flip in the bytes of a tensor is refused."""
    import zipfile

    import numpy as np

    data = (checkpointed / runs.CHECKPOINT).read_bytes()
    truth = checkpoints.content_digest(checkpoints.load(checkpointed / runs.CHECKPOINT))
    z = zipfile.ZipFile(checkpointed / runs.CHECKPOINT)
    biggest = max((i for i in z.infolist() if "/data/" in i.filename),
                  key=lambda i: i.file_size)  # a storage of the replay buffer
    head = biggest.header_offset  # the local header: 30 bytes, the name, an extra field
    start = head + 30 + int.from_bytes(data[head + 26:head + 28], "little") \
        + int.from_bytes(data[head + 28:head + 30], "little")
    rng = np.random.default_rng(0)
    positions = [*rng.choice(len(data), size=60, replace=False),
                 *rng.integers(start, start + biggest.file_size, size=20)]
    bad = tmp_path / runs.CHECKPOINT
    refused = 0
    for k, pos in enumerate(positions):
        flipped = bytearray(data)
        flipped[pos] ^= 1 << int(rng.integers(8))
        bad.write_bytes(bytes(flipped))
        try:
            loaded = checkpoints.load(bad)
        except checkpoints.CheckpointError as e:
            assert str(bad) in str(e)
            refused += 1
            continue
        assert k < 60, f"a flip of byte {pos} in a tensor's data loaded"
        assert checkpoints.content_digest(loaded) == truth, f"byte {pos}: other content loaded"
    assert refused >= 40  # most bytes of a checkpoint are tensors' bytes
    bad.write_bytes(data)
    assert checkpoints.load(bad)["step"] == 300


@pytest.mark.parametrize("damage", ["empty", "truncated", "foreign", "torch-pickle"])
def test_damaged_checkpoints_name_the_file_and_the_way_out(checkpointed, tmp_path, damage):
    run_dir = _copy(checkpointed, tmp_path / "r")
    path = run_dir / runs.CHECKPOINT
    data = path.read_bytes()
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "foreign":
        path.write_bytes(b"hello, I am a text file\n" * 10)
    else:  # looks like a plain (pre-checksum) torch zip, but is not one
        path.write_bytes(b"PK\x03\x04" + data[100:300])
    with pytest.raises(checkpoints.CheckpointError) as e:
        train(small(tmp_path, resume=True))
    msg = str(e.value)
    assert str(path) in msg and "\n" not in msg
    assert f"mv {run_dir / runs.PREVIOUS} {path}" in msg  # the way out
    os.replace(run_dir / runs.PREVIOUS, path)  # ... and it works
    assert checkpoints.load(path)["step"] == 200
    train(small(tmp_path, resume=True))
    assert (run_dir / runs.FINAL).exists()


def test_a_damaged_config_json_is_named(checkpointed, tmp_path):
    run_dir = _copy(checkpointed, tmp_path / "r")
    (run_dir / runs.CONFIG).write_text('{"config": {"env": ')
    with pytest.raises(runs.RunFolderError, match=f"{run_dir / runs.CONFIG} is damaged"):
        train(small(tmp_path, resume=True))


def test_a_torch_file_without_the_digest_is_refused(tmp_path):
    path = tmp_path / "plain.pt"
    torch.save({"step": 3, "w": torch.ones(2)}, path)  # not written by rt.deep.checkpoints
    with pytest.raises(checkpoints.CheckpointError,
                       match=f"{path} holds no {checkpoints.DIGEST}") as e:
        checkpoints.load(path)
    assert f"rt deep migrate {tmp_path}" in str(e.value)  # the way for an old run folder


def test_files_of_the_first_format_still_load_checked(tmp_path):
    """A committed ``best_actor.pt`` (MAGIC header + sha256 of the file) loads, and a flip in
    it is refused."""
    old = next(Path(__file__).parent.parent.glob("studies/results/testbed/*/best_actor.pt"))
    data = old.read_bytes()
    assert data.startswith(checkpoints.MAGIC)
    state = checkpoints.load(old)
    assert set(state) >= {"actor", "tweaker", "step", "return_mean"}
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 4
    (tmp_path / runs.BEST).write_bytes(bytes(flipped))
    with pytest.raises(checkpoints.CheckpointError, match="is damaged"):
        checkpoints.load(tmp_path / runs.BEST)


def test_standard_torch_load_opens_what_runs_write(checkpointed):
    """``torch.load(weights_only=True)`` opens best_actor.pt and checkpoint.pt; the actor's
    weights load into a fresh actor without rt's loader."""
    from rt.deep.nets import Actor

    raw = torch.load(checkpointed / runs.BEST, weights_only=True)
    assert raw.pop(checkpoints.DIGEST) == checkpoints.content_digest(raw)
    obs_dim = raw[checkpoints.ENV]["obs_shape"][0]
    act_dim = raw[checkpoints.ENV]["action_shape"][0]
    actor = Actor(obs_dim, act_dim, tuple(SMALL.get("hidden", (256, 256))))
    actor.load_state_dict(raw["actor"])  # strict: every weight is there
    ours = checkpoints.load(checkpointed / runs.BEST)
    assert all(torch.equal(ours["actor"][k], v) for k, v in raw["actor"].items())
    ckpt = torch.load(checkpointed / runs.CHECKPOINT, weights_only=True)
    assert ckpt["step"] == 300 and checkpoints.DIGEST in ckpt


def test_a_full_disk_names_the_file_and_leaves_no_temporary_file(tmp_path):
    """A full disk used to give 'basic_ios::clear: iostream error' and leave the .tmp."""
    script = textwrap.dedent(f"""
        import resource, torch
        from pathlib import Path
        from rt.deep import checkpoints, runs
        p = Path({str(tmp_path / runs.CHECKPOINT)!r})
        checkpoints.save_atomic({{"w": torch.zeros(10)}}, p)
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))  # as ulimit -f
        try:
            checkpoints.save_atomic({{"w": torch.zeros(1_000_000)}}, p, keep_previous=True)
        except OSError as e:
            print("OSError:", e)
        print(sorted(x.name for x in p.parent.iterdir()))
        print(checkpoints.load(p)["w"].shape)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    assert f"could not write {tmp_path / runs.CHECKPOINT} (4.0 MB): file size limit" in out
    assert f"{sorted([runs.CHECKPOINT, runs.PREVIOUS])}" in out  # no temporary file left behind
    assert "torch.Size([10])" in out  # the old checkpoint is intact


# ---------------------------------------------------------------- 4. signals
def test_sigterm_exits_0_and_prints_a_resume_command_that_works(tmp_path):
    """SIGTERM used to checkpoint, then crash on the missing final.json with exit 1."""
    run_dir = tmp_path / "r"
    argv = [sys.executable, "-m", "rt.cli", "deep", "train", "--env", "rt/ContinuousPuddle-v0",
            "--gamma", "0.9", "--total-steps", "200000", "--start-steps", "100",
            "--hidden", "8", "--batch-size", "8", "--eval-every", "100000",
            "--final-episodes", "1", "--no-progress", "--run-dir", str(run_dir)]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    import time

    deadline = time.time() + 120
    while not (run_dir / runs.CONFIG).exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(2.0)  # let it train a little
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    step = checkpoints.load(run_dir / runs.CHECKPOINT)["step"]
    assert 0 < step < 200_000
    resume = next(line.strip() for line in err.splitlines() if line.strip().startswith("rt deep"))
    assert resume.endswith("--resume") and f"--run-dir {run_dir}" in resume
    # the printed command rebuilds the same config (it is what a user would paste)
    import shlex

    from rt.cli import _subparser_for, build_parser
    from rt.config import add_dataclass_args, from_namespace

    words = shlex.split(resume)[1:]
    parser = build_parser()
    add_dataclass_args(_subparser_for(parser, words), TrainConfig)
    cfg = from_namespace(TrainConfig, parser.parse_args(words))
    run_files.check_resumable(run_dir, cfg, ignore=("run_dir", "resume", "overwrite", "progress"))


# ---------------------------------------------------------------- 5. options
@pytest.mark.parametrize("args, match", [
    (["--tau", "nan"], "tau=nan"),
    (["--expl-noise", "nan"], "expl_noise=nan"),
    (["--tau", "2"], "tau=2"),
    (["--policy-noise", "-1"], "policy_noise=-1"),
    (["--hidden", "0"], "hidden"),
    (["--hidden", "-5"], "hidden"),
    (["--seed", "-1"], "seed=-1"),
    (["--gamma", "nan"], "gamma=nan"),
    (["--lr", "inf"], "lr=inf"),
    (["--tweak-lr", "0"], "tweak_lr=0"),
    (["--tweak-every", "0"], "tweak_every=0"),
    (["--batch-size", "0"], "batch_size=0"),
    (["--env", "NoSuchEnv-v0"], "env='NoSuchEnv-v0' is not a registered"),
    # huge integers used to overflow or run out of memory deep inside torch / numpy
    (["--seed", str(2**64)], "seed=18446744073709551616, expected <="),
    (["--threads", str(2**40)], "threads="),
    (["--hidden", str(2**62)], "hidden"),
    (["--tweak-hidden", str(2**62)], "tweak_hidden="),
    (["--batch-size", str(2**62)], "batch_size="),
    (["--tweak-segments", str(2**62)], "tweak_segments="),
    (["--tweak-pairs", str(2**62)], "tweak_pairs="),
    (["--eval-episodes", str(2**62)], "eval_episodes="),
])
def test_options_that_cannot_work_are_refused_naming_the_option(tmp_path, args, match):
    run_dir = tmp_path / "r"
    with pytest.raises(ValueError, match=match):
        cli_main(["deep", "train", *args, "--run-dir", str(run_dir), "--total-steps", "10",
                  "--no-progress"])
    assert not run_dir.exists()  # nothing written, not even an empty folder


def test_a_discrete_action_env_is_refused_naming_the_space(tmp_path):
    with pytest.raises(ValueError, match=r"action space Discrete\(2\)"):
        train(TrainConfig.flat(env="CartPole-v1", run_dir=str(tmp_path / "r"), progress=False))
    assert not (tmp_path / "r").exists()


def test_abbreviated_options_are_not_accepted(capsys):
    with pytest.raises(SystemExit):
        cli_main(["deep", "train", "--see", "5"])  # --seed? --seed is not --see
    assert "unrecognized arguments: --see" in capsys.readouterr().err


# ---------------------------------------------------------------- 8. command line
def test_errors_are_one_line_with_exit_2(tmp_path, capsys):
    rc = console_main(["deep", "train", "--tau", "nan", "--run-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("rt: error: tau=nan") and err.count("\n") == 1
    assert "Traceback" not in err


def test_a_closed_pipe_is_quiet():
    """``rt ... | head`` used to raise BrokenPipeError."""
    cmd = f"{sys.executable} -m rt.cli tabular critical --world puddle | head -c 1"
    r = subprocess.run(["bash", "-c", "set -o pipefail; " + cmd], cwd=ROOT, capture_output=True,
                       text=True)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr
    assert len(r.stdout) == 1


def test_resume_of_a_finished_run_does_not_evaluate_again(tmp_path, monkeypatch, capsys):
    from rt.deep import train as train_mod

    run_dir = train(small(tmp_path))
    final = (run_dir / runs.FINAL).read_bytes()

    def fail(*a, **k):
        raise AssertionError("final evaluation ran again")

    monkeypatch.setattr(train_mod, "final_evaluation", fail)
    assert cli_main(["deep", "train", *small(tmp_path).command(run_dir).split()[3:],
                     "--resume"]) == 0
    assert (run_dir / runs.FINAL).read_bytes() == final
    assert "already finished" in capsys.readouterr().err


def test_config_json_round_trips_and_a_flat_config_names_the_migration(tmp_path):
    cfg = small(tmp_path, td3_precision="bf16", tweak_compile=False)
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    run_files.write_config(run_dir, cfg)
    saved = run_files.read_config(run_dir)
    assert TrainConfig.from_saved(saved) == cfg
    # the flat layout of earlier versions is rewritten by rt deep migrate (tests/test_migrate.py)
    from rt.config import flatten

    with pytest.raises(ValueError, match=r"no 'td3' section.*`rt deep migrate RUN`"):
        TrainConfig.from_saved(flatten(cfg))


def test_sigterm_during_the_final_evaluation_checkpoints_and_resumes(tmp_path, monkeypatch,
                                                                     capsys):
    """A SIGTERM in the final evaluation used to kill the process (exit 143, no message)."""
    from rt.deep import train as train_mod

    full = train(small(tmp_path, "full"))
    real = train_mod.final_evaluation

    def sigterm_then_evaluate(trainer, stop=None):
        os.kill(os.getpid(), signal.SIGTERM)
        return real(trainer, stop)

    monkeypatch.setattr(train_mod, "final_evaluation", sigterm_then_evaluate)
    run_dir = train(small(tmp_path, "term"))
    assert not (run_dir / runs.FINAL).exists()
    assert checkpoints.load(run_dir / runs.CHECKPOINT)["step"] == SMALL["total_steps"]
    assert "continue with:" in capsys.readouterr().err
    monkeypatch.setattr(train_mod, "final_evaluation", real)
    train(small(tmp_path, "term", resume=True))
    assert (run_dir / runs.FINAL).read_text() == (full / runs.FINAL).read_text()
    assert (run_dir / runs.EVALS).read_text() == (full / runs.EVALS).read_text()


def test_a_kill_between_link_and_rename_leaves_no_temporary_file(tmp_path):
    """Both names on one file (a kill after the hard link): the next save used to leave
    .checkpoint.prev.pt.<pid>.tmp behind."""
    path, prev = tmp_path / runs.CHECKPOINT, tmp_path / runs.PREVIOUS
    checkpoints.save_atomic({"step": 1}, path)
    os.link(path, prev)  # the state a kill between os.link and the write leaves
    checkpoints.save_atomic({"step": 2}, path, keep_previous=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([runs.CHECKPOINT, runs.PREVIOUS])
    assert checkpoints.load(path)["step"] == 2 and checkpoints.load(prev)["step"] == 1


def test_a_damaged_evals_csv_is_named(tmp_path):
    run_files.write_evals(tmp_path, [{"step": 1.0, "return_mean": 2.0}])
    (tmp_path / runs.EVALS).write_text("step,return_mean\r\n1.0,2.x\r\n")
    with pytest.raises(runs.RunFolderError, match="evals.csv is damaged: line 2, column "
                                                  "'return_mean' holds '2.x'"):
        run_files.read_evals(tmp_path)


def test_os_errors_are_one_line_without_errno(tmp_path, monkeypatch, capsys):
    def full_disk(*a, **k):
        raise OSError(28, f"could not write {tmp_path}/x (1.0 MB): no space left on the device")

    monkeypatch.setattr(atomic, "write_bytes_atomic", full_disk)
    rc = console_main(["deep", "train", *small(tmp_path).command().split()[3:],
                       "--run-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 1 and err == (f"rt: error: could not write {tmp_path}/x (1.0 MB): no space "
                               "left on the device\n")


def test_resume_without_a_checkpoint_names_the_way_out(tmp_path):
    run_dir = tmp_path / "r"
    train(small(tmp_path), stop_at=50)  # before the first checkpoint
    with pytest.raises(checkpoints.CheckpointError, match="start it afresh with --overwrite"):
        train(small(tmp_path, resume=True))
    assert not (run_dir / runs.CHECKPOINT).exists()


def test_evals_csv_writes_counts_as_integers(tmp_path):
    """``evals.csv`` stored env steps as floats (``10000.0``); counts are integers now, and
    a file written before reads back the same."""
    rows = [{"step": 10000.0, "return_mean": 2.5, "episodes": 7.0, "q1": 1.0},
            {"step": 20000, "return_mean": 3.0, "episodes": 9, "q1": float("nan")}]
    run_files.write_evals(tmp_path, rows)
    text = (tmp_path / runs.EVALS).read_text()
    assert text == "step,return_mean,episodes,q1\n10000,2.5,7,1.0\n20000,3.0,9,\n"
    old = tmp_path / "old"
    old.mkdir()
    (old / runs.EVALS).write_text("step,return_mean,episodes\r\n10000.0,2.5,7.0\r\n")
    assert run_files.read_evals(old)[0]["step"] == \
        run_files.read_evals(tmp_path)[0]["step"] == 10000.0


def test_a_released_lock_leaves_no_file_and_still_excludes_while_held(tmp_path):
    """The ``.lock`` file stayed in every run folder after the run; a lock released now
    deletes it, and a lock taken on a file that a releasing holder unlinked meanwhile is
    taken again on the new file (so two holders never hold two different files)."""
    lock = runs.RunLock(tmp_path).acquire()
    assert (tmp_path / runs.LOCK).exists()
    with pytest.raises(runs.RunFolderError, match="in use by another process"):
        runs.RunLock(tmp_path).acquire()
    lock.release()
    assert not (tmp_path / runs.LOCK).exists()
    with runs.RunLock(tmp_path):
        assert (tmp_path / runs.LOCK).read_text().strip() == str(os.getpid())
    assert not (tmp_path / runs.LOCK).exists()
