"""``rt deep sweep --engine ray`` on a local Ray instance: the same results as the local
engine, and a run whose Ray worker is killed is retried and resumes from its checkpoint."""

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from rt.deep import run_files, runs
from rt.deep.commands import sweep
from rt.deep.envs import PUDDLE_ID

ray = pytest.importorskip("ray")

TRAIN_ARGS = (f"--env {PUDDLE_ID} --total-steps 400 --start-steps 100 --hidden 16 16 "
              "--batch-size 32 --eval-every 100 --eval-episodes 2 --final-episodes 2 "
              "--tweak-every 4 --tweak-segments 8 --tweak-max-len 10 --tweak-pairs 64 "
              "--tweak-hidden 16 --tweak-warmup 150 --checkpoint-every 200")
NAMES = ("td3-g0.9-s3", "rt-g0.9-s3")


@pytest.fixture(scope="module")
def ray_instance():
    # ray.init installs its own SIGTERM / SIGINT handlers in this (the pytest) process and
    # ray.shutdown leaves them: restore ours, so that later tests see the process as it was
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def config(out, **kw):
    return sweep.Config(**{**dict(grid=("gamma=0.9", "method=td3,rt"), seeds=("3",), jobs=2,
                                  out=str(out), train_args=TRAIN_ARGS), **kw})


def _kill_worker_of(run_dir: Path, killed: list[int]) -> None:
    """Once the run wrote its first checkpoint (step 200 of 400), SIGKILL its Ray worker
    (the parent of its trainer), as a preempted node would die."""
    deadline = time.time() + 600  # Ray runs its workers niced: slow on a loaded machine
    while time.time() < deadline and not (run_dir / runs.CHECKPOINT).exists():
        time.sleep(0.02)
    if not (run_dir / runs.CHECKPOINT).exists():
        return  # the test then fails on ``killed``, saying the worker was not killed
    trainer = int((run_dir / runs.LOCK).read_text())
    worker = int(Path(f"/proc/{trainer}/stat").read_text().rsplit(")", 1)[1].split()[1])
    os.kill(worker, signal.SIGKILL)
    killed.append(worker)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the worker in /proc")
def test_ray_engine_equals_local_engine_and_resumes_a_preempted_run(ray_instance, tmp_path,
                                                                    capsys):
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert sweep.run(config(local)) == 0
    killed: list[int] = []
    killer = threading.Thread(target=_kill_worker_of, args=(remote / NAMES[1], killed))
    killer.start()
    assert sweep.run(config(remote, engine="ray", max_retries=2)) == 0
    killer.join()
    assert killed, "the worker was not killed"
    text = capsys.readouterr().out
    assert "FAILED" not in text and "on Ray (a local instance)" in text
    for name in NAMES:
        for f in (runs.EVALS, runs.FINAL):
            assert (remote / name / f).read_text() == (local / name / f).read_text(), (name, f)
    starts = [ln for ln in (remote / "logs" / f"{NAMES[1]}.log").read_text().splitlines()
              if ln.startswith("# ")]
    assert len(starts) == 2 and starts[1].endswith("--resume")  # retried, resumed
    # the same study.json (bar the command), run folders relative to the study's
    ray_study, local_study = (run_files.read_json(d / "study.json") for d in (remote, local))
    assert ray_study["runs"] == local_study["runs"] and ray_study["runs"][1]["run_dir"] == NAMES[1]
    assert "--engine=ray" in ray_study["command"]
    # run again: everything is done, nothing is submitted
    assert sweep.run(config(remote, engine="ray")) == 0
    assert "2 done, 0 to resume, 0 new" in capsys.readouterr().out
