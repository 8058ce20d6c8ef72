"""Fault injection for ``rt deep train``: nothing lost and nothing silently wrong.

Every fault is injected into a real ``rt deep train`` process (``python -m rt.cli deep
train``, a tiny continuous-puddle run of 600 steps, checkpoint every 50 steps) or into a real
file it wrote, and must be *handled*: the documented recovery gives results identical to an
uninterrupted run, or the damage is detected and named, or the bad input is refused.

Sections (counts are options; ``--seed`` fixes every draw):

``reference``
    One uninterrupted run; its ``evals.csv``, ``final.json`` (bytes), final
    ``checkpoint.pt`` (the whole training state) and ``best_actor.pt`` are the truth.
``kills`` (``--kills``)
    Each trial starts the run in a fresh folder and SIGKILLs it 1 to ``--max-kills``
    (default 3) times; after each kill
    the documented recovery (below) is started, and it may itself be killed. A kill lands
    after a random delay, after a random env step, in the final evaluation, or *inside an
    atomic write* of a run file: with half of the temporary file written, with the
    temporary file complete (after fsync) before its rename, or right after the rename.
    The child runs through a small wrapper (:data:`WRAPPER`) that pauses at the chosen
    point; the script then checks that the temporary file ``.<name>.<pid>.tmp`` exists and
    kills the child from outside. Handled: the run finishes with ``evals.csv`` and
    ``final.json`` byte-identical to the reference, equal final state and best actor, and
    no temporary file left.
``sigterms`` (``--sigterms``)
    As ``kills`` with SIGTERM (after an env step, inside a write of the training loop, or
    in the final evaluation): the child must exit 0 and print a ``--resume`` command, and
    that command (run as printed) must finish identically.
``flips`` (``--flips``)
    Single-bit flips at random offsets (a tenth of them in the 40-byte header) of the
    reference's ``checkpoint.pt`` and ``best_actor.pt``; each must make
    :func:`rt.deep.runs.load` raise :class:`rt.deep.runs.CheckpointError` naming the file.
    Once end to end: ``--resume`` on a flipped checkpoint of an unfinished run must exit 2
    with one ``rt: error:`` line naming the way out (``mv checkpoint.prev.pt
    checkpoint.pt``), and following it must finish identically.
``truncations`` (``--truncations``)
    ``.pt`` files cut to 0, 1, the header's edges, ``len - 1`` and random lengths; each
    must raise ``CheckpointError``.
``disk`` (``--disk``)
    ``bash -c "ulimit -f K; exec python -m rt.cli deep train ..."`` with K below the first
    checkpoint's size or between the sizes of a later one (the checkpoint grows with the
    replay buffer): exit 1, one line ``rt: error: could not write ...`` (no traceback), no
    temporary file, the previous checkpoint loadable; then the recovery without the limit
    finishes identically.
``fuzz`` (``--fuzz``)
    Option values that break a documented constraint (NaN, inf, negative, zero, huge,
    wrong type, unknown env or choice, bool given a value, empty list) appended to the tiny
    run's command line; each must exit 2 with the error naming the option and create no
    run folder. They run through ``rt.cli.console_main`` (what the ``rt`` program runs) in
    one worker process under a 4 GB address-space limit, one case at a time.
``mdps`` (``--mdps``)
    Malformed tabular MDPs (a valid random MDP with one defect: bad shapes, NaN / inf,
    negative probabilities, rows not summing to 1, complex or non-numeric entries, empty
    arrays, bad horizon / mu / terminal / atol / n_actions) given to
    :meth:`rt.tabular.mdp.MDP.create` in this process; each must raise ``ValueError``.
``text`` (``--text-flips``, informational: never counted as unhandled)
    Bit flips in the plain-text files (``config.json``, ``evals.csv``, ``final.json``),
    which carry no checksum: what a reader of the folder then sees.

Recovery after a kill (what ``docs/reliability.md`` tells the user): run the same command
with ``--resume``; if it answers ``no checkpoint.pt`` (killed before the first
checkpoint: nothing worth keeping) run it with ``--overwrite``; if the folder is not a run
folder yet (killed before ``config.json`` was written) run it as it was.

Usage::

    python benchmarks/faults.py                      # default budget, a few minutes
    python benchmarks/faults.py --kills 20 --sigterms 6 --flips 200 --truncations 50 \\
        --disk 6 --fuzz 200 --mdps 2000 --text-flips 30 --seed 0 --out /tmp/rt-faults
    python benchmarks/faults.py --report /tmp/rt-faults/summary.json   # its tables again

Prints a summary table (also ``summary.md`` and, with every trial and its commands,
``summary.json`` in ``--out``) and exits 1 if any fault was not handled.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import shlex  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

#: The tiny run (``tests/test_train.py``'s ``TINY`` with a checkpoint every 50 steps).
TINY: dict[str, Any] = dict(
    env="rt/ContinuousPuddle-v0", gamma=0.9, total_steps=600, start_steps=150,
    hidden=(16, 16), batch_size=32, eval_every=200, eval_episodes=2, final_episodes=2,
    tweak=True, tweak_every=4, tweak_segments=8, tweak_max_len=10, tweak_pairs=64,
    tweak_hidden=(16,), tweak_warmup=300, checkpoint_every=50, progress=False)

#: Files of a run that the kills target inside their atomic write, with weights.
WRITE_TARGETS = {"checkpoint.pt": 0.5, "checkpoint.prev.pt": 0.1, "best_actor.pt": 0.1,
                 "evals.csv": 0.1, "learning_curve.png": 0.05, "final.json": 0.1,
                 "config.json": 0.05}
STAGES = ("partial", "written", "renamed")

#: Run as ``python -c WRAPPER <spec json> <rt argv...>``: ``rt deep train`` with a pause at
#: the point the spec names (``at``: ``step`` / ``write`` / ``final`` / ``none``). At the
#: pause it writes the marker file and waits for ``<marker>.go`` (the harness kills it
#: first, or sends SIGTERM and then creates it). ``log`` (optional) records every atomic
#: write (file, bytes, step).
WRAPPER = r'''
import json, os, sys, time
from pathlib import Path
spec = json.loads(sys.argv[1])
argv = sys.argv[2:]
import rt.deep.runs as runs
import rt.deep.train as train_mod
state = {"step": 0, "done": False}

def armed():
    return not state["done"] and state["step"] >= spec.get("after_step", 0)

def pause(where, tmp=None):
    state["done"] = True
    info = {"where": where, "step": state["step"], "pid": os.getpid(), "tmp": tmp}
    marker = Path(spec["marker"])
    marker.with_name(marker.name + ".part").write_text(json.dumps(info))
    os.replace(marker.with_name(marker.name + ".part"), marker)
    go, t0 = Path(spec["marker"] + ".go"), time.time()
    while not go.exists() and time.time() - t0 < 300:
        time.sleep(0.005)

def is_tmp_of(p, name):
    p = Path(p).name
    return p.startswith("." + name + ".") and p.endswith(".tmp")

real_step = train_mod._train_step
def step(trainer, *a, **k):
    state["step"] = trainer.step
    real_step(trainer, *a, **k)
    state["step"] = trainer.step
    if spec["at"] == "step" and armed():
        pause("after env step %d" % trainer.step)
train_mod._train_step = step

real_load = train_mod.Trainer.load_state_dict
def load(trainer, d):
    real_load(trainer, d)
    state["step"] = trainer.step  # a resume's later writes count from its checkpoint's step
train_mod.Trainer.load_state_dict = load

real_final = train_mod.final_evaluation
def final(trainer, *args, **kwargs):
    if spec["at"] == "final" and armed():
        pause("in the final evaluation")
    return real_final(trainer, *args, **kwargs)
train_mod.final_evaluation = final

target, stage = spec.get("file"), spec.get("stage")
real_open = open
class Half:
    def __init__(self, f, path):
        self.f, self.path = f, path
    def write(self, data):
        n = len(data) // 2
        self.f.write(data[:n]); self.f.flush(); os.fsync(self.f.fileno())
        pause("inside the write of %s: %d of %d bytes in %s" % (target, n, len(data),
              Path(self.path).name), str(self.path))
        return self.f.write(data[n:])
    def __getattr__(self, k):
        return getattr(self.f, k)
    def __enter__(self):
        return self
    def __exit__(self, *e):
        return self.f.__exit__(*e)
def hooked_open(file, mode="r", *a, **k):
    f = real_open(file, mode, *a, **k)
    if (spec["at"] == "write" and stage == "partial" and "w" in mode
            and is_tmp_of(file, target) and armed()):
        return Half(f, file)
    return f
runs.open = hooked_open

real_replace = os.replace
def hooked_replace(src, dst, *a, **k):
    hit = spec["at"] == "write" and Path(dst).name == target and armed()
    if hit and stage in ("written", "partial"):
        pause("before the rename of %s over %s" % (Path(src).name, target), str(src))
    r = real_replace(src, dst, *a, **k)
    if hit and stage == "renamed":
        pause("just after the rename of %s over %s" % (Path(src).name, target))
    return r
os.replace = hooked_replace

if spec.get("log"):
    real_wba = runs.write_bytes_atomic
    def logged(path, data, **kw):
        with real_open(spec["log"], "a") as f:
            f.write(json.dumps([Path(path).name, len(data), state["step"]]) + "\n")
        return real_wba(path, data, **kw)
    runs.write_bytes_atomic = logged

from rt.cli import console_main
raise SystemExit(console_main(argv))
'''

#: Run as ``python -c FUZZ_WORKER``: reads one JSON argv per stdin line, runs
#: ``rt.cli.console_main`` on it (stderr captured, SystemExit caught, 60 s alarm) and
#: writes one JSON line per case: exit code, stderr, whether ``--run-dir`` exists after.
FUZZ_WORKER = r'''
import contextlib, io, json, os, resource, signal, sys
resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
import torch
torch.set_num_threads(1)
from rt.cli import console_main
class Timeout(BaseException):
    pass
def alarm(*a):
    raise Timeout()
signal.signal(signal.SIGALRM, alarm)
out = sys.stdout
print(json.dumps({"ready": True}), file=out, flush=True)
for line in sys.stdin:
    argv = json.loads(line)
    err = io.StringIO()
    signal.alarm(60)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                rc = console_main(argv)
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else 1
            except Timeout:
                rc = "timeout"
            except BaseException as e:
                import traceback
                traceback.print_exc()
                rc = "exception " + type(e).__name__
    finally:
        signal.alarm(0)
    run_dir = argv[argv.index("--run-dir") + 1]
    print(json.dumps({"rc": rc, "stderr": err.getvalue(),
                      "folder": os.path.exists(run_dir)}), file=out, flush=True)
'''


# ------------------------------------------------------------------------------ records
@dataclass
class Trial:
    """One injected fault and what happened."""

    section: str
    kind: str
    handled: bool
    detail: str = ""
    commands: list[str] = field(default_factory=list)
    landed: bool = True  # False: the fault never happened (e.g. the run ended before)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class Reference:
    """The uninterrupted run everything is compared with."""

    run_dir: Path
    evals: bytes
    final: bytes
    state: dict
    best: dict
    wall: float
    writes: list[tuple[str, int, int]]
    command: str
    sources: dict[str, str]  # source_digest() when the reference ran


# ------------------------------------------------------------------------------ helpers
def train_argv(run_dir: Path, **extra: Any) -> list[str]:
    """``deep train`` arguments of the tiny run in ``run_dir`` (``extra``: more options)."""
    from rt.config import to_argv
    from rt.deep.train import TrainConfig

    cfg = TrainConfig.flat(**{**TINY, **extra}, run_dir=str(run_dir))
    return ["deep", "train", *to_argv(cfg, skip=("resume", "overwrite"))]


def child_env() -> dict[str, str]:
    """The environment of a child run: one thread, unbuffered, no traceback switch."""
    env = {k: v for k, v in os.environ.items() if k != "RT_TRACEBACK"}
    env.update(PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1")
    return env


def rt_command(argv: list[str], spec: dict | None = None) -> list[str]:
    """The child's command: ``python -m rt.cli ARGV``, or through :data:`WRAPPER`."""
    if spec is None:
        return [sys.executable, "-m", "rt.cli", *argv]
    return [sys.executable, "-c", WRAPPER, json.dumps(spec), *argv]


def shown(cmd: list[str]) -> str:
    """A child's command as a user would type it (``rt`` for ``python -m rt.cli``, the
    wrapper abbreviated)."""
    if cmd[1:3] == ["-m", "rt.cli"]:
        return shlex.join(["rt", *cmd[3:]])
    if cmd[1] == "-c":
        return shlex.join(["python", "-c", "<WRAPPER>", cmd[3], *cmd[4:]])
    return shlex.join(cmd)


def run_child(argv: list[str], timeout: float = 600.0) -> subprocess.CompletedProcess:
    """Run ``rt ARGV`` to its end."""
    return subprocess.run(rt_command(argv), cwd=ROOT, env=child_env(), capture_output=True,
                          text=True, timeout=timeout)


def error_lines(stderr: str) -> list[str]:
    """The ``rt: error:`` lines of a child's stderr."""
    return [line for line in stderr.splitlines() if line.startswith("rt: error:")]


def tmp_files(run_dir: Path) -> list[str]:
    """Temporary files (``.<name>.<pid>.tmp``) in ``run_dir``."""
    return sorted(p.name for p in Path(run_dir).glob(".*.tmp")) if Path(run_dir).exists() \
        else []


def same(a: Any, b: Any, path: str = "") -> str | None:
    """``None`` if ``a`` and ``b`` are equal (tensors bit for bit, NaN equal to NaN), else
    where they first differ."""
    import torch

    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return f"{path}: keys {sorted(map(str, a.keys() ^ b.keys()))} differ"
        for k in a:
            d = same(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return f"{path}: lengths {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            d = same(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        if a.shape != b.shape or a.dtype != b.dtype:
            return f"{path}: {a.dtype}{tuple(a.shape)} != {b.dtype}{tuple(b.shape)}"
        x, y = a.contiguous().reshape(-1), b.contiguous().reshape(-1)
        if x.dtype != torch.bool and x.numel():
            x, y = x.view(torch.uint8), y.view(torch.uint8)
        return None if torch.equal(x, y) else f"{path}: tensor values differ"
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return None
    if type(a) is not type(b) or a != b:
        return f"{path}: {a!r} != {b!r}"
    return None


def source_digest() -> dict[str, str]:
    """sha256 of the sources of ``rt deep train`` (``rt/deep``, ``rt/cli.py``,
    ``rt/config.py``): other people editing them during a study make runs differ for a
    reason that is no fault of the run folder."""
    import hashlib

    files = [ROOT / "rt" / n for n in ("__init__.py", "cli.py", "config.py")]
    return {p.relative_to(ROOT).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()[:16]
            for p in sorted([*files, *(ROOT / "rt" / "deep").rglob("*.py")])}


def changed_sources(before: dict[str, str]) -> list[str]:
    """The files of :func:`source_digest` that differ from ``before``."""
    now = source_digest()
    return sorted(k for k in before.keys() | now.keys() if before.get(k) != now.get(k))


def compare(run_dir: Path, ref: Reference) -> str | None:
    """``None`` if the finished run in ``run_dir`` equals the reference, else why not."""
    diff = _compare(run_dir, ref)
    changed = changed_sources(ref.sources) if diff else []
    if changed:
        diff += f" (changed since the reference run: {', '.join(changed)}; rerun the study)"
    return diff



def rerun_and_compare(run_dir: Path, ref: Reference, argv: list[str], what: str,
                      problems: list[str]) -> None:
    """Run ``argv`` (a recovery) and append to ``problems`` what differs from ``ref``."""
    r = run_child(argv)
    if r.returncode != 0:
        problems.append(f"{what} exited {r.returncode}: {r.stderr.strip()[-300:]}")
    else:
        problems += [d for d in [compare(run_dir, ref)] if d]

def _compare(run_dir: Path, ref: Reference) -> str | None:
    from rt.deep import runs

    run_dir = Path(run_dir)
    if not (run_dir / runs.FINAL).exists():
        return "final.json missing: the run did not finish"
    if (run_dir / runs.EVALS).read_bytes() != ref.evals:
        return "evals.csv differs from the reference"
    if (run_dir / runs.FINAL).read_bytes() != ref.final:
        return "final.json differs from the reference"
    d = same(runs.load(run_dir / runs.CHECKPOINT), ref.state, "checkpoint")
    d = d or same(runs.load(run_dir / runs.BEST), ref.best, "best_actor")
    if d:
        return f"final state differs: {d}"
    left = tmp_files(run_dir)
    if left:
        return f"temporary files left: {left}"
    return None


# ------------------------------------------------------------------------------ reference
def make_reference(out: Path) -> Reference:
    """Run the tiny run uninterrupted (through the wrapper, logging its writes)."""
    from rt.deep import runs

    run_dir = out / "reference"
    log = out / "reference-writes.jsonl"
    argv = train_argv(run_dir)
    sources = source_digest()
    spec = {"at": "none", "marker": str(out / "unused"), "log": str(log)}
    t0 = time.perf_counter()
    r = subprocess.run(rt_command(argv, spec), cwd=ROOT, env=child_env(), capture_output=True,
                       text=True, timeout=900)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"the reference run failed (exit {r.returncode}):\n{r.stderr}")
    writes = [tuple(json.loads(line)) for line in log.read_text().splitlines()]
    return Reference(run_dir, (run_dir / runs.EVALS).read_bytes(),
                     (run_dir / runs.FINAL).read_bytes(), runs.load(run_dir / runs.CHECKPOINT),
                     runs.load(run_dir / runs.BEST), wall, writes, shown(rt_command(argv)),
                     sources)


# ------------------------------------------------------------------------------ kills
@dataclass
class Child:
    """A started child run and its command."""

    proc: subprocess.Popen
    cmd: list[str]
    marker: Path | None


def start(argv: list[str], spec: dict | None) -> Child:
    cmd = rt_command(argv, spec)
    proc = subprocess.Popen(cmd, cwd=ROOT, env=child_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    return Child(proc, cmd, Path(spec["marker"]) if spec else None)


def wait_marker(child: Child, timeout: float = 300.0) -> dict | None:
    """The pause info once the child reached its pause; ``None`` if it exited first."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if child.marker is not None and child.marker.exists():
            return json.loads(child.marker.read_text())
        if child.proc.poll() is not None:
            return None
        time.sleep(0.01)
    raise TimeoutError(f"child never paused: {shown(child.cmd)}")


def write_events(ref: Reference, first_step: int, resumed: bool,
                 in_loop: bool = False) -> list[tuple[str, int]]:
    """The atomic writes (file, wrapper step) a run will make, from the reference's log.

    A resume from ``first_step`` makes the reference's writes from that step on, and first
    rewrites ``best_actor.pt`` and ``evals.csv`` while loading (wrapper step 0); the
    previous checkpoint is linked before every ``checkpoint.pt`` write but a fresh run's
    first. ``in_loop``: only the writes of the training loop before its last step (where a
    SIGTERM is turned into a checkpoint).
    """
    from rt.deep import runs

    total = TINY["total_steps"]
    events: list[tuple[str, int]] = []
    ckpts = 0
    for name, _size, step in ref.writes:
        if step < first_step or (resumed and name == runs.CONFIG):
            continue
        if in_loop and (name in (runs.CONFIG, runs.FINAL) or step > total - 2):
            continue
        events.append((name, step))
        if name == runs.CHECKPOINT:
            if resumed or ckpts:
                events.append((runs.PREVIOUS, step))
            ckpts += 1
    if resumed and not in_loop:
        events += [(runs.BEST, 0), (runs.EVALS, 0)]
    return events


def draw_write(rng: np.random.Generator, events: list[tuple[str, int]], marker: Path,
               stages: tuple[str, ...] = STAGES) -> dict:
    """A kill inside one of ``events``: a file by :data:`WRITE_TARGETS`' weights, one of
    its writes, a stage."""
    names = sorted({name for name, _ in events})
    p = np.array([WRITE_TARGETS[n] for n in names])
    name = names[int(rng.choice(len(names), p=p / p.sum()))]
    steps = [step for n, step in events if n == name]
    stage = stages[int(rng.integers(len(stages)))]
    if name == "checkpoint.prev.pt" and stage == "partial":
        stage = "written"  # the previous checkpoint is a hard link: never half written
    return {"at": "write", "file": name, "stage": stage,
            "after_step": int(steps[int(rng.integers(len(steps)))]), "marker": str(marker)}


def draw_kill_spec(rng: np.random.Generator, ref: Reference, first_step: int, resumed: bool,
                   marker: Path) -> dict:
    """Where the next SIGKILL lands: at a random time (20 %), after a random env step
    (15 %), in the final evaluation (5 %), or inside one of the run's atomic writes."""
    total = TINY["total_steps"]
    u = rng.random()
    if u < 0.2:
        return {"at": "timed", "delay_fraction": float(rng.uniform(0.05, 0.7))}
    if u < 0.35:
        return {"at": "step", "after_step": int(rng.integers(first_step + 1, total + 1)),
                "marker": str(marker)}
    if u < 0.4:
        return {"at": "final", "marker": str(marker)}
    return draw_write(rng, write_events(ref, first_step, resumed), marker)


def draw_sigterm_spec(rng: np.random.Generator, ref: Reference, first_step: int,
                      marker: Path) -> dict:
    """Where the next SIGTERM lands: after an env step before the last (50 %), inside a
    write of the training loop (35 %), or in the final evaluation (15 %)."""
    total = TINY["total_steps"]
    u = rng.random()
    events = write_events(ref, first_step, first_step > 0, in_loop=True)
    if u < 0.5 or (u < 0.85 and not events):
        return {"at": "step", "after_step": int(rng.integers(first_step + 1, total)),
                "marker": str(marker)}
    if u < 0.85:
        return draw_write(rng, events, marker)
    return {"at": "final", "marker": str(marker)}


def checkpoint_step(run_dir: Path) -> int:
    """The step of ``run_dir``'s checkpoint (0 if none or unreadable)."""
    from rt.deep import runs

    try:
        return int(runs.load(Path(run_dir) / runs.CHECKPOINT)["step"])
    except (runs.CheckpointError, KeyError):
        return 0


def recover(run_dir: Path, spec: dict | None = None) -> tuple[list[str], str]:
    """The documented recovery's next command for ``run_dir`` and why it was chosen.

    ``--resume``; if that answers ``no checkpoint.pt`` then ``--overwrite``; if the folder
    is not a run folder then the plain command. The probing ``--resume`` is run here when
    the folder has no ``checkpoint.pt`` (it exits at once); ``spec`` is only for the caller.
    """
    from rt.deep import runs

    base = train_argv(run_dir)
    if (Path(run_dir) / runs.CHECKPOINT).exists() or (Path(run_dir) / runs.FINAL).exists():
        return [*base, "--resume"], "resume"
    probe = run_child([*base, "--resume"])
    err = " ".join(error_lines(probe.stderr))
    if probe.returncode == 2 and f"no {runs.CHECKPOINT}" in err:
        return [*base, "--overwrite"], f"--resume said: {err!r}; so --overwrite"
    if probe.returncode == 2 and "not a run folder" in err:
        return base, f"--resume said: {err!r}; so a plain start"
    raise RuntimeError(f"unexpected answer of --resume (exit {probe.returncode}): "
                       f"{probe.stderr.strip()[-500:]}")


def kill_once(argv: list[str], spec: dict, sig: int, ref: Reference) -> dict:
    """Start ``rt ARGV`` (through the wrapper unless ``spec`` is timed), deliver ``sig`` at
    the spec's point, wait for the child; what happened."""
    run_dir = Path(argv[argv.index("--run-dir") + 1])
    timed = spec["at"] == "timed"
    child = start(argv, None if timed else spec)
    ev: dict[str, Any] = {"spec": {k: v for k, v in spec.items() if k != "marker"},
                          "command": shown(child.cmd), "landed": False}
    if timed:
        delay = spec["delay_fraction"] * ref.wall
        try:
            child.proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            child.proc.send_signal(sig)
            ev.update(landed=True, where=f"after {delay:.2f} s")
    else:
        info = wait_marker(child)
        if info is not None:
            ev.update(landed=True, where=info["where"], step=info["step"],
                      files=sorted(p.name for p in run_dir.iterdir()))
            if info.get("tmp"):
                ev["tmp_existed"] = Path(info["tmp"]).exists()
                ev["tmp"] = Path(info["tmp"]).name
            child.proc.send_signal(sig)
            Path(spec["marker"] + ".go").touch()
    out, err = child.proc.communicate(timeout=600)
    ev.update(rc=child.proc.returncode, stderr=err[-2000:])
    for p in (spec.get("marker"),):
        if p:
            for q in (Path(p), Path(p + ".go")):
                q.unlink(missing_ok=True)
    return ev


def kill_trial(i: int, rng: np.random.Generator, ref: Reference, out: Path, sig: int,
               force_write: bool = False, max_kills: int = 3) -> Trial:
    """One run killed 1 to ``max_kills`` times with ``sig`` (SIGKILL or SIGTERM), recovered
    as documented, compared with the reference.

    ``force_write``: the first kill lands inside a ``checkpoint.pt`` write (half of the
    temporary file written).
    """
    from rt.deep import runs

    name = "kills" if sig == signal.SIGKILL else "sigterms"
    run_dir = out / name / f"t{i:03d}"
    marker = out / name / f"t{i:03d}.marker"
    n = int(rng.integers(1, max_kills + 1))
    argv, how = train_argv(run_dir), "fresh"
    events, commands, problems = [], [], []
    for j in range(n):
        if j == 0 and force_write:
            spec = {"at": "write", "file": runs.CHECKPOINT, "stage": "partial",
                    "after_step": int(rng.integers(0, TINY["total_steps"] // 2)),
                    "marker": str(marker)}
        else:
            first = checkpoint_step(run_dir) if j else 0
            resumed = "--resume" in argv
            spec = (draw_kill_spec(rng, ref, first, resumed, marker) if sig == signal.SIGKILL
                    else draw_sigterm_spec(rng, ref, first, marker))
        ev = kill_once(argv, spec, sig, ref)
        ev["started_as"] = how
        events.append(ev)
        commands.append(ev["command"])
        if ev.get("tmp_existed") is False:
            problems.append(f"kill {j + 1}: the temporary file {ev.get('tmp')} did not exist")
        if sig == signal.SIGTERM and ev["landed"]:
            problems += sigterm_problems(ev, j)
            if ev["rc"] == 0 and "continue with:" in ev["stderr"]:
                printed = ev["stderr"].split("continue with:")[1].strip().splitlines()[0]
                argv, how = shlex.split(printed)[1:], "the printed resume command"
                ev["printed"] = printed
                if (run_dir / runs.FINAL).exists():
                    break
                continue
        if not ev["landed"] and ev["rc"] != 0:
            problems.append(f"run {j + 1} exited {ev['rc']} without a fault: "
                            f"{ev['stderr'].strip()[-300:]}")
        if (run_dir / runs.FINAL).exists():
            break
        argv, how = recover(run_dir)
    if not (run_dir / runs.FINAL).exists():
        r = run_child(argv)
        commands.append(shown(rt_command(argv)))
        events.append({"command": commands[-1], "started_as": how, "rc": r.returncode,
                       "stderr": r.stderr[-2000:], "landed": False})
        if r.returncode != 0:
            problems.append(f"the recovery ({how}) exited {r.returncode}: "
                            f"{r.stderr.strip()[-300:]}")
    diff = compare(run_dir, ref)  # also after a problem: was anything lost?
    if diff:
        problems.append(diff)
    elif problems:
        problems.append("results identical to the reference after the recovery")
    landed = [e for e in events if e.get("landed")]
    where = "; ".join(e.get("where", "") for e in landed) or "the run ended before the kill"
    ok = not problems
    if ok:
        shutil.rmtree(run_dir, ignore_errors=True)
    return Trial(name, f"{len(landed)} {signal.Signals(sig).name}", ok,
                 "; ".join(problems) or where, commands, landed=bool(landed),
                 extra={"events": events, "kills": len(landed),
                        "inside_write": sum(bool(e.get("tmp_existed")) for e in landed),
                        "where": [e.get("where") for e in landed]})


def sigterm_problems(ev: dict, j: int) -> list[str]:
    """A SIGTERM must end the child with exit 0 and a printed ``--resume`` command."""
    if ev["rc"] == 0 and "continue with:" in ev["stderr"]:
        return []
    if ev["rc"] == 0:  # it ended normally: the signal came after the last checkpoint
        return []
    return [f"SIGTERM {j + 1} ({ev.get('where')}): exit {ev['rc']}, expected 0 and a resume "
            f"command; stderr: {ev['stderr'].strip()[-300:]!r}"]


# ------------------------------------------------------------------------------ corruption
def flip_trials(n: int, rng: np.random.Generator, ref: Reference, out: Path) -> Iterator[Trial]:
    """``n`` single-bit flips of the reference's checkpoint.pt / best_actor.pt."""
    from rt.deep import runs

    d = out / "flips"
    d.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        name = runs.CHECKPOINT if rng.random() < 0.75 else runs.BEST
        data = (ref.run_dir / name).read_bytes()
        head = len(runs.MAGIC) + 32
        pos = int(rng.integers(head)) if rng.random() < 0.1 else int(rng.integers(len(data)))
        bit = int(rng.integers(8))
        bad = bytearray(data)
        bad[pos] ^= 1 << bit
        yield load_trial("flips", d / name, bytes(bad), f"{name}: bit {bit} of byte {pos}")
        if k == n - 1:
            (d / name).unlink(missing_ok=True)


def load_trial(section: str, path: Path, data: bytes, what: str) -> Trial:
    """Write ``data`` to ``path`` and check that :func:`rt.deep.runs.load` refuses it."""
    from rt.deep import runs

    path.write_bytes(data)
    cmd = f"python -c 'from rt.deep import runs; runs.load(\"{path}\")'"
    try:
        runs.load(path)
    except runs.CheckpointError as e:
        msg = str(e)
        ok = str(path) in msg and "\n" not in msg
        return Trial(section, path.name, ok, what if ok else f"{what}: message {msg!r}", [cmd])
    except Exception as e:  # noqa: BLE001 - any other exception is a finding
        return Trial(section, path.name, False, f"{what}: {type(e).__name__}: {e}", [cmd])
    return Trial(section, path.name, False, f"{what}: loaded without error", [cmd])


def truncation_trials(n: int, rng: np.random.Generator, ref: Reference,
                      out: Path) -> Iterator[Trial]:
    """``n`` truncations (0, 1, the header's edges, len - 1, then random lengths)."""
    from rt.deep import runs

    d = out / "truncations"
    d.mkdir(parents=True, exist_ok=True)
    head = len(runs.MAGIC) + 32
    for k in range(n):
        name = runs.CHECKPOINT if k % 4 != 3 else runs.BEST
        data = (ref.run_dir / name).read_bytes()
        fixed = [0, len(data) - 1, 1, len(runs.MAGIC) - 1, len(runs.MAGIC), head - 1, head,
                 head + 1]
        cut = fixed[k] if k < len(fixed) else int(rng.integers(len(data)))
        yield load_trial("truncations", d / name, data[:cut],
                         f"{name} cut to {cut} of {len(data)} bytes")
    shutil.rmtree(d, ignore_errors=True)


def flip_end_to_end(rng: np.random.Generator, ref: Reference, out: Path) -> Trial:
    """``--resume`` on a flipped checkpoint of an unfinished run, then the way out it names."""
    from rt.deep import runs

    run_dir = out / "flips" / "end-to-end"
    marker = out / "flips" / "end-to-end.marker"
    step = int(rng.integers(4, TINY["total_steps"] // 50)) * 50 + 25
    ev = kill_once(train_argv(run_dir), {"at": "step", "after_step": step,
                                         "marker": str(marker)}, signal.SIGKILL, ref)
    path = run_dir / runs.CHECKPOINT
    data = bytearray(path.read_bytes())
    pos = int(rng.integers(len(data)))
    data[pos] ^= 1 << int(rng.integers(8))
    path.write_bytes(bytes(data))
    resume = [*train_argv(run_dir), "--resume"]
    r = run_child(resume)
    errs = error_lines(r.stderr)
    way_out = f"mv {run_dir / runs.PREVIOUS} {path}"
    commands = [ev["command"], f"(flip byte {pos} of {path})", shown(rt_command(resume)),
                way_out, shown(rt_command(resume))]
    problems = []
    if r.returncode != 2 or len(errs) != 1 or "Traceback" in r.stderr:
        problems.append(f"--resume on the flipped checkpoint: exit {r.returncode}, "
                        f"stderr {r.stderr.strip()[-300:]!r}")
    elif str(path) not in errs[0] or way_out not in errs[0]:
        problems.append(f"the error does not name the file and the way out: {errs[0]!r}")
    else:
        os.replace(run_dir / runs.PREVIOUS, path)
        rerun_and_compare(run_dir, ref, resume, "the resume after the way out", problems)
    ok = not problems
    if ok:
        shutil.rmtree(run_dir, ignore_errors=True)
    return Trial("flips", "resume on a flipped checkpoint.pt", ok,
                 "; ".join(problems) or f"{errs[0][:160]}... then the way out: identical",
                 commands)


def text_trials(n: int, rng: np.random.Generator, ref: Reference, out: Path) -> Iterator[Trial]:
    """Flips in config.json / evals.csv / final.json (no checksum): what a reader sees.

    Informational: ``handled`` is True when the damage is refused (``ValueError``) or changes
    nothing a result depends on, False when the file reads without error but with other
    values (silently wrong).
    """
    from rt.deep import runs
    from rt.deep.train import TrainConfig

    d = out / "text"
    cfg = TrainConfig.flat(**TINY, run_dir=str(d), resume=True)
    for k in range(n):
        name = (runs.CONFIG, runs.EVALS, runs.FINAL)[k % 3]
        if d.exists():
            shutil.rmtree(d)
        shutil.copytree(ref.run_dir, d)
        data = bytearray((d / name).read_bytes())
        pos, bit = int(rng.integers(len(data))), int(rng.integers(8))
        data[pos] ^= 1 << bit
        (d / name).write_bytes(bytes(data))
        what = f"{name}: bit {bit} of byte {pos}"
        try:
            if name == runs.CONFIG:
                runs.check_resumable(d, cfg, ignore=("run_dir", "resume", "overwrite",
                                                     "progress"))
                payload = json.loads((d / name).read_text())
                orig = json.loads((ref.run_dir / name).read_text())
                changed = [k for k in payload if payload[k] != orig.get(k)]
                outcome = ("accepted: --resume goes ahead, the recorded "
                           f"{'/'.join(changed) or 'nothing'} changed silently")
                ok = "config" not in changed
                kind = "accepted (metadata)" if changed else "accepted (no change)"
            elif name == runs.EVALS:
                rows = runs.read_evals(d)
                ref_rows = runs.read_evals(ref.run_dir)
                ok = same(rows, ref_rows) is None
                outcome = "reads the same" if ok else "reads without error, other values"
                kind = "same" if ok else "silently wrong"
            else:
                ok = runs.read_json(d / name) == runs.read_json(ref.run_dir / name)
                outcome = "reads the same" if ok else "reads without error, other values"
                kind = "same" if ok else "silently wrong"
        except ValueError as e:
            ok, kind, outcome = True, "refused (ValueError)", f"{type(e).__name__}: {e}"[:200]
        except Exception as e:  # noqa: BLE001 - csv / float errors are findings too
            ok, kind, outcome = False, f"other error ({type(e).__name__})", str(e)[:200]
        yield Trial("text", f"{name}: {kind}", ok, f"{what}: {outcome}")
    shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------------------ full disk
def disk_trial(i: int, rng: np.random.Generator, ref: Reference, out: Path) -> Trial:
    """A run under ``ulimit -f K``, then the recovery without the limit."""
    from rt.deep import runs

    ckpts = [size for name, size, _ in ref.writes if name == runs.CHECKPOINT]
    first, last = min(ckpts), max(ckpts)
    if i % 2 == 1:  # the first checkpoint (or an earlier file) does not fit
        kb = int(rng.integers(1, first // 1024 + 1))
    else:  # a later checkpoint does not fit
        kb = int(rng.integers(first // 1024 + 1, last // 1024 + 1))
    run_dir = out / "disk" / f"d{i:03d}"
    argv = train_argv(run_dir)
    inner = shlex.join(rt_command(argv))
    cmd = ["bash", "-c", f"ulimit -f {kb}; exec {inner}"]
    r = subprocess.run(cmd, cwd=ROOT, env=child_env(), capture_output=True, text=True,
                       timeout=600)
    commands = [f"bash -c 'ulimit -f {kb}; exec {shown(rt_command(argv))}'"]
    problems = []
    errs = error_lines(r.stderr)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    m = re.search(r"could not write (\S+) ", errs[0]) if errs else None
    if r.returncode != 1 or len(errs) != 1 or "Traceback" in r.stderr or not m:
        problems.append(f"exit {r.returncode}, stderr {r.stderr.strip()[-400:]!r}")
    elif lines[-1] != errs[0]:
        problems.append(f"stderr has more than the error line: {lines!r}")
    failed = Path(m.group(1)).name if m else "?"
    left = tmp_files(run_dir)
    if left:
        problems.append(f"temporary files left: {left}")
    step = None
    if (run_dir / runs.CHECKPOINT).exists():
        try:
            step = int(runs.load(run_dir / runs.CHECKPOINT)["step"])
        except runs.CheckpointError as e:
            problems.append(f"the previous checkpoint does not load: {e}")
    if not problems:
        argv2, how = recover(run_dir)
        commands.append(shown(rt_command(argv2)))
        rerun_and_compare(run_dir, ref, argv2, f"the recovery ({how})", problems)
    ok = not problems
    if ok:
        shutil.rmtree(run_dir, ignore_errors=True)
    where = (f"ulimit -f {kb}: {failed} did not fit"
             + (f", checkpoint of step {step} kept" if step is not None else ", no checkpoint yet"))
    return Trial("disk", "later checkpoint" if step else "first files", ok,
                 "; ".join(problems) or f"{where}; {errs[0][:150]}", commands,
                 extra={"kb": kb, "failed_file": failed, "kept_step": step})


# ------------------------------------------------------------------------------ fuzzing
FLOATS = ("gamma", "lr", "tau", "policy_noise", "noise_clip", "expl_noise", "tweak_lr")
INTS = ("total_steps", "seed", "start_steps", "batch_size", "buffer_size", "policy_delay",
        "tweak_every", "tweak_segments", "tweak_max_len", "tweak_pairs", "tweak_warmup",
        "tweak_holdout_every", "eval_every", "eval_episodes", "final_episodes",
        "checkpoint_every", "threads")
#: Smallest allowed value of the int options (others: 1).
INT_LOW = {"seed": 0, "start_steps": 0, "tweak_warmup": 0, "tweak_holdout_every": 0,
           "final_episodes": 0}
CHOICES = {"mode": ("finite", "infinite"), "td3_precision": ("fp32", "bf16"),
           "tweak_precision": ("auto", "fp32", "bf16")}
BOOLS = ("tweak", "td3_compile", "tweak_compile")
SEQS = ("hidden", "tweak_hidden")
WRONG_TYPE = ("abc", "", "True", "1,5", "0x10", "1_0_", "None", "[1]", "½")


def fuzz_value(rng: np.random.Generator) -> tuple[str, list[str], str]:
    """A random (option, its arguments, what is wrong) that must be refused."""
    group = ("float", "int", "choice", "bool", "seq", "env")[
        int(rng.choice(6, p=[0.3, 0.35, 0.08, 0.07, 0.12, 0.08]))]
    pick = lambda xs: xs[int(rng.integers(len(xs)))]  # noqa: E731
    if group == "float":
        name = pick(FLOATS)
        bad = ["nan", "NaN", "-nan", "inf", "-inf", "1e400", "-1", "-1e-300"]
        bad += {"gamma": ["1.0000001", "2", "1e308"], "tau": ["0", "1.5", "1e308", "-0.0"],
                "lr": ["0", "-0.0"], "tweak_lr": ["0", "-0.0"]}.get(name, ["-1e308"])
        return name, [pick(WRONG_TYPE if rng.random() < 0.3 else bad)], "float"
    if group == "int":
        name = pick(INTS)
        low = INT_LOW.get(name, 1)
        bad = ["nan", "inf", "1.5", "1e3", "2.0", str(low - 1), "-1", str(-(2**70))]
        huge = {"seed": [str(2**64), str(10**30)], "threads": [str(2**40)],
                "batch_size": [str(2**62)], "tweak_pairs": [str(2**62)],
                "tweak_segments": [str(2**62)], "eval_episodes": [str(2**62)]}
        pool = WRONG_TYPE if rng.random() < 0.3 else bad + huge.get(name, [])
        return name, [pick(pool)], "int"
    if group == "choice":
        name = pick(list(CHOICES))
        return name, [pick(["fp16", "FINITE", "", "1", "auto ", "none", "bf16x"])], "choice"
    if group == "bool":
        name = pick(BOOLS)
        flag = pick(["", "no-"])
        return name, [f"={pick(['1', '0', 'true', 'false', 'yes'])}"], f"bool{flag}"
    if group == "seq":
        name = pick(SEQS)
        empty = [[]] if name == "hidden" else []  # tweak_hidden () is valid (linear r~)
        vals = pick([["0"], ["-1"], ["16", "0"], ["nan"], ["1.5"], ["abc"], [""],
                     [str(2**62)], ["16", str(2**40)], ["1e3"], *empty])
        return name, vals, "seq"
    return "env", [pick(["NoSuchEnv-v0", "", "CartPole-v1", "rt/ContinuousPuddle-v9",
                         "Hopper-v5 ", "../etc/passwd", "FrozenLake-v1", "hopper-v5",
                         "rt/ContinuousPuddle"])], "env"


def fuzz_argv(run_dir: Path, name: str, vals: list[str], kind: str) -> list[str]:
    """The tiny run's arguments with the fuzzed option appended (the last one wins)."""
    flag = "--" + name.replace("_", "-")
    base = train_argv(run_dir, total_steps=300, final_episodes=1)
    if kind.startswith("bool"):
        neg = "--" + kind[4:] + name.replace("_", "-")
        return [*base, neg + vals[0]]
    return [*base, f"{flag}={vals[0]}"] if len(vals) == 1 and kind != "seq" else \
        [*base, flag, *vals]


class FuzzWorker:
    """One process running ``console_main`` on fuzzed argvs (restarted if it dies)."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None

    def _start(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", FUZZ_WORKER], cwd=ROOT,
                                     env=child_env(), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        json.loads(self.proc.stdout.readline())

    def run(self, argv: list[str]) -> dict:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.proc.stdin.write(json.dumps(argv) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            rc = self.proc.wait()
            self.proc = None
            return {"rc": f"worker died ({rc})", "stderr": "", "folder": None}
        return json.loads(line)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.stdin.close()
            self.proc.wait(timeout=60)


def fuzz_trials(n: int, rng: np.random.Generator, out: Path) -> Iterator[Trial]:
    """``n`` fuzzed ``rt deep train`` options; each must be refused (exit 2, named)."""
    worker = FuzzWorker()
    try:
        for k in range(n):
            name, vals, kind = fuzz_value(rng)
            run_dir = out / "fuzz" / f"f{k:04d}"
            argv = fuzz_argv(run_dir, name, vals, kind)
            res = worker.run(argv)
            err = res["stderr"]
            lines = [line for line in err.splitlines() if line.strip()]
            flag = "--" + name.replace("_", "-")
            named = bool(re.search(rf"(?<![\w-]){re.escape(name)}\s*=|{re.escape(flag)}\b", err))
            if res["rc"] == 2 and lines and lines[-1].startswith("rt: error:"):
                how = "rt: error" if len(lines) == 1 else "rt: error (+ other lines)"
            elif res["rc"] == 2 and "error: argument" in err:
                how = "argparse usage + error"
            elif res["rc"] == 2 and "unrecognized arguments" in err:
                how = "argparse unrecognized"
            else:
                how = f"exit {res['rc']}"
            ok = (res["rc"] == 2 and named and how != "rt: error (+ other lines)"
                  and "Traceback" not in err and res["folder"] is False)
            problems = []
            if res["rc"] == 0:
                problems.append("ACCEPTED: the run went ahead")
            if not named:
                problems.append("the error does not name the option")
            if res["folder"]:
                problems.append("a run folder was created")
            last = lines[-1] if lines else ""
            shown_arg = shlex.join([flag, *vals]) if not kind.startswith("bool") else \
                argv[-1]
            detail = f"{shown_arg}: {'; '.join(problems) + ' / ' if problems else ''}{last[:200]}"
            shutil.rmtree(run_dir, ignore_errors=True)
            yield Trial("fuzz", how, ok, detail,
                        [shlex.join(["rt", *argv])], extra={"option": name, "values": vals})
    finally:
        worker.close()


# ------------------------------------------------------------------------------ MDPs
def _valid_mdp(rng: np.random.Generator) -> dict[str, Any]:
    S, A, T = int(rng.integers(2, 6)), int(rng.integers(1, 4)), int(rng.integers(1, 6))
    P = rng.dirichlet(np.ones(S), size=(S, A))
    return {"P": P, "r": rng.normal(size=(S, A)), "T": T, "mu": rng.dirichlet(np.ones(S)),
            "reward_kind": "state_action"}


def _mutations() -> dict[str, Callable[[dict, np.random.Generator], str]]:
    """Defects, each applied to a valid MDP's keyword arguments in place; returns the field
    it damaged (what the error should name)."""
    import scipy.sparse as sp

    def at(a: np.ndarray, rng: np.random.Generator) -> tuple[int, ...]:
        return tuple(int(rng.integers(n)) for n in a.shape)

    def nonfinite(key: str):
        def f(kw, rng):
            a = np.array(kw[key], dtype=float)
            a[at(a, rng)] = [np.nan, np.inf, -np.inf][int(rng.integers(3))]
            kw[key] = a
            return key
        return f

    def neg_prob(kw, rng):  # a negative entry, the row still summing to 1
        P = kw["P"].copy()
        s, a = int(rng.integers(P.shape[0])), int(rng.integers(P.shape[1]))
        e = float(rng.choice([1e-12, 1e-3, 0.5, 10.0]))
        P[s, a] = 0.0
        P[s, a, 0], P[s, a, 1] = -e, 1.0 + e
        kw["P"] = P
        return "P"

    def row_sum(kw, rng):
        P = kw["P"].copy()
        s, a = int(rng.integers(P.shape[0])), int(rng.integers(P.shape[1]))
        P[s, a] *= float(rng.choice([0.0, 0.5, 1 + 1e-6, 1 - 1e-7, 2.0, 1e9]))
        kw["P"] = P
        return "P"

    def complex_(key: str):
        def f(kw, rng):
            a = np.array(kw[key], dtype=complex)
            a[at(a, rng)] += 1j * float(rng.choice([0.0, 1e-9, 1.0]))
            kw[key] = a
            return key
        return f

    def shape_P(kw, rng):
        P = kw["P"]
        S, A = P.shape[:2]
        kw["P"] = [P[:, :, :-1], P[:, 0], P[None], P.reshape(S * A, S), P[:-1],
                   np.transpose(P, (1, 0, 2)) if A != S else P[:, :, None],
                   np.zeros((0, A, 0)), np.zeros((S, 0, S)), np.array(1.0),
                   np.zeros(0)][int(rng.integers(10))]
        return "P"

    def shape_r(kw, rng):
        S, A = kw["P"].shape[:2]
        T = kw["T"]
        valid = {(S,), (S, A), (T, S), (T + 1, S), (T, S, A)}
        shapes = [x for x in [(S + 1,), (S, A + 1), (T + 2, S), (T, S, A + 1), (A, S), (0,),
                              (S, A, 1, 1), (), (T + 1, S, A), (S, S, S)] if x not in valid]
        kw["r"] = rng.normal(size=shapes[int(rng.integers(len(shapes)))])
        return "r"

    def bad_T(kw, rng):
        kw["T"] = [0, -1, 1.5, True, np.nan, "3", None, 2.0, np.float64(3)][
            int(rng.integers(9))]
        return "T"

    def bad_mu(kw, rng):
        mu = kw["mu"]
        S = len(mu)
        kw["mu"] = [mu[:-1], np.append(mu, 0.0), mu * 2, -mu, mu - 1.0 / S,
                    np.full(S, np.nan), mu[None], np.zeros(S)][int(rng.integers(8))]
        return "mu"

    def bad_terminal(kw, rng):
        S = kw["P"].shape[0]
        term = np.zeros(S, dtype=bool)
        term[int(rng.integers(S))] = True
        choice = int(rng.integers(4))
        if choice == 0:  # a terminal state that is not absorbing
            s = int(np.flatnonzero(term)[0])
            if np.allclose(kw["P"][s, :, s], 1.0):
                kw["P"] = kw["P"].copy()
                kw["P"][s, :] = 1.0 / S
        kw["terminal"] = [term, term.astype(int), term[:-1], term.astype(float)][choice]
        return "terminal"

    def non_numeric(kw, rng):
        key = ["P", "r", "mu"][int(rng.integers(3))]
        a = np.array(kw[key], dtype=object)
        a[at(a, rng)] = ["x", None, [1, 2], {}][int(rng.integers(4))]
        kw[key] = a
        return key

    def ragged(kw, rng):
        P = kw["P"]
        kw["P"] = [list(P[0]), list(P[1][:, :-1])] + [list(p) for p in P[2:]]
        return "P"

    def bad_atol(kw, rng):
        kw["atol"] = [-1e-9, np.nan, np.inf, "0", True, 1j][int(rng.integers(6))]
        return "atol"

    def sparse_bad(kw, rng):
        P = kw["P"]
        S, A = P.shape[:2]
        M = P.reshape(S * A, S).copy()
        choice = int(rng.integers(5))
        if choice == 0:
            M[0, 0] = np.nan
        elif choice == 1:
            M[0] = 0.0
            M[0, 0], M[0, 1] = -0.5, 1.5
        elif choice == 2:
            M[0] *= 0.5
        kw["P"] = sp.csr_array(M)
        kw["n_actions"] = [A, A, A, None, A + 1][choice]
        return "P" if choice < 3 else "n_actions"

    def bad_r_terminal(kw, rng):
        S = kw["P"].shape[0]
        kw["r_terminal"] = [np.full(S, np.nan), np.zeros(S + 1), np.zeros((S, 1)),
                            np.zeros(S, dtype=complex) + 1j][int(rng.integers(4))]
        return "r_terminal"

    return {"nan/inf in P": nonfinite("P"), "nan/inf in r": nonfinite("r"),
            "nan/inf in mu": nonfinite("mu"), "negative probability": neg_prob,
            "row sum != 1": row_sum, "complex P": complex_("P"), "complex r": complex_("r"),
            "complex mu": complex_("mu"), "bad shape of P (incl. empty)": shape_P,
            "bad shape of r": shape_r, "bad horizon T": bad_T, "bad mu": bad_mu,
            "bad terminal": bad_terminal, "non-numeric entry": non_numeric,
            "ragged P": ragged, "bad atol": bad_atol, "bad sparse P / n_actions": sparse_bad,
            "bad r_terminal": bad_r_terminal}


def mdp_trials(n: int, rng: np.random.Generator) -> Iterator[Trial]:
    """``n`` malformed MDPs; each must make ``MDP.create`` raise ``ValueError``."""
    import warnings

    from rt.tabular.mdp import MDP

    muts = _mutations()
    names = list(muts)
    for k in range(n):
        kw = _valid_mdp(rng)
        MDP.create(**kw)  # the base is valid
        name = names[k % len(names)] if k < len(names) else names[int(rng.integers(len(names)))]
        field_ = muts[name](kw, rng)
        desc = ", ".join(f"{key}={_describe(v)}" for key, v in kw.items())
        caught: list = []
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                MDP.create(**kw)
        except ValueError as e:
            msg = str(e)
            yield Trial("mdps", name, True, f"{desc}: {msg[:160]}",
                        extra={"named": field_ in msg or (field_ == "n_actions" and "A =" in msg)})
            continue
        except Exception as e:  # noqa: BLE001 - the wrong exception is a finding
            yield Trial("mdps", name, False, f"{desc}: {type(e).__name__}: {str(e)[:200]}")
            continue
        warned = f" (warning: {caught[0].category.__name__}: {caught[0].message})" if caught \
            else ""
        yield Trial("mdps", name, False, f"{desc}: ACCEPTED ({field_} is malformed){warned}")


def _describe(v: Any) -> str:
    import scipy.sparse as sp

    if sp.issparse(v):
        return f"sparse{v.shape}"
    if isinstance(v, np.ndarray):
        if v.size <= 6 and v.dtype != object:
            return np.array2string(v, precision=3, separator=",").replace("\n", "")
        bad = [x for x in v.ravel().tolist() if not isinstance(x, (int, float))
               or not math.isfinite(x)] if v.dtype == object or v.dtype.kind in "fc" else []
        tag = f" with {bad[0]!r}" if bad else ""
        return f"array{v.shape}[{v.dtype}]{tag}"
    if isinstance(v, list):
        return f"ragged list of {len(v)}"
    return repr(v)


# ------------------------------------------------------------------------------ summary
SECTIONS = ("kills", "sigterms", "flips", "truncations", "disk", "fuzz", "mdps", "text")


def summarize(trials: list[Trial]) -> list[dict[str, Any]]:
    """One row per (section, kind): tried, landed, handled, an example (the first trial not
    handled, if any)."""
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for t in trials:
        row = rows.setdefault((t.section, t.kind), {
            "section": t.section, "kind": t.kind, "tried": 0, "landed": 0, "handled": 0,
            "example": t.detail, "command": t.commands[0] if t.commands else "", "bad": False})
        row["tried"] += 1
        row["landed"] += t.landed
        row["handled"] += t.handled and t.landed
        if t.landed and not t.handled and not row["bad"]:
            row.update(example=("" if t.section == "text" else "NOT HANDLED: ") + t.detail,
                       bad=True,
                       command=t.commands[0] if t.commands else "")
    order = {s: i for i, s in enumerate(SECTIONS)}
    return sorted(rows.values(), key=lambda r: (order.get(r["section"], 99), r["kind"]))


def landing(where: str | None) -> str:
    """The kind of moment a signal landed at, from the pause's description."""
    where = where or ""
    for prefix, name in (("inside the write", "mid-write (temporary file half written)"),
                         ("before the rename", "temporary file complete, before its rename"),
                         ("just after the rename", "just after a rename"),
                         ("after env step", "after an env step"),
                         ("in the final evaluation", "in the final evaluation"),
                         ("after ", "at a random time")):
        if where.startswith(prefix):
            return name
    return where or "?"


def landing_rows(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Signals of the kill / SIGTERM trials by where they landed (and the file being
    written): how many, in how many trials, how many of those trials were handled."""
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for t in trials:
        if t["section"] not in ("kills", "sigterms"):
            continue
        seen = set()
        for e in t["extra"].get("events", []):
            if not e.get("landed"):
                continue
            spec = e.get("spec") or {}
            what = landing(e.get("where"))
            if spec.get("at") == "write":
                what += f": {spec['file']}"
            row = rows.setdefault((t["section"], what), {
                "section": t["section"], "where": what, "signals": 0, "trials": 0,
                "handled": 0, "tmp_seen": 0})
            row["signals"] += 1
            row["tmp_seen"] += bool(e.get("tmp_existed"))
            if what not in seen:
                seen.add(what)
                row["trials"] += 1
                row["handled"] += bool(t["handled"])
    return sorted(rows.values(), key=lambda r: (r["section"], r["where"]))


def landing_table(rows: list[dict[str, Any]]) -> str:
    """:func:`landing_rows` as a Markdown table."""
    lines = ["| section | signal landed | signals | temp file seen | trials | trials handled |",
             "|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['section']} | {r['where']} | {r['signals']} | {r['tmp_seen']} | "
                     f"{r['trials']} | {r['handled']} |")
    return "\n".join(lines)


def table(rows: list[dict[str, Any]]) -> str:
    """The summary as a Markdown table."""
    lines = ["| section | kind | tried | landed | handled | example |",
             "|---|---|---:|---:|---:|---|"]
    for r in rows:
        ex = r["example"].replace("|", "\\|")
        lines.append(f"| {r['section']} | {r['kind']} | {r['tried']} | {r['landed']} | "
                     f"{r['handled']} | {ex[:180]} |")
    return "\n".join(lines)


def totals(trials: list[Trial]) -> dict[str, dict[str, int]]:
    """Per section: tried, landed, handled, not handled (landed but not handled)."""
    out: dict[str, dict[str, int]] = {}
    for t in trials:
        d = out.setdefault(t.section, {"tried": 0, "landed": 0, "handled": 0, "not_handled": 0})
        d["tried"] += 1
        d["landed"] += t.landed
        d["handled"] += t.handled and t.landed
        d["not_handled"] += (not t.handled) and t.landed
    kills = [t for t in trials if t.section in ("kills", "sigterms")]
    for name in ("kills", "sigterms"):
        if name in out:
            ks = [t for t in kills if t.section == name]
            out[name]["signals"] = sum(t.extra.get("kills", 0) for t in ks)
            out[name]["inside_write"] = sum(t.extra.get("inside_write", 0) for t in ks)
    return out


# ------------------------------------------------------------------------------ main
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The script's options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.add_argument("--kills", type=int, default=3, help="SIGKILL trials (1-3 kills each)")
    p.add_argument("--sigterms", type=int, default=1, help="SIGTERM trials (1-3 each)")
    p.add_argument("--max-kills", type=int, default=3, help="most kills (signals) per trial")
    p.add_argument("--flips", type=int, default=50, help="single-bit flips of .pt files")
    p.add_argument("--truncations", type=int, default=12, help="truncated .pt files")
    p.add_argument("--disk", type=int, default=2, help="runs under ulimit -f")
    p.add_argument("--fuzz", type=int, default=40, help="fuzzed rt deep train options")
    p.add_argument("--mdps", type=int, default=300, help="malformed tabular MDPs")
    p.add_argument("--text-flips", type=int, default=9,
                   help="flips in config.json / evals.csv / final.json (informational)")
    p.add_argument("--no-end-to-end", action="store_true",
                   help="skip the --resume on a flipped checkpoint (saves 3 runs)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    p.add_argument("--out", type=Path, default=None,
                   help="working folder (default: a new temporary folder); kept")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.add_argument("--report", type=Path, default=None, metavar="SUMMARY_JSON",
                   help="print the tables of an earlier run's summary.json, run nothing")
    p.add_argument("--write-first", action="store_true",
                   help="the first kill of the first trial lands inside a checkpoint.pt write")
    return p.parse_args(argv)


def run(args: argparse.Namespace, argv: list[str] | None = None,
        ) -> tuple[list[Trial], dict[str, Any]]:
    """Run every section; returns the trials and the summary (also written to ``--out``).

    ``argv``: the script's arguments, recorded as the command in the summary.
    """
    import torch
    from tqdm import tqdm

    torch.set_num_threads(1)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="rt-faults-"))
    out.mkdir(parents=True, exist_ok=True)
    for name in ("reference", *SECTIONS):
        if (out / name).exists():
            shutil.rmtree(out / name)
    rng = {s: np.random.default_rng([args.seed, i]) for i, s in enumerate(SECTIONS)}
    total = (1 + args.kills + args.sigterms + args.flips + (not args.no_end_to_end)
             + args.truncations + args.disk + args.fuzz + args.mdps + args.text_flips)
    bar = tqdm(total=total, disable=args.no_progress, unit="fault", dynamic_ncols=True)
    trials: list[Trial] = []

    def add(t: Trial) -> None:
        trials.append(t)
        bar.set_postfix(section=t.section, unhandled=sum(
            (not x.handled) and x.landed and x.section != "text" for x in trials))
        bar.update(1)

    t0 = time.perf_counter()
    bar.set_description("reference")
    ref = make_reference(out)
    bar.update(1)
    bar.set_description("kills")
    for i in range(args.kills):
        add(kill_trial(i, rng["kills"], ref, out, signal.SIGKILL,
                       force_write=args.write_first and i == 0, max_kills=args.max_kills))
    bar.set_description("sigterms")
    for i in range(args.sigterms):
        add(kill_trial(i, rng["sigterms"], ref, out, signal.SIGTERM, max_kills=args.max_kills))
    bar.set_description("flips")
    for t in flip_trials(args.flips, rng["flips"], ref, out):
        add(t)
    if not args.no_end_to_end:
        add(flip_end_to_end(rng["flips"], ref, out))
    bar.set_description("truncations")
    for t in truncation_trials(args.truncations, rng["truncations"], ref, out):
        add(t)
    bar.set_description("disk")
    for i in range(args.disk):
        add(disk_trial(i, rng["disk"], ref, out))
    bar.set_description("fuzz")
    for t in fuzz_trials(args.fuzz, rng["fuzz"], out):
        add(t)
    bar.set_description("mdps")
    for t in mdp_trials(args.mdps, rng["mdps"]):
        add(t)
    bar.set_description("text")
    for t in text_trials(args.text_flips, rng["text"], ref, out):
        add(t)
    bar.close()

    rows = summarize(trials)
    tot = totals(trials)
    unhandled = [t for t in trials if t.landed and not t.handled and t.section != "text"]
    words = sys.argv[1:] if argv is None else argv
    summary = {"command": shlex.join(["python", "benchmarks/faults.py", *words]),
               "seed": args.seed, "out": str(out),
               "seconds": round(time.perf_counter() - t0, 1), "reference": ref.command,
               "reference_seconds": round(ref.wall, 2), "totals": tot, "rows": rows,
               "sources_changed": changed_sources(ref.sources),
               "unhandled": [t.__dict__ for t in unhandled],
               "trials": [t.__dict__ for t in trials]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    (out / "summary.md").write_text(table(rows) + "\n\n"
                                    + landing_table(landing_rows(summary["trials"])) + "\n")
    return trials, summary


def main(argv: list[str] | None = None) -> int:
    """Run, print the summary table; 0 if every fault was handled, else 1.

    With ``--report SUMMARY_JSON`` print the tables of an earlier run instead.
    """
    args = parse_args(argv)
    if args.report:
        summary = json.loads(Path(args.report).read_text())
    else:
        _, summary = run(args, argv)
    print(f"command: {summary['command']}")
    print(f"reference: {summary['reference']} ({summary['reference_seconds']} s)")
    print(table(summary["rows"]))
    print()
    print(landing_table(landing_rows(summary["trials"])))
    print()
    for name, d in summary["totals"].items():
        extra = "".join(f", {k} {v}" for k, v in d.items()
                        if k not in ("tried", "landed", "handled", "not_handled"))
        note = " (informational)" if name == "text" else ""
        print(f"{name}: {d['handled']}/{d['landed']} handled ({d['tried']} tried{extra}){note}")
    print(f"{summary['seconds']} s; every trial with its commands: {summary['out']}/summary.json")
    if summary.get("sources_changed"):
        print("WARNING: sources changed while the study ran (another editor?): "
              f"{', '.join(summary['sources_changed'])}; a result that differs may be due "
              "to that (it is then marked)")
    bad = summary["unhandled"]
    for t in bad:
        print(f"NOT HANDLED [{t['section']}] {t['kind']}: {t['detail']}")
        for c in t["commands"]:
            print(f"    {c}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
