"""``rt deep eval --video``: the testbed's own frames, MuJoCo's headless backend found by
trying (``rt.deep.video``), and videos that decode to the frames the episodes showed.

Each video is read back with ``imageio_ffmpeg``: its size and its number of frames (the reset
frame and one per step) are checked against the episode.
"""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

from rt.cli import console_main
from rt.deep import video
from rt.deep.config import TrainConfig
from rt.deep.envs import PUDDLE_IDS, PUDDLE_TRAP_ID, ContinuousPuddleEnv
from rt.deep.train import train
from tests.conftest import TINY

pytestmark = pytest.mark.deep
torch.set_num_threads(1)

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="the video extra is not installed")

#: A run that only has to exist: no r~, one evaluation, one final episode.
#: :data:`tests.conftest.TINY` without r~, 200 steps, one evaluation, one final episode.
RUN = {**{k: v for k, v in TINY.items() if k != "env" and not k.startswith("tweak")},
       "tweak": False, "total_steps": 200, "start_steps": 100, "eval_episodes": 1,
       "final_episodes": 1, "checkpoint_every": 200}


def decode(path) -> tuple[tuple[int, int], list[np.ndarray]]:
    """(width, height) and the RGB frames of a video file."""
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    return (w, h), frames


def stats_line(out: str) -> list[float]:
    """The numbers under ``rt deep eval``'s header (mean std min max length [distance])."""
    lines = out.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.split()[:1] == ["mean"])
    return [float(v) for v in lines[i + 1].split()]


# ------------------------------------------------------------------------ the testbed frame
@pytest.mark.parametrize("env_id", PUDDLE_IDS)
def test_the_testbed_renders_an_rgb_frame_of_its_state(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["render_fps"] > 0
    env.reset(seed=0)
    n = ContinuousPuddleEnv.RENDER_PX
    first = env.render()
    assert first.shape == (n, n, 3) and first.dtype == np.uint8
    u = env.unwrapped
    cell = (n - 16) / u.size

    def px(x, y):
        return first[int(round(n - 8 - y * cell)), int(round(8 + x * cell))]

    assert tuple(px(3.0, 3.0)) == (110, 160, 225)  # the puddle
    assert tuple(px(6.5, 6.5)) == (246, 246, 240)  # an ordinary cell
    assert tuple(first[n // 2, n - 3]) == (40, 170, 70)  # the goal wall
    assert tuple(px(0.5, 0.5)) == (20, 20, 20)  # the agent at the start
    if env_id == PUDDLE_TRAP_ID:
        assert tuple(px(0.25, 4.0)) == (205, 60, 60)
    env.step(np.array([1.0, 0.0], np.float32))  # to (1.5, 0.5): the agent moved, a trail
    second = env.render()
    assert tuple(second[int(round(n - 8 - 0.5 * cell)), int(round(8 + 1.5 * cell))]) == \
        (20, 20, 20)
    assert not np.array_equal(first, second)
    assert gym.make(env_id).unwrapped.render_mode is None
    with pytest.raises(ValueError, match="render_mode"):
        ContinuousPuddleEnv(render_mode="human")


# ------------------------------------------------------------------- choosing MUJOCO_GL
def test_mujoco_gl_is_left_alone_where_the_user_set_it_or_a_display_exists(monkeypatch):
    def no_probe(backend, timeout=0):
        raise AssertionError("probed")

    monkeypatch.setattr(video, "probe", no_probe)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setenv("DISPLAY", "")
    assert video.choose_mujoco_gl() == video.GLChoice("osmesa", "user")
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setenv("DISPLAY", ":0")
    assert video.choose_mujoco_gl() == video.GLChoice(None, "display")
    assert "MUJOCO_GL" not in os.environ


def test_mujoco_gl_is_the_first_headless_backend_that_renders(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setenv("MUJOCO_GL", "")  # recorded, so that undo removes what is set here
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    works = {"egl": "EGL_NOT_INITIALIZED", "osmesa": None}
    monkeypatch.setattr(video, "probe", lambda b, timeout=0: works[b])
    got = video.choose_mujoco_gl()
    assert got == video.GLChoice("osmesa", "probed", {"egl": "EGL_NOT_INITIALIZED"})
    assert os.environ["MUJOCO_GL"] == "osmesa"
    del os.environ["MUJOCO_GL"]
    works["osmesa"] = "OSMesaCreateContextExt not found"
    got = video.choose_mujoco_gl()
    assert got.backend is None and got.how == "none" and "MUJOCO_GL" not in os.environ
    assert "libosmesa6" in got.reason() and "libegl1" in got.reason()
    assert video.needs_opengl("Hopper-v5") and not video.needs_opengl(PUDDLE_IDS[0])


# ---------------------------------------------------------------- rt deep eval --video
def test_rt_deep_eval_video_of_the_testbed(tmp_path, capsys):
    run_dir = train(TrainConfig.flat(**RUN, env=PUDDLE_IDS[0], seed=0,
                                     run_dir=str(tmp_path / "run")))
    out_dir = tmp_path / "videos"
    assert console_main(["deep", "eval", "--run", str(run_dir), "--episodes", "2",
                         "--video", str(out_dir)]) == 0
    length = stats_line(capsys.readouterr().out)[4]
    files = sorted(out_dir.glob("*.mp4"))
    assert [f.name for f in files] == [f"run-best-episode-{i}.mp4" for i in (0, 1)]
    env = gym.make(PUDDLE_IDS[0], render_mode="rgb_array")
    env.reset(seed=0)
    start = env.render().astype(float)
    n = ContinuousPuddleEnv.RENDER_PX
    for f in files:  # the env is deterministic: both episodes are the same
        assert f.stat().st_size > 0
        size, frames = decode(f)
        assert size == (n, n) and len(frames) == length + 1
        assert np.abs(frames[0] - start).mean() < 8  # the reset frame, up to compression


@pytest.mark.slow
def test_rt_deep_eval_video_of_hopper(tmp_path):
    """In a child process with MUJOCO_GL and the display unset, as on a headless server:
    ``rt deep eval`` must choose the backend itself, before mujoco is imported. (15-40 s on
    a 2-core machine: Mesa renders each 480 x 480 frame in software, ~0.15 s.)"""
    errors: dict[str, str] = {}
    for backend in video.HEADLESS:  # what choose_mujoco_gl will try, in the same order
        why = video.probe(backend)
        if why is None:
            break
        errors[backend] = why
    else:
        pytest.skip(video.GLChoice(None, "none", errors).reason())
    run_dir = train(TrainConfig.flat(**RUN, env="Hopper-v5", seed=0,
                                     run_dir=str(tmp_path / "hop")))
    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")}
    out_dir = tmp_path / "videos"
    done = subprocess.run([sys.executable, "-m", "rt.cli", "deep", "eval", "--run",
                           str(run_dir), "--episodes", "1", "--video", str(out_dir)],
                          env=env, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    length = stats_line(done.stdout)[4]
    (f,) = out_dir.glob("*.mp4")
    assert f.name == "hop-best-episode-0.mp4" and f.stat().st_size > 0
    size, frames = decode(f)
    assert size == (480, 480) and len(frames) == length + 1  # gymnasium's default camera
    assert np.ptp(frames[0]) > 50  # a picture, not a blank frame
