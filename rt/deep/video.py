"""Videos for ``rt deep eval --video``: :class:`RecordEpisodes`, and MuJoCo's headless OpenGL
backend, found by trying.

:class:`RecordEpisodes` streams every frame of every episode into ffmpeg (``imageio-ffmpeg``,
the ``video`` extra, which ships its own ffmpeg binary): one H.264 ``.mp4`` per episode, the
reset frame and one frame per step, none held in memory. Not gymnasium's ``RecordVideo``:
that one writes through moviepy, whose 2.x ``ImageSequenceClip`` drops an episode's last frame
whenever ``n / fps`` is inexact in floating point (101 frames at 10 or at gymnasium's default
30 fps come out as 100), pins ``pillow < 12``, and holds an episode's frames in memory until
it ends (a 1000-step Hopper episode at 480 x 480: 690 MB).

MuJoCo draws through an OpenGL context of the backend named by ``MUJOCO_GL``: ``glfw`` (the
default: a window, so a display), ``egl`` (headless: a GPU driver's EGL, or Mesa's
``libegl1`` + ``libegl-mesa0``, which renders in software without one) or ``osmesa`` (Mesa's
software renderer, ``libosmesa6``). On a machine without a display the default cannot work,
and which headless backend does depends on the machine's libraries.

:func:`choose_mujoco_gl` leaves a ``MUJOCO_GL`` the user set alone, and does nothing where a
display is present or off Linux (macOS and Windows have their own default contexts). Else
it renders a tiny model in a child process with each of :data:`HEADLESS` in turn and sets
``MUJOCO_GL`` to the first that renders: nothing is assumed, and a backend that crashes
takes only the child down. It must run before mujoco's OpenGL context is first made (and,
to be safe, before ``mujoco`` is imported, which reads ``MUJOCO_GL``): ``rt deep eval``
calls it before it loads the run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["HEADLESS", "FIX", "GLChoice", "RecordEpisodes", "choose_mujoco_gl", "needs_opengl",
           "probe", "writer_missing"]

#: The headless backends, in the order tried (EGL first: GPU-accelerated where a driver has it).
HEADLESS: tuple[str, ...] = ("egl", "osmesa")
#: What provides each backend (Debian / Ubuntu packages).
FIX: dict[str, str] = {
    "egl": "apt-get install libegl1 libegl-mesa0 (or a GPU driver's EGL)",
    "osmesa": "apt-get install libosmesa6",
}
#: Seconds a probe may take (a child that imports mujoco and renders 16 x 16 pixels, ~2 s).
PROBE_SECONDS = 60

_PROBE = """
import mujoco
m = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><light pos="0 0 3"/><geom type="sphere" size="0.5"/></worldbody>'
    '</mujoco>')
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, 16, 16)
r.update_scene(d)
img = r.render()
r.close()
assert img.shape == (16, 16, 3), img.shape
"""

#: backend -> None (it rendered) or why not; each backend is probed once per process.
_PROBED: dict[str, str | None] = {}


@dataclass(frozen=True)
class GLChoice:
    """What :func:`choose_mujoco_gl` found.

    ``backend``: ``MUJOCO_GL`` after the call (``None``: unset). ``how``: ``"user"`` (it was
    set already), ``"display"`` (a display is present: glfw's default), ``"platform"`` (not
    Linux), ``"probed"`` (set here to the first headless backend that rendered) or
    ``"none"`` (no headless backend rendered; left unset). ``errors``: backend -> why its
    probe failed.
    """

    backend: str | None
    how: str
    errors: dict[str, str] = field(default_factory=dict)

    def reason(self) -> str:
        """One line: why nothing renders and what would fix it (``how == "none"``)."""
        tried = "; ".join(f"{b}: {e}" for b, e in self.errors.items())
        fixes = " or ".join(f"{FIX[b]} ({b})" for b in self.errors if b in FIX)
        return (f"no headless OpenGL backend renders MuJoCo here (tried {tried}); fix: "
                f"{fixes}, or set MUJOCO_GL")


def probe(backend: str, timeout: float = PROBE_SECONDS) -> str | None:
    """``None`` if MuJoCo renders with ``MUJOCO_GL=backend`` (in a child process), else the
    reason (the child's last error line). Cached per backend for this process."""
    if backend in _PROBED:
        return _PROBED[backend]
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("PYOPENGL_PLATFORM", None)  # mujoco.egl / osmesa set the one they need
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                              text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        why: str | None = f"no frame within {timeout:g} s"
    else:
        if done.returncode == 0:
            why = None
        else:
            lines = [ln.strip() for ln in done.stderr.strip().splitlines() if ln.strip()]
            why = (lines[-1][:200] if lines else f"exit status {done.returncode}")
    _PROBED[backend] = why
    return why


def has_display(environ: Mapping[str, str] | None = None) -> bool:
    """Whether an X11 or Wayland display is named (``DISPLAY`` / ``WAYLAND_DISPLAY``)."""
    environ = os.environ if environ is None else environ
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def choose_mujoco_gl() -> GLChoice:
    """Set ``MUJOCO_GL`` to a headless backend that renders, where it is unset, on Linux,
    without a display (module docstring); return what was found."""
    if os.environ.get("MUJOCO_GL"):
        return GLChoice(os.environ["MUJOCO_GL"], "user")
    if not sys.platform.startswith("linux"):
        return GLChoice(None, "platform")
    if has_display():
        return GLChoice(None, "display")
    errors: dict[str, str] = {}
    for backend in HEADLESS:
        why = probe(backend)
        if why is None:
            os.environ["MUJOCO_GL"] = backend
            return GLChoice(backend, "probed", errors)
        errors[backend] = why
    return GLChoice(None, "none", errors)


def needs_opengl(env_id: str) -> bool:
    """Whether recording ``env_id`` may need OpenGL: every env but this package's own (the
    continuous puddles draw their frames with numpy)."""
    import rt.deep.envs  # noqa: F401 - registers the testbed

    try:
        entry = gym.spec(env_id).entry_point
    except gym.error.Error:
        return False  # unknown: the caller's own check names it
    return not (isinstance(entry, str) and entry.startswith("rt."))


def writer_missing() -> str | None:
    """``None`` if videos can be written (``imageio-ffmpeg`` and its ffmpeg binary), else
    what to install."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as e:
        return (f"videos are written with imageio-ffmpeg ({type(e).__name__}: {e}): "
                "pip install -e '.[video]'")
    return None


class RecordEpisodes(gym.Wrapper):
    """Write each episode of ``env`` (made with ``render_mode="rgb_array"``) to
    ``folder/{prefix}-episode-{i}.mp4``: the frame after each reset and after each step.

    Frames stream into one ffmpeg process per episode (H.264, yuv420p, at ``fps``, default
    the env's ``metadata["render_fps"]``, else 30): the file holds exactly one video frame per
    rendered frame. An episode ends at the next ``reset`` or at ``close``. ``paths`` and
    ``frames`` list the files written and their numbers of frames.
    """

    def __init__(self, env: gym.Env, folder: str | Path, prefix: str = "rl-video",
                 fps: float | None = None):
        super().__init__(env)
        if env.render_mode != "rgb_array":
            raise ValueError(f"RecordEpisodes needs render_mode='rgb_array', the env has "
                             f"{env.render_mode!r}")
        import imageio_ffmpeg

        self._ffmpeg = imageio_ffmpeg
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.fps = float(fps if fps is not None else env.metadata.get("render_fps") or 30)
        self.paths: list[Path] = []
        self.frames: list[int] = []
        self._writer: Any = None
        self._size: tuple[int, int] | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._finish()
        self.paths.append(self.folder / f"{self.prefix}-episode-{len(self.paths)}.mp4")
        self.frames.append(0)
        self._capture()
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        if self.paths:
            self._capture()
        return out

    def _capture(self) -> None:
        frame = self.env.render()
        if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] < 3:
            raise RuntimeError(f"render() gave {type(frame).__name__} "
                               f"{getattr(frame, 'shape', '')}, expected an (H, W, 3) array")
        h, w = frame.shape[:2]
        if self._writer is None:
            self._size = (w, h)
            # yuv420p needs even sides: an odd side gets one more row / column (a copy of
            # the last), never a rescaled picture (macro_block_size=1: no scaling)
            self._writer = self._ffmpeg.write_frames(
                str(self.paths[-1]), (w + w % 2, h + h % 2), fps=self.fps, codec="libx264",
                pix_fmt_in="rgb24", pix_fmt_out="yuv420p", macro_block_size=1,
                ffmpeg_log_level="error")
            self._writer.send(None)  # start ffmpeg
        elif (w, h) != self._size:
            raise RuntimeError(f"frame size changed within an episode: {(w, h)} after "
                               f"{self._size}")
        frame = np.asarray(frame[..., :3], dtype=np.uint8)
        if h % 2 or w % 2:
            frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        self._writer.send(np.ascontiguousarray(frame))
        self.frames[-1] += 1

    def _finish(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()  # flushes and waits for ffmpeg

    def close(self):
        try:
            self._finish()
        finally:
            super().close()
