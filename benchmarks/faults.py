"""Fault injection into rt deep train, sweep and report: nothing lost, nothing silently wrong.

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
    Single-bit flips at random offsets (a tenth of them in the first 64 bytes: the zip's
    first header) of the reference's ``checkpoint.pt`` and ``best_actor.pt``; each must
    make :func:`rt.deep.checkpoints.load` raise :class:`rt.deep.checkpoints.CheckpointError`
    naming the file, or load exactly the reference's content (a flip in bytes of the zip that
    hold no content: its CRC fields, padding, the serialization id). Once end to end: ``--resume``
    on a flipped checkpoint of an unfinished run must exit 2 with one ``rt: error:`` line
    naming the way out (``mv checkpoint.prev.pt checkpoint.pt``), and following it must
    finish identically; or, where the flip held no content, finish identically at once.
``truncations`` (``--truncations``)
    ``.pt`` files cut to 0, 1, the zip's first header's edges, ``len - 22`` (the zip's end
    record), ``len - 1`` and random lengths; each must raise ``CheckpointError``.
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

The study part (``--parts study``; ``--parts run,study`` for both) does the same to ``rt
deep sweep`` and ``rt deep report`` on tiny sweeps of the puddle (:data:`STUDIES`: study A
is td3 and rt at gamma 0.9, 2 runs trained 2 at a time; B and C are other studies of one
run each), all started as ``python -m rt.cli deep sweep ...`` child processes (the ``rt``
program). ``--trials`` sets the number of kill trials of each kind; the other counts follow
from it unless given:

``study-kills`` (``--trials`` each)
    ``kill -9`` of the sweep after a random delay (up to the whole uninterrupted sweep,
    its closing table included), or of one of its ``rt deep train`` children after a
    random delay within a run; 1 or 2 kills per trial (the second hits the first rerun).
    Then the same command again until it exits 0 (an exit 3, "skipped: another process is
    training it", is answered by waiting for those trainings and running it again). Every
    run's ``evals.csv`` and ``final.json`` must equal those of the uninterrupted sweep
    (bytes), no training may outlive its killed sweep by 90 s, no temporary file stay.
``study-concurrent`` (``--concurrent-trials`` of each pair)
    Two sweeps started at once (0-1.5 s apart, in random order) on one ``--out``: the same
    study twice; two studies with other fixed options and other folders (A and B); two
    studies with one folder name in common (A and C). No run may be trained by both at
    once (from their ``start`` / ``done`` lines), each must exit 0, or 3 with ``skip``
    lines, or 2 with one line; then each study's command again until it exits 0 (C after
    A: refused naming the folder). Every finished run equals its study's reference,
    ``study.json`` lists each run under the study whose fixed options its ``config.json``
    holds, and ``rt deep report <out>`` counts every finished run.
``study-files`` (``--file-trials``)
    ``study.json``, a run's ``final.json`` or ``evals.csv`` (by turns) of a copy of study
    A's finished folder truncated, emptied, bit-flipped, replaced by random bytes, a value
    set to a wrong JSON type ([], {}, null, a string, a bool), a huge number (``1e400``, a
    401-digit integer), NaN / Infinity, or a key (column) removed; then ``rt deep sweep
    --dry-run``, ``rt deep report`` and ``rt deep sweep`` on it (in one worker process
    running ``rt.cli.console_main``). Each must exit 2 with one ``rt: error:`` line naming
    the file, or give exactly what it gives on the undamaged copy; a dry run writes
    nothing. A damage that leaves a valid file (a digit flipped, a row or an optional key
    gone) is undetectable without a checksum: counted apart, informational.
``study-toml`` (``--toml-trials``)
    Random study files that are valid TOML (a small valid study with 0-3 mutations: any
    key, any TOML type, unicode, control characters, huge and non-finite numbers, nested
    tables, arrays nested up to 3000 deep, integers of 5001 digits) given to ``rt deep
    sweep --study F --dry-run --out O``: a plan or one ``rt: error:`` line with exit 2,
    no traceback, nothing written under ``O`` or the working folder.

Recovery after a kill (what ``docs/reliability.md`` tells the user): run the same command
with ``--resume``; if it answers ``no checkpoint.pt`` (killed before the first
checkpoint: nothing worth keeping) run it with ``--overwrite``; if the folder is not a run
folder yet (killed before ``config.json`` was written) run it as it was.

Usage::

    python benchmarks/faults.py                      # default budget, a few minutes
    python benchmarks/faults.py --kills 20 --sigterms 6 --flips 200 --truncations 50 \\
        --disk 6 --fuzz 200 --mdps 2000 --text-flips 30 --seed 0 --out /tmp/rt-faults
    python benchmarks/faults.py --report /tmp/rt-faults/summary.json   # its tables again
    python benchmarks/faults.py --parts study --trials 3 --seed 0      # the study part

Prints a summary table (also ``summary.md`` and, with every trial and its commands,
``summary.json`` in ``--out``) and exits 1 if any fault was not handled.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import itertools  # noqa: E402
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
from collections.abc import Callable, Iterator, Sequence  # noqa: E402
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
                 "last_actor.pt": 0.05, "evals.csv": 0.1, "timing.json": 0.02,
                 "learning_curve.png": 0.05, "final.json": 0.1,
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
import rt.deep.atomic as atomic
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
atomic.open = hooked_open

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
    real_wba = atomic.write_bytes_atomic
    def logged(path, data, **kw):
        with real_open(spec["log"], "a") as f:
            f.write(json.dumps([Path(path).name, len(data), state["step"]]) + "\n")
        return real_wba(path, data, **kw)
    atomic.write_bytes_atomic = logged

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
    from rt.deep.config import TrainConfig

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

def _timeless(state: dict) -> dict:
    """A checkpoint without its wall-clock seconds (``train_seconds``: how long, not what)."""
    return {k: v for k, v in state.items() if k != "train_seconds"}


def _compare(run_dir: Path, ref: Reference) -> str | None:
    from rt.deep import checkpoints, runs

    run_dir = Path(run_dir)
    if not (run_dir / runs.FINAL).exists():
        return "final.json missing: the run did not finish"
    if (run_dir / runs.EVALS).read_bytes() != ref.evals:
        return "evals.csv differs from the reference"
    if (run_dir / runs.FINAL).read_bytes() != ref.final:
        return "final.json differs from the reference"
    d = same(_timeless(checkpoints.load(run_dir / runs.CHECKPOINT)), _timeless(ref.state),
             "checkpoint")
    d = d or same(checkpoints.load(run_dir / runs.BEST), ref.best, "best_actor")
    if d:
        return f"final state differs: {d}"
    left = tmp_files(run_dir)
    if left:
        return f"temporary files left: {left}"
    return None


# ------------------------------------------------------------------------------ reference
def make_reference(out: Path) -> Reference:
    """Run the tiny run uninterrupted (through the wrapper, logging its writes)."""
    from rt.deep import checkpoints, runs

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
                     (run_dir / runs.FINAL).read_bytes(),
                     checkpoints.load(run_dir / runs.CHECKPOINT),
                     checkpoints.load(run_dir / runs.BEST), wall, writes, shown(rt_command(argv)),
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
    from rt.deep import checkpoints, runs

    try:
        return int(checkpoints.load(Path(run_dir) / runs.CHECKPOINT)["step"])
    except (checkpoints.CheckpointError, KeyError):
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
    from rt.deep import checkpoints, runs

    d = out / "flips"
    d.mkdir(parents=True, exist_ok=True)
    content = {name: checkpoints.load(ref.run_dir / name) for name in (runs.CHECKPOINT, runs.BEST)}
    for k in range(n):
        name = runs.CHECKPOINT if rng.random() < 0.75 else runs.BEST
        data = (ref.run_dir / name).read_bytes()
        pos = int(rng.integers(HEAD)) if rng.random() < 0.1 else int(rng.integers(len(data)))
        bit = int(rng.integers(8))
        bad = bytearray(data)
        bad[pos] ^= 1 << bit
        yield load_trial("flips", d / name, bytes(bad), f"{name}: bit {bit} of byte {pos}",
                         same_as=content[name])
        if k == n - 1:
            (d / name).unlink(missing_ok=True)


#: The first bytes of a ``.pt`` file that flips and truncations aim at (the zip's first
#: local header and the start of its first record's name).
HEAD = 64


def load_trial(section: str, path: Path, data: bytes, what: str,
               same_as: dict | None = None) -> Trial:
    """Write ``data`` to ``path`` and check that :func:`rt.deep.checkpoints.load` refuses it, or,
    with ``same_as``, loads exactly that content (:func:`rt.deep.checkpoints.content_digest`)."""
    from rt.deep import checkpoints

    path.write_bytes(data)
    cmd = f"python -c 'from rt.deep import runs; checkpoints.load(\"{path}\")'"
    try:
        loaded = checkpoints.load(path)
    except checkpoints.CheckpointError as e:
        msg = str(e)
        ok = str(path) in msg and "\n" not in msg
        return Trial(section, path.name, ok, what if ok else f"{what}: message {msg!r}", [cmd])
    except Exception as e:  # noqa: BLE001 - any other exception is a finding
        return Trial(section, path.name, False, f"{what}: {type(e).__name__}: {e}", [cmd])
    if same_as is not None and _same_content(loaded, same_as):
        return Trial(section, path.name, True,
                     f"{what}: loaded the same content (the byte holds none)", [cmd])
    return Trial(section, path.name, False, f"{what}: loaded without error"
                 + ("" if same_as is None else ", with other content"), [cmd])


def _same_content(a: object, b: object) -> bool:
    from rt.deep import checkpoints

    try:
        return checkpoints.content_digest(a) == checkpoints.content_digest(b)
    except TypeError:
        return False


def truncation_trials(n: int, rng: np.random.Generator, ref: Reference,
                      out: Path) -> Iterator[Trial]:
    """``n`` truncations (0, 1, the zip's first header's edges, its end record, len - 1,
    then random lengths)."""
    from rt.deep import runs

    d = out / "truncations"
    d.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        name = runs.CHECKPOINT if k % 4 != 3 else runs.BEST
        data = (ref.run_dir / name).read_bytes()
        fixed = [0, len(data) - 1, 1, 3, 4, 30, HEAD, len(data) - 22]
        cut = fixed[k] if k < len(fixed) else int(rng.integers(len(data)))
        yield load_trial("truncations", d / name, data[:cut],
                         f"{name} cut to {cut} of {len(data)} bytes")
    shutil.rmtree(d, ignore_errors=True)


def flip_end_to_end(rng: np.random.Generator, ref: Reference, out: Path) -> Trial:
    """``--resume`` on a flipped checkpoint of an unfinished run, then the way out it names."""
    from rt.deep import checkpoints, runs

    run_dir = out / "flips" / "end-to-end"
    marker = out / "flips" / "end-to-end.marker"
    step = int(rng.integers(4, TINY["total_steps"] // 50)) * 50 + 25
    ev = kill_once(train_argv(run_dir), {"at": "step", "after_step": step,
                                         "marker": str(marker)}, signal.SIGKILL, ref)
    path = run_dir / runs.CHECKPOINT
    clean = path.read_bytes()
    for _ in range(100):  # a flip that damages content (some zip bytes hold none: flips)
        data = bytearray(clean)
        pos = int(rng.integers(len(data)))
        data[pos] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(data))
        try:
            checkpoints.load(path)
        except checkpoints.CheckpointError:
            break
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
    from rt.deep import run_files, runs
    from rt.deep.config import TrainConfig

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
                run_files.check_resumable(d, cfg, ignore=("run_dir", "resume", "overwrite",
                                                          "progress"))
                payload = json.loads((d / name).read_text())
                orig = json.loads((ref.run_dir / name).read_text())
                changed = [k for k in payload if payload[k] != orig.get(k)]
                outcome = ("accepted: --resume goes ahead, the recorded "
                           f"{'/'.join(changed) or 'nothing'} changed silently")
                ok = "config" not in changed
                kind = "accepted (metadata)" if changed else "accepted (no change)"
            elif name == runs.EVALS:
                rows = run_files.read_evals(d)
                ref_rows = run_files.read_evals(ref.run_dir)
                ok = same(rows, ref_rows) is None
                outcome = "reads the same" if ok else "reads without error, other values"
                kind = "same" if ok else "silently wrong"
            else:
                ok = run_files.read_json(d / name) == run_files.read_json(ref.run_dir / name)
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
    from rt.deep import checkpoints, runs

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
            step = int(checkpoints.load(run_dir / runs.CHECKPOINT)["step"])
        except checkpoints.CheckpointError as e:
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


# ------------------------------------------------------------------------------ studies
#: ``rt deep train`` options of every run of the study part (``tests/test_sweep.py``'s
#: ``TRAIN_ARGS`` with a checkpoint every 100 steps): 400 steps, evaluations at 200 and 400.
STUDY_TRAIN_ARGS = (
    "--env rt/ContinuousPuddle-v0 --total-steps 400 --start-steps 100 --hidden 16 16 "
    "--batch-size 32 --eval-every 200 --eval-episodes 2 --final-episodes 2 --tweak-every 4 "
    "--tweak-segments 8 --tweak-max-len 10 --tweak-pairs 64 --tweak-hidden 16 "
    "--tweak-warmup 200 --checkpoint-every 100")
#: The studies of the study part. ``A``: td3 and rt at gamma 0.9, seed 0 (2 runs, trained
#: 2 at a time); ``B``: another study (other fixed batch size) at gamma 0.8 (1 run, its own
#: folder name); ``C``: another study (other fixed batch size) whose one run has the folder
#: name of A's td3 run.
STUDIES: dict[str, dict[str, Any]] = {
    "A": {"grid": ("method=td3,rt", "gamma=0.9"), "train_args": STUDY_TRAIN_ARGS},
    "B": {"grid": ("method=td3", "gamma=0.8"),
          "train_args": STUDY_TRAIN_ARGS.replace("--batch-size 32", "--batch-size 16")},
    "C": {"grid": ("method=td3", "gamma=0.9"),
          "train_args": STUDY_TRAIN_ARGS.replace("--batch-size 32", "--batch-size 16")},
}
#: The study sections (``--parts study``), in the order they run.
STUDY_SECTIONS = ("study-kills", "study-concurrent", "study-files", "study-toml")
#: ``rt deep report`` options of the study part (few resamples: the numbers are compared,
#: not read).
REPORT_ARGS = ("--bootstrap", "100", "--curve-bootstrap", "100")

#: Run as ``python -c STUDY_WORKER``: reads one JSON job per stdin line (``argv``, ``cwd``,
#: ``timeout``), runs ``rt.cli.console_main`` on it in ``cwd`` (stdout and stderr captured,
#: SystemExit caught, an alarm after ``timeout`` s) and writes one JSON line: exit code,
#: stdout, stderr (a traceback when anything but SystemExit escaped ``console_main``).
STUDY_WORKER = r'''
import contextlib, io, json, os, resource, signal, sys, traceback
resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30))
import torch
torch.set_num_threads(1)
import matplotlib
matplotlib.use("Agg")
from rt.cli import console_main
class Timeout(BaseException):
    pass
def alarm(*a):
    raise Timeout()
signal.signal(signal.SIGALRM, alarm)
out = sys.stdout
print(json.dumps({"ready": True}), file=out, flush=True)
for line in sys.stdin:
    job = json.loads(line)
    os.chdir(job["cwd"])
    so, se = io.StringIO(), io.StringIO()
    signal.alarm(int(job.get("timeout", 120)))
    try:
        with contextlib.redirect_stderr(se), contextlib.redirect_stdout(so):
            try:
                rc = console_main(job["argv"])
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else 1
            except Timeout:
                rc = "timeout"
            except BaseException as e:
                traceback.print_exc()
                rc = "exception " + type(e).__name__
    finally:
        signal.alarm(0)
    print(json.dumps({"rc": rc, "stdout": so.getvalue()[-30000:],
                      "stderr": se.getvalue()[-6000:]}), file=out, flush=True)
'''


class StudyWorker:
    """One process running ``console_main`` on jobs of :data:`STUDY_WORKER` (restarted if
    it dies)."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None

    def run(self, argv: list[str], cwd: Path, timeout: int = 120) -> dict:
        """``rt ARGV`` in ``cwd``: ``{"rc", "stdout", "stderr"}``."""
        if self.proc is None or self.proc.poll() is not None:
            self.proc = subprocess.Popen([sys.executable, "-c", STUDY_WORKER], cwd=ROOT,
                                         env=child_env(), stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, text=True)
            json.loads(self.proc.stdout.readline())
        self.proc.stdin.write(json.dumps({"argv": argv, "cwd": str(cwd),
                                          "timeout": timeout}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            rc = self.proc.wait()
            self.proc = None
            return {"rc": f"worker died ({rc})", "stdout": "", "stderr": ""}
        return json.loads(line)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.stdin.close()
            self.proc.wait(timeout=60)
            self.proc = None


def sweep_argv(name: str, out: Path, *extra: str) -> list[str]:
    """``deep sweep`` arguments of study ``name`` (:data:`STUDIES`) in ``out``."""
    s = STUDIES[name]
    return ["deep", "sweep", "--grid", *s["grid"], "--seeds", "0", "--jobs", "2",
            f"--train-args={s['train_args']}", f"--out={out}", *extra]


class SweepProcess:
    """A ``rt deep sweep`` child process; its output lines are read as they come, each
    stdout line with the time it came (seconds since ``t0``)."""

    def __init__(self, argv: list[str], t0: float | None = None) -> None:
        import threading

        self.cmd = rt_command(argv)
        self.t0 = time.monotonic() if t0 is None else t0
        self.proc = subprocess.Popen(self.cmd, cwd=ROOT, env=child_env(),
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.out: list[tuple[float, str]] = []
        self.err: list[str] = []
        self._threads = [threading.Thread(target=self._read, args=(s, k), daemon=True)
                         for s, k in ((self.proc.stdout, True), (self.proc.stderr, False))]
        for t in self._threads:
            t.start()

    def _read(self, stream, stamped: bool) -> None:
        for line in stream:
            if stamped:
                self.out.append((time.monotonic() - self.t0, line.rstrip("\n")))
            else:
                self.err.append(line.rstrip("\n"))

    def wait(self, timeout: float = 600.0) -> int:
        """Wait for the end (killed after ``timeout`` s); the exit code."""
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        for t in self._threads:
            t.join(timeout=10)
        return rc

    @property
    def stdout(self) -> str:
        return "\n".join(line for _, line in self.out)

    @property
    def stderr(self) -> str:
        return "\n".join(self.err)


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _ppid(pid: int) -> int:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return -1
    return int(stat.rsplit(")", 1)[1].split()[1])


def trainers(out: Path, parent: int | None = None) -> list[int]:
    """Live processes training a run under ``out`` (``rt deep train ... --run-dir <out>/...``;
    only children of ``parent`` if given)."""
    prefix = str(out) + "/"
    found = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        cmd = _cmdline(int(p.name))
        if "train" in cmd and "--run-dir" in cmd and any(a.startswith(prefix) for a in cmd):
            if parent is None or _ppid(int(p.name)) == parent:
                found.append(int(p.name))
    return sorted(found)


def wait_trainers_gone(out: Path, timeout: float = 90.0) -> list[int]:
    """Wait until no process trains a run under ``out``; the pids still there after
    ``timeout`` s (orphans: then SIGKILLed, so that the trial can go on)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        left = trainers(out)
        if not left:
            return []
        time.sleep(0.2)
    left = trainers(out)
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return left


def _run_dir_of(pid: int) -> str:
    cmd = _cmdline(pid)
    return Path(cmd[cmd.index("--run-dir") + 1]).name if "--run-dir" in cmd else "?"


def run_states(out: Path) -> dict[str, str]:
    """Each run folder under ``out``: ``final`` / ``checkpoint`` / ``started`` / ``empty``."""
    from rt.deep import runs

    states = {}
    for d in sorted(p for p in Path(out).iterdir() if p.is_dir() and p.name not in
                    ("logs", "report")) if Path(out).exists() else []:
        states[d.name] = ("final" if (d / runs.FINAL).exists() else "checkpoint"
                          if (d / runs.CHECKPOINT).exists() else "started"
                          if (d / runs.CONFIG).exists() else "empty")
    return states


@dataclass
class StudyReference:
    """The uninterrupted sweeps of :data:`STUDIES` (each in its own folder)."""

    out: Path
    files: dict[tuple[str, str], tuple[bytes, bytes]]  # (study, run) -> evals.csv, final.json
    runs: dict[str, list[str]]  # study -> its run names
    wall: float  # seconds of study A's sweep
    run_wall: float  # seconds of its longest run
    commands: list[str]


def make_study_reference(out: Path) -> StudyReference:
    """Sweep study A (2 runs, 2 at a time), then B and C at the same time, each
    uninterrupted in ``out/ref-<name>``."""
    from rt.deep import runs

    files, names, commands = {}, {}, []
    t0 = time.monotonic()
    a = SweepProcess(sweep_argv("A", out / "ref-A"))
    if a.wait() != 0:
        raise RuntimeError(f"the reference sweep failed:\n{a.stdout}\n{a.stderr}")
    wall = time.monotonic() - t0
    run_wall = max([float(m.group(1)) for m in
                    re.finditer(r"^done +\S+ in (\d+) s", a.stdout, re.M)] or [wall])
    procs = {n: SweepProcess(sweep_argv(n, out / f"ref-{n}")) for n in ("B", "C")}
    for n, p in procs.items():
        if p.wait() != 0:
            raise RuntimeError(f"the reference sweep {n} failed:\n{p.stdout}\n{p.stderr}")
    for n, p in (("A", a), *procs.items()):
        commands.append(shown(p.cmd))
        d = out / f"ref-{n}"
        names[n] = sorted(k for k, v in run_states(d).items() if v == "final")
        for name in names[n]:
            files[(n, name)] = ((d / name / runs.EVALS).read_bytes(),
                                (d / name / runs.FINAL).read_bytes())
    return StudyReference(out, files, names, wall, run_wall, commands)


def compare_study(d: Path, ref: StudyReference, study_name: str,
                  only: Sequence[str] | None = None) -> list[str]:
    """What differs between the runs of ``study_name`` in ``d`` and the reference (bytes of
    ``evals.csv`` and ``final.json``), and temporary files left in ``d`` or its runs."""
    from rt.deep import runs

    problems = []
    for name in ref.runs[study_name] if only is None else only:
        evals, final = ref.files[(study_name, name)]
        run_dir = d / name
        if not (run_dir / runs.FINAL).exists():
            problems.append(f"{name}: not finished")
        elif (run_dir / runs.EVALS).read_bytes() != evals:
            problems.append(f"{name}: evals.csv differs from the reference")
        elif (run_dir / runs.FINAL).read_bytes() != final:
            problems.append(f"{name}: final.json differs from the reference")
        left = tmp_files(run_dir)
        if left:
            problems.append(f"{name}: temporary files left: {left}")
    left = tmp_files(d)
    if left:
        problems.append(f"temporary files left in the study folder: {left}")
    return problems


def _plan_line(stdout: str) -> tuple[int, int, int] | None:
    """(done, to resume, new) of a sweep's first line."""
    m = re.search(r"\((\d+) done, (\d+) to resume, (\d+) new\)", stdout)
    return tuple(int(x) for x in m.groups()) if m else None  # type: ignore[return-value]


def _tracebacks(*texts: str) -> int:
    return sum(t.count("Traceback (most recent call last)") for t in texts)


def rerun_until_done(d: Path, argv: list[str], attempts: int = 4
                     ) -> tuple[int, list[dict[str, Any]]]:
    """The documented recovery of a sweep: the same command again until it exits 0 (after an
    exit 3, "skipped: another process is training it", once the trainings under ``d`` have
    stopped; after an exit 1, a run failed, at once), at most ``attempts`` times; an exit 2
    (refused) ends it. Returns the last exit code and each attempt's record."""
    records = []
    rc = -1
    for _ in range(attempts):
        wait_trainers_gone(d)
        before = run_states(d)
        p = SweepProcess(argv)
        rc = p.wait()
        records.append({"command": shown(p.cmd), "rc": rc, "plan": _plan_line(p.stdout),
                        "finished_before": sum(v == "final" for v in before.values()),
                        "stdout": p.stdout[-3000:], "stderr": p.stderr[-3000:],
                        "tracebacks": _tracebacks(p.stdout, p.stderr)})
        if rc not in (1, 3):
            break
    return rc, records


def sweep_kill_trial(i: int, rng: np.random.Generator, ref: StudyReference, out: Path,
                     target: str) -> Trial:
    """Sweep study A and SIGKILL it (``target="sweep"``: the sweep process; ``"worker"``:
    one of its ``rt deep train`` children) at a random point, 1 or 2 times (the second
    kill hits the first rerun), then rerun the same command until it exits 0 and compare
    every run with the reference.

    Detected: after a kill of the sweep its trainings stop by themselves (SIGTERM from the
    dying parent: they checkpoint), and the rerun's plan counts as done exactly the runs
    that had finished; after a kill of a training the sweep exits 1 naming the run
    (``FAILED <run> (exit -9)``). Recovered: the reruns end with exit 0, every run finished.
    """
    kind = "kill -9 of the sweep" if target == "sweep" else "kill -9 of a training worker"
    d = out / f"kill-{target}" / f"t{i:03d}"
    shutil.rmtree(d, ignore_errors=True)
    argv = sweep_argv("A", d)
    n = int(rng.integers(1, 3))
    events: list[dict[str, Any]] = []
    problems: list[str] = []
    detected: list[bool] = []
    commands: list[str] = []
    tracebacks = 0
    for _ in range(n):
        if run_states(d) and all(v == "final" for v in run_states(d).values()):
            break
        wait_trainers_gone(d)
        p = SweepProcess(argv)
        commands.append(shown(p.cmd))
        ev: dict[str, Any] = {"landed": False}
        if target == "sweep":
            delay = float(rng.uniform(0.05, 1.05)) * ref.wall
            try:
                p.proc.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                ev.update(landed=True, where=f"after {delay:.1f} s", states=run_states(d),
                          trainers=[_run_dir_of(k) for k in trainers(d, p.proc.pid)])
                p.proc.kill()
            ev["rc"] = p.wait()
            if ev["landed"]:
                orphans = wait_trainers_gone(d)
                if orphans:
                    problems.append(f"trainings {orphans} outlived the killed sweep by 90 s")
                ev["states_after"] = run_states(d)
        else:
            t_start = time.monotonic()
            kids: list[int] = []
            while time.monotonic() - t_start < 120 and p.proc.poll() is None:
                kids = trainers(d, p.proc.pid)
                if kids:
                    break
                time.sleep(0.05)
            if kids:
                time.sleep(0.5)  # the sweep starts its --jobs trainings one after the other
                kids = trainers(d, p.proc.pid) or kids
                victim = kids[int(rng.integers(len(kids)))]
                delay = float(rng.uniform(0.0, 0.75)) * ref.run_wall
                time.sleep(delay)
                if victim in trainers(d, p.proc.pid):
                    name = _run_dir_of(victim)
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(victim, signal.SIGKILL)
                    ev.update(landed=True, where=f"{name}, {delay:.1f} s after it started",
                              run=name)
            ev["rc"] = p.wait()
            if ev["landed"]:
                failed = f"FAILED {ev['run']} (exit -9)" in p.stdout
                detected.append(ev["rc"] == 1 and failed)
                if not failed:
                    problems.append(f"the sweep did not name the killed run {ev['run']}: exit "
                                    f"{ev['rc']}, {p.stdout[-300:]!r}")
        ev.update(stdout=p.stdout[-2000:], stderr=p.stderr[-2000:])
        tracebacks += _tracebacks(p.stdout, p.stderr)
        events.append(ev)
    rc, records = rerun_until_done(d, argv)
    commands += [r["command"] for r in records]
    tracebacks += sum(r["tracebacks"] for r in records)
    if target == "sweep" and any(e["landed"] for e in events):
        plan = records[0]["plan"]
        detected.append(plan is not None and plan[0] == records[0]["finished_before"])
        if not detected[-1]:
            problems.append(f"the rerun planned {plan} (done, resume, new) with "
                            f"{records[0]['finished_before']} runs finished")
    recovered = rc == 0
    if not recovered:
        problems.append(f"the reruns ended with exit {rc}: {records[-1]['stderr'][-300:]!r}")
    diff = compare_study(d, ref, "A")
    problems += diff
    if tracebacks:
        problems.append(f"{tracebacks} traceback(s)")
    landed = [e for e in events if e["landed"]]
    ok = not problems
    if ok:
        shutil.rmtree(d, ignore_errors=True)
    where = "; ".join(e["where"] for e in landed) or "the sweep ended before the kill"
    return Trial("study-kills", kind, ok, "; ".join(problems) or where, commands,
                 landed=bool(landed),
                 extra={"events": events, "reruns": records, "detected": all(detected)
                        and bool(detected), "recovered": recovered,
                        "identical": recovered and not diff, "tracebacks": tracebacks,
                        "kills": len(landed)})


def _intervals(procs: dict[str, SweepProcess]) -> dict[str, list[tuple[float, float, str]]]:
    """Per run: (start, end, sweep) of every training a sweep started (from its ``start`` /
    ``done`` / ``FAILED`` lines)."""
    out: dict[str, list[tuple[float, float, str]]] = {}
    for label, p in procs.items():
        started: dict[str, float] = {}
        for t, line in p.out:
            m = re.match(r"^(start|done|FAILED) +(\S+)", line)
            if not m:
                continue
            if m.group(1) == "start":
                started[m.group(2)] = t
            elif m.group(2) in started:
                out.setdefault(m.group(2), []).append((started.pop(m.group(2)), t, label))
        for name, t in started.items():
            out.setdefault(name, []).append((t, math.inf, label))
    return out


def _labels_match_configs(d: Path) -> list[str]:
    """Every run that ``d/study.json`` lists and that has a ``config.json``: its config
    must hold its study's fixed options (else the record is silently wrong)."""
    from rt.config import flatten
    from rt.deep import run_files, runs
    from rt.deep.config import TrainConfig
    from rt.deep.planning import read_study_json

    problems = []
    for st in read_study_json(d / "study.json"):
        for r in st["runs"]:
            run_dir = d / r["run_dir"]
            if not (run_dir / runs.CONFIG).exists():
                continue
            got = flatten(TrainConfig.from_saved(run_files.read_config(run_dir)))
            for k, v in st.get("fixed", {}).items():
                have = list(got[k]) if isinstance(got.get(k), tuple) else got.get(k)
                if have != v:
                    problems.append(f"study.json lists {r['name']} under {k}={v!r}, its "
                                    f"config.json has {k}={have!r}")
    return problems


def concurrent_trial(i: int, rng: np.random.Generator, ref: StudyReference, out: Path,
                     kind: str) -> Trial:
    """Two sweeps started at once on one ``--out``: ``same study`` (A twice), ``two
    studies`` (A and B: other fixed options, other folders) or ``colliding names`` (A and
    C: other fixed options, one folder name in common).

    Checked: no run trained by both at once (from their ``start`` / ``done`` lines), exit
    codes 0 or 3 (3 only with ``skip`` lines), no traceback; then the documented recovery
    (each sweep again until exit 0; for C after A: refused naming the folder) and every
    finished run identical to its study's reference; ``study.json`` lists every run under
    the study whose fixed options its config holds; ``rt deep report`` lists every
    finished run.
    """

    other = {"same study": "A", "two studies": "B", "colliding names": "C"}[kind]
    d = out / f"concurrent-{kind.replace(' ', '-')}" / f"t{i:03d}"
    shutil.rmtree(d, ignore_errors=True)
    pair = ["A", other] if rng.random() < 0.5 else [other, "A"]
    stagger = float(rng.uniform(0.0, 1.5))
    t0 = time.monotonic()
    procs: dict[str, SweepProcess] = {}
    for k, name in enumerate(pair):
        if k:
            time.sleep(stagger)
        procs[f"{name}{k}"] = SweepProcess(sweep_argv(name, d), t0)
    rcs = {label: p.wait() for label, p in procs.items()}
    problems: list[str] = []
    commands = [shown(p.cmd) for p in procs.values()]
    tracebacks = sum(_tracebacks(p.stdout, p.stderr) for p in procs.values())
    for name, spans in _intervals(procs).items():
        for a_, b_ in itertools.combinations(spans, 2):
            if a_[0] < b_[1] and b_[0] < a_[1]:
                problems.append(f"{name} was trained by {a_[2]} and {b_[2]} at once")
            elif a_[2] != b_[2]:
                problems.append(f"{name} was started again by {b_[2]} after {a_[2]} had "
                                "trained it")
    skipped = {label: "skip   " in p.stdout for label, p in procs.items()}
    clear = True
    for label, rc in rcs.items():
        errs = error_lines(procs[label].stderr)
        if rc == 3 and not skipped[label]:
            problems.append(f"{label} exited 3 without a skip line")
        elif rc == 2 and len(errs) == 1:
            pass  # refused before training (the other study holds the folder)
        elif rc not in (0, 3):
            clear = False
            problems.append(f"{label} exited {rc}: {procs[label].stderr[-300:]!r} "
                            f"{procs[label].stdout[-300:]!r}")
    # the documented recovery: each study's sweep again (A first, so that C is refused)
    records = []
    recovered = True
    for name in dict.fromkeys(["A", other]):
        rc, recs = rerun_until_done(d, sweep_argv(name, d))
        records += recs
        commands += [r["command"] for r in recs]
        tracebacks += sum(r["tracebacks"] for r in recs)
        refused = rc == 2 and len(error_lines(recs[-1]["stderr"])) == 1 and \
            "td3-g0.9-s0" in recs[-1]["stderr"]
        if rc != 0 and not (kind == "colliding names" and refused):
            recovered = False
            problems.append(f"the rerun of {name} ended with exit {rc}: "
                            f"{recs[-1]['stderr'][-300:]!r}")
    diff: list[str] = []
    owner = _owners(d, ref)
    if kind == "colliding names":
        diff += compare_study(d, ref, "A", only=["rt-g0.9-s0"])
        diff += compare_study(d, ref, owner.get("td3-g0.9-s0", "A"), only=["td3-g0.9-s0"])
    else:
        for name in dict.fromkeys(["A", other]):
            diff += compare_study(d, ref, name)
    problems += diff
    for label, p in procs.items():  # a sweep's closing table shows its own study's runs
        shown_runs = re.findall(r"^(\S+-s\d+) +\d+ ", p.stdout.split("finished runs:")[-1],
                                re.M) if "finished runs:" in p.stdout else []
        alien = [n for n in shown_runs if owner.get(n, label[0]) != label[0]]
        if alien:
            problems.append(f"{label}'s closing table shows {alien}, runs of study "
                            f"{owner[alien[0]]}")
    try:
        problems += _labels_match_configs(d)
    except (OSError, ValueError, KeyError) as e:
        problems.append(f"study.json cannot be read: {e}")
    finished = [k for k, v in run_states(d).items() if v == "final"]
    rep = run_child(["deep", "report", str(d), "--out", str(d / "report"), *REPORT_ARGS])
    commands.append(shown(rt_command(["deep", "report", str(d), "--out", str(d / "report"),
                                      *REPORT_ARGS])))
    tracebacks += _tracebacks(rep.stdout, rep.stderr)
    listed = _report_count(d / "report" / "report.csv") if rep.returncode == 0 else -1
    if listed != len(finished):
        problems.append(f"rt deep report (exit {rep.returncode}) lists {listed} finished "
                        f"runs, the folder holds {len(finished)}: {rep.stderr[-300:]!r}")
    if tracebacks:
        problems.append(f"{tracebacks} traceback(s)")
    ok = not problems
    if ok:
        shutil.rmtree(d, ignore_errors=True)
    detail = (f"started {' then '.join(pair)} {stagger:.1f} s apart: exits "
              f"{', '.join(f'{k} {v}' for k, v in rcs.items())}")
    return Trial("study-concurrent", f"two sweeps at once: {kind}", ok,
                 "; ".join(problems) + (" / " if problems else "") + detail, commands,
                 extra={"rcs": rcs, "reruns": records, "detected": clear,
                        "recovered": recovered, "identical": recovered and not diff,
                        "tracebacks": tracebacks, "stdout": {k: p.stdout[-3000:]
                                                             for k, p in procs.items()}})


def _owners(d: Path, ref: StudyReference) -> dict[str, str]:
    """Which study trained each finished run of ``d``: the one whose reference run of that
    name has the same ``evals.csv`` (bytes; the training losses differ with the batch
    size)."""
    from rt.deep import runs

    out = {}
    for name, state in run_states(d).items():
        if state != "final":
            continue
        evals = (d / name / runs.EVALS).read_bytes()
        for (st, n), (e, _) in ref.files.items():
            if n == name and e == evals:
                out[name] = st
    return out


def _report_count(path: Path) -> int:
    """The finished runs a ``report.csv`` counts (its ``n`` column summed)."""
    import csv

    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    return sum(int(row["n"]) for row in csv.DictReader(lines))


# ------------------------------------------------------------------------ damaged files
#: Placeholder replaced by a raw JSON token (``1e400``, ``NaN``, a 401-digit integer).
_RAW = "__rt_raw_token__"
_JSON_BAD_TYPES = ([], {}, None, "a string", "-100.0", True, False, "")
_HUGE_TOKENS = ("1e400", "-1e400", "1" + "0" * 400, "-1" + "0" * 400, "1e308", "9" * 30)
_NONFINITE_TOKENS = ("NaN", "Infinity", "-Infinity")
_CSV_BAD = {"wrong type": ("True", "true", "abc", "[]", "null", "0x10", " ", "1,5"),
            "huge number": ("1e400", "-1e400", "1" + "0" * 400, "9" * 30),
            "NaN / inf": ("nan", "NaN", "inf", "-inf", "-nan"),
            "emptied field": ("",)}
FILE_DAMAGES = ("truncated", "emptied", "bytes flipped", "random bytes", "wrong type",
                "huge number", "NaN / inf", "bool", "key removed")


def _json_nodes(x: Any, path: tuple = ()) -> Iterator[tuple[tuple, Any]]:
    """Every (path, value) of a parsed JSON document below the root."""
    items = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, list) else ()
    for k, v in items:
        yield (*path, k), v
        yield from _json_nodes(v, (*path, k))


def _set_at(doc: Any, path: tuple, value: Any, remove: bool = False) -> None:
    for k in path[:-1]:
        doc = doc[k]
    if remove:
        del doc[path[-1]]
    else:
        doc[path[-1]] = value


def damage_bytes(data: bytes, kind: str, rng: np.random.Generator) -> tuple[bytes, str]:
    """A byte-level damage of ``data``: ``truncated`` / ``emptied`` / ``bytes flipped`` /
    ``random bytes``; returns the damaged bytes and what was done."""
    if kind == "emptied" or not data:
        return b"", "emptied"
    if kind == "truncated":
        n = int(rng.integers(1, len(data)))
        return data[:n], f"cut to {n} of {len(data)} bytes"
    if kind == "random bytes":
        return bytes(rng.integers(0, 256, size=len(data), dtype=np.uint8)), \
            f"{len(data)} random bytes"
    b = bytearray(data)
    where = []
    for _ in range(int(rng.integers(1, 4))):
        at, bit = int(rng.integers(len(b))), int(rng.integers(8))
        b[at] ^= 1 << bit
        where.append(f"bit {bit} of byte {at}")
    return bytes(b), ", ".join(where)


def damage_json(data: bytes, kind: str, rng: np.random.Generator) -> tuple[bytes, str]:
    """``data`` (a JSON file) damaged: a byte-level damage, or a node (a random one; a
    number for ``huge number`` / ``NaN / inf`` / ``bool``) set to a wrong type, a huge or
    non-finite number or a bool, or a key removed."""
    if kind in ("truncated", "emptied", "bytes flipped", "random bytes"):
        return damage_bytes(data, kind, rng)
    doc = json.loads(data)
    nodes = list(_json_nodes(doc))
    numeric = [(p, v) for p, v in nodes if isinstance(v, (int, float))
               and not isinstance(v, bool)]
    keyed = [(p, v) for p, v in nodes if isinstance(p[-1], str)]
    pool = numeric if kind in ("huge number", "NaN / inf", "bool") else \
        keyed if kind == "key removed" else nodes
    path, old = pool[int(rng.integers(len(pool)))]
    where = "/".join(map(str, path))
    if kind == "key removed":
        _set_at(doc, path, None, remove=True)
        return json.dumps(doc, indent=2).encode(), f"{where} removed"
    if kind == "wrong type":
        new = _JSON_BAD_TYPES[int(rng.integers(len(_JSON_BAD_TYPES)))]
        if new == old and type(new) is type(old):
            new = "a string"
        _set_at(doc, path, new)
        return json.dumps(doc, indent=2).encode(), f"{where}: {_short(old)} -> {json.dumps(new)}"
    if kind == "bool":
        token = "true" if rng.random() < 0.5 else "false"
    else:
        pool_t = _HUGE_TOKENS if kind == "huge number" else _NONFINITE_TOKENS
        token = pool_t[int(rng.integers(len(pool_t)))]
    _set_at(doc, path, _RAW)
    text = json.dumps(doc, indent=2).replace(json.dumps(_RAW), token)
    return text.encode(), f"{where}: {old!r} -> {token[:12]}{'...' if len(token) > 12 else ''}"


def damage_csv(data: bytes, kind: str, rng: np.random.Generator) -> tuple[bytes, str]:
    """``data`` (``evals.csv``) damaged: a byte-level damage, one field of a data row set
    to a wrong type / huge number / NaN or inf / nothing, or a column removed."""
    if kind in ("truncated", "emptied", "bytes flipped", "random bytes"):
        return damage_bytes(data, kind, rng)
    lines = data.decode().split("\r\n")
    rows = [line.split(",") for line in lines if line]
    header = rows[0]
    if kind == "key removed":
        col = int(rng.integers(len(header)))
        out = [",".join(c for k, c in enumerate(r) if k != col) for r in rows]
        return ("\r\n".join(out) + "\r\n").encode(), f"column {header[col]!r} removed"
    pool = _CSV_BAD["wrong type" if kind == "bool" else kind] if kind in _CSV_BAD or \
        kind == "bool" else _CSV_BAD["wrong type"]
    if kind == "bool":
        pool = ("True", "False", "true")
    for _ in range(50):
        r, c = int(rng.integers(1, len(rows))), int(rng.integers(len(header)))
        new = pool[int(rng.integers(len(pool)))]
        if rows[r][c] != new:
            break
    old = rows[r][c]
    rows[r][c] = new
    text = "\r\n".join(",".join(x) for x in rows) + "\r\n"
    return text.encode(), (f"line {r + 1}, column {header[c]!r}: {old!r:.24} -> "
                           f"{new[:12]!r}{'...' if len(new) > 12 else ''}")


#: Keys a reader does without (older layouts): their loss is a valid file.
OPTIONAL_KEYS = {"final.json": {"std", "min", "max", "episodes", "length", "distance", "step",
                                "train_eval_mean", "tweak_rows"},
                 "study.json": {"description", "command", "env", "overrides", "version"}}


def _same_shape(a: Any, b: Any, optional: set[str] = frozenset()) -> bool:
    """Whether two parsed JSON documents have the same keys (bar ``optional`` keys missing
    from ``b``) and types everywhere (a damage that keeps them only changed a value:
    undetectable without a checksum)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return b.keys() <= a.keys() and all(k in optional for k in a.keys() - b.keys()) \
            and all(_same_shape(a[k], b[k], optional) for k in b)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_shape(x, y, optional)
                                        for x, y in zip(a, b, strict=True))
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return math.isfinite(a) and math.isfinite(b)
    return not isinstance(a, int) or abs(b) < 2**53


def still_valid(name: str, old: bytes, new: bytes) -> bool:
    """Whether the damaged file still reads as a file of its kind with the same structure: a
    value changed that no reader can tell (for JSON: the same keys, bar optional ones, and
    types; for ``evals.csv``: the same columns (or one optional column less, or renamed),
    whole rows (some at the end may be gone), every field a finite number or blank where it
    was blank)."""
    try:
        if name.endswith(".json"):
            return _same_shape(json.loads(old), json.loads(new.decode()),
                               OPTIONAL_KEYS.get(name, set()))
        a = [line.split(",") for line in old.decode().splitlines() if line]
        b = [line.split(",") for line in new.decode().splitlines() if line]
        if len(b) < 2 or len(b) > len(a):
            return False
        gone = [k for k, c in enumerate(a[0]) if c not in b[0]]
        required = ("step", "return_mean")
        if len(gone) == 1 and len(b[0]) == len(a[0]) - 1 and a[0][gone[0]] not in required:
            # an optional column less: the layout of an older rt (read with blanks)
            a = [[c for k, c in enumerate(r) if k != gone[0]] for r in a]
        if len(a[0]) != len(b[0]) or any(x != y and (x in required or y in required)
                                         for x, y in zip(a[0], b[0], strict=True)):
            return False
        for x, y in zip(a[1:], b[1:], strict=False):
            if len(x) != len(y):
                return False
            for u, v in zip(x, y, strict=True):
                if (u == "") != (v == ""):
                    return False
                if v and (not re.fullmatch(r"-?\d+(\.\d*)?([eE][-+]?\d+)?", v)
                          or not math.isfinite(float(v))):
                    return False
        return True
    except (ValueError, UnicodeDecodeError, RecursionError):
        return False


def _outputs(work: Path, res: dict, what: str) -> dict[str, Any]:
    """What a command produced, to compare with the undamaged reference: exit code and
    stdout, and for ``report`` its files, for ``sweep`` its figure and study.json."""
    got: dict[str, Any] = {"rc": res["rc"], "stdout": res["stdout"]}
    files = {"report": [work / "report" / n for n in (
                 "report.csv", "poi.csv", "paper_table.csv", "report.md", "report.tex",
                 "return_vs_gamma.png", "learning_curves.png", "performance_profiles.png")],
             "sweep": [work / "learning_curves.png", work / "study.json"],
             "dry-run": []}[what]
    for p in files:
        got[p.name] = p.read_bytes() if p.exists() else None
    return got


def _file_commands(work: Path) -> list[tuple[str, list[str]]]:
    return [("dry-run", sweep_argv("A", work, "--dry-run")),
            ("report", ["deep", "report", str(work), "--out", str(work / "report"),
                        *REPORT_ARGS]),
            ("sweep", sweep_argv("A", work))]


def _run_file_commands(worker: StudyWorker, work: Path, cwd: Path) -> dict[str, Any]:
    outs = {}
    for what, argv in _file_commands(work):
        shutil.rmtree(work / "report", ignore_errors=True)
        before = _tree(work) if what == "dry-run" else None
        res = worker.run(argv, cwd)
        got = _outputs(work, res, what)
        got["stderr"] = res["stderr"]
        if before is not None:
            got["wrote"] = sorted(set(_tree(work).items()) ^ set(before.items()))
        outs[what] = got
    return outs


def _tree(d: Path) -> dict[str, int]:
    """Every file under ``d`` with its modification time (ns)."""
    return {str(p.relative_to(d)): p.stat().st_mtime_ns for p in Path(d).rglob("*")
            if p.is_file()} if Path(d).exists() else {}


def file_trials(n: int, rng: np.random.Generator, ref: StudyReference, out: Path
                ) -> Iterator[Trial]:
    """``n`` damaged files (``study.json``, a run's ``final.json`` or ``evals.csv``, by turns)
    in a copy of study A's reference folder, each fed to ``rt deep sweep --dry-run``, ``rt
    deep report`` and ``rt deep sweep`` (in that order, in one worker process running the
    ``rt`` program's ``console_main``).

    Each command must give one ``rt: error:`` line naming the damaged file and exit 2, or
    give what it gives on the undamaged copy (exit code, stdout, the report's files, the
    sweep's figure and study.json); a dry run must write nothing. A damage that leaves the
    file valid with the same structure (a digit flipped) is undetectable without a checksum:
    counted apart ("silent, valid value").
    """
    work = out / "files" / "work"
    cwd = out / "files" / "cwd"
    cwd.mkdir(parents=True, exist_ok=True)
    src = ref.out / "ref-A"
    worker = StudyWorker()
    try:
        refs = []
        for _ in range(2):  # twice: which outputs are deterministic
            shutil.rmtree(work, ignore_errors=True)
            shutil.copytree(src, work, ignore=shutil.ignore_patterns(".lock", ".sweep.lock"))
            refs.append(_run_file_commands(worker, work, cwd))
        for what in refs[0]:
            if refs[0][what]["rc"] != 0:
                raise RuntimeError(f"{what} fails on the undamaged study: "
                                   f"{refs[0][what]['stderr'][-500:]}")
        stable = {w: {k for k in refs[0][w] if k not in ("stderr", "wrote")
                      and refs[0][w][k] == refs[1][w][k]} for w in refs[0]}
        targets = ["study.json", *(f"{r}/final.json" for r in ref.runs["A"]),
                   *(f"{r}/evals.csv" for r in ref.runs["A"])]
        for k in range(n):
            target = ("study.json", "final.json", "evals.csv")[k % 3]
            rel = target if target == "study.json" else \
                [t for t in targets if t.endswith(target)][int(rng.integers(len(ref.runs["A"])))]
            kind = FILE_DAMAGES[int(rng.integers(len(FILE_DAMAGES)))]
            shutil.rmtree(work, ignore_errors=True)
            shutil.copytree(src, work, ignore=shutil.ignore_patterns(".lock", ".sweep.lock"))
            path = work / rel
            old = path.read_bytes()
            for _ in range(20):
                fn = damage_csv if target == "evals.csv" else damage_json
                new, what = fn(old, kind, rng)
                if new != old:
                    break
            path.write_bytes(new)
            valid = still_valid(target, old, new)
            outs = _run_file_commands(worker, work, cwd)
            yield _judge_file_trial(rel, kind, what, valid, outs, refs[0], stable, work)
    finally:
        worker.close()
        shutil.rmtree(work, ignore_errors=True)


def _judge_file_trial(rel: str, kind: str, what: str, valid: bool, outs: dict,
                      ref: dict, stable: dict, work: Path) -> Trial:
    """A damaged-file trial's outcome per command: ``error`` (exit 2, one ``rt: error:``
    line naming the file), ``same`` (as on the undamaged copy), ``different``, ``traceback``,
    ``error not naming the file``, ``wrote during a dry run``."""
    name = Path(rel).name
    run = Path(rel).parent.name
    outcome: dict[str, str] = {}
    for cmd, got in outs.items():
        errs = error_lines(got["stderr"])
        if "Traceback" in got["stderr"] or str(got["rc"]).startswith(("exception",
                                                                        "worker", "timeout")):
            outcome[cmd] = "traceback"
        elif got["rc"] == 2 and len(errs) == 1:
            named = name in errs[0] and (not run or run in errs[0])
            outcome[cmd] = "error" if named else "error not naming the file"
        elif cmd == "dry-run" and got.get("wrote"):
            outcome[cmd] = "wrote during a dry run"
        elif all(got.get(k) == ref[cmd].get(k) for k in stable[cmd]):
            outcome[cmd] = "same"
        else:
            differ = [k for k in stable[cmd] if got.get(k) != ref[cmd].get(k)]
            outcome[cmd] = f"different ({', '.join(differ)})"
    detected = any(v == "error" for v in outcome.values())
    tracebacks = sum(v == "traceback" for v in outcome.values())
    silent = [c for c, v in outcome.items() if v.startswith("different") and outs[c]["rc"] == 0]
    bad = [c for c, v in outcome.items() if v not in ("error", "same")]
    ok = not bad
    # a value changed into another valid one: no reader can tell without a checksum
    informational = bool(bad) and all(outcome[c].startswith("different") for c in bad) \
        and valid
    label = "silent, valid value" if silent and valid else None
    detail = f"{rel}: {what}: " + "; ".join(
        f"{c}: {v}" + (f" [{error_lines(outs[c]['stderr'])[0][:160]}]"
                       if v.startswith("error") else
                       f" [{outs[c]['stderr'].strip().splitlines()[-1][:160]}]"
                       if v == "traceback" and outs[c]["stderr"].strip() else "")
        for c, v in outcome.items())
    return Trial("study-files", f"{name}: {kind}", ok, detail,
                 [shlex.join(["rt", *a]) for _, a in _file_commands(work)],
                 extra={"outcome": outcome, "detected": detected, "tracebacks": tracebacks,
                        "silent": bool(silent), "undetectable": label is not None,
                        "valid": valid, "informational": informational})


# ------------------------------------------------------------------------ fuzzed TOML
#: Keys a fuzzed study file draws from: options of rt deep train (some spelled with dashes,
#: some the sweep sets itself), the file's keys, and names that are none of them.
TOML_OPTION_KEYS = (
    "gamma", "method", "lr", "tau", "hidden", "tweak", "env", "seed", "batch_size",
    "total_steps", "tweak_hidden", "mode", "td3_precision", "reward_from", "run_dir",
    "resume", "threads", "tweak_lr", "tweak-lr", "--gamma", "policy_noise", "final_episodes",
    "alive_bonus", "reward_scale", "preset", "eval_every", "checkpoint_every", "overwrite",
    "progress", "GAMMA", "γ", "gamma ", "", "grid", "train", "seeds", "日本語", "a.b",
    "tweak_pairing", "device", "buffer_size", "start_steps")
TOML_STRINGS = (
    "0.9", "td3", "rt", "rt-calibrated", "64 64", "16x16", "rt/ContinuousPuddle-v0",
    "rt/ContinuousPuddle-v9", "CartPole-v1", "true", "no", "0-3", "0,1,2", "3-1", "-1",
    "0-99999999999999999999", "γ=0.9", "日本語", "🙂", "\u202eevil", "a\u200bb", "e\u0301",
    "a\u0000b", "\x07bell", "\x1b[31mred", "del\x7f", "line\nbreak", "tab\tx", "\r\n", " ",
    "", "x" * 5000, "../../../etc/passwd", "/tmp/elsewhere", "nan", "inf", "1e400",
    "1" + "0" * 400, "0x10", "1_000", "½", "٣", "fp16", "auto", "finite", "infinite")


def _toml_scalar(rng: np.random.Generator) -> Any:
    import datetime as dt

    u = int(rng.integers(9))
    if u == 0:
        return int(rng.choice([0, 1, 2, 3, -1, 7, 100, 400, 10**6]))
    if u == 1:
        return [2**63 - 1, -(2**63), 2**64, 10**30, 10**400, -(10**400),
                _Raw("1" + "0" * 5000)][int(rng.integers(7))]
    if u == 2:
        return float(rng.choice([0.9, 0.5, 0.99, 1.0, 0.0, -0.0, 1e-300, 5e-324, 1e308, 1.5,
                                 -0.9, 3e-4]))
    if u == 3:
        return [math.nan, math.inf, -math.inf][int(rng.integers(3))]
    if u == 4:
        return bool(rng.random() < 0.5)
    if u == 5:
        return [dt.datetime(1979, 5, 27, 7, 32, tzinfo=dt.timezone.utc),
                dt.datetime(2026, 12, 22, 1, 2, 3), dt.date(2026, 1, 1),
                dt.time(7, 32)][int(rng.integers(4))]
    return TOML_STRINGS[int(rng.integers(len(TOML_STRINGS)))]


def _toml_value(rng: np.random.Generator, depth: int = 0) -> Any:
    u = rng.random()
    if depth < 3 and u < 0.3:
        return [_toml_value(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
    if depth < 3 and u < 0.38:
        return {_toml_key(rng): _toml_value(rng, depth + 1)
                for _ in range(int(rng.integers(0, 3)))}
    return _toml_scalar(rng)


def _toml_key(rng: np.random.Generator) -> str:
    return TOML_OPTION_KEYS[int(rng.integers(len(TOML_OPTION_KEYS)))]


def fuzz_study(rng: np.random.Generator) -> tuple[dict[str, Any], str]:
    """A random study file's contents: a small valid study (2 methods x 1 gamma on the
    puddle) with 1 to 4 mutations (a key of the file, an axis, a fixed option or the seeds
    set to a random value: any TOML type, unicode, control characters, huge numbers, nested
    tables), or rarely a deeply nested array; returns (contents, what was mutated)."""
    data: dict[str, Any] = {"description": "fuzzed", "seeds": "0",
                            "grid": {"method": ["td3", "rt"], "gamma": [0.9]},
                            "train": {"env": "rt/ContinuousPuddle-v0", "total_steps": 400}}
    done = []
    valid_only = rng.random() < 0.35
    for _ in range(int(rng.integers(0, 4))):
        u = 7 if valid_only else int(rng.integers(10))
        if u in (7, 8):  # a valid change: the plan must hold it
            key, value = [("gamma", [0.5, 0.99]), ("method", ["td3"]), ("tweak_lr", [1e-4]),
                          ("hidden", ["8 8", [16]]), ("batch_size", [16, 64])][
                int(rng.integers(5))]
            where = "grid" if rng.random() < 0.5 or key == "method" else "train"
            if isinstance(data.get(where), dict):
                if where == "train":
                    value = value[0]
                    data["grid"].pop(key, None) if isinstance(data.get("grid"), dict) \
                        and len(data["grid"]) > 1 else None
                elif isinstance(data.get("train"), dict):
                    data["train"].pop(key, None)
                data[where][key] = value
                done.append(f"{where}.{key}={_short(value)} (valid)")
        elif u == 0:
            key = ("description", "out", "seeds", "grid", "train", "extra", "")[
                int(rng.integers(7))]
            data[key] = _toml_value(rng)
            done.append(f"{key}={_short(data[key])}")
        elif u in (1, 2):
            key = _toml_key(rng)
            value = _toml_value(rng)
            vals = value if isinstance(value, list) else [value]
            if isinstance(data.get("grid"), dict):
                data["grid"][key] = vals
                done.append(f"grid.{key}={_short(vals)}")
        elif u in (3, 4):
            key = _toml_key(rng)
            if isinstance(data.get("train"), dict):
                data["train"][key] = _toml_value(rng)
                done.append(f"train.{key}={_short(data['train'][key])}")
        elif u == 5:
            data["seeds"] = _toml_value(rng)
            done.append(f"seeds={_short(data['seeds'])}")
        elif u == 6 and isinstance(data.get("grid"), dict):
            data["grid"]["gamma"] = [_toml_scalar(rng) for _ in range(int(rng.integers(1, 4)))]
            done.append(f"grid.gamma={_short(data['grid']['gamma'])}")
        elif rng.random() < 0.4:
            depth = int(rng.choice([50, 200, 1000, 3000]))
            data.setdefault("train", {})
            if isinstance(data["train"], dict):
                data["train"]["hidden"] = _Raw("[" * depth + "1" + "]" * depth)
                done.append(f"train.hidden=array nested {depth} deep")
    return data, "; ".join(done)


@dataclass(frozen=True)
class _Raw:
    """A TOML value written as it is (an integer of 5001 digits, an array nested 3000
    deep: valid TOML that no Python int or recursion limit lets ``repr`` or ``tomllib``
    handle)."""

    text: str

    def __repr__(self) -> str:
        return f"<{len(self.text)} characters: {self.text[:8]}...>"


def _short(v: Any) -> str:
    """``repr(v)``, at most 40 characters."""
    try:
        return repr(v)[:40]
    except ValueError:  # an int past Python's limit of digits
        return "<huge>"


def _toml_str(s: str) -> str:
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 32 or ord(c) == 127:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def _toml_k(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_str(k)


def _toml_inline(v: Any) -> str:
    import datetime as dt

    if isinstance(v, _Raw):
        return v.text
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, (dt.datetime, dt.date, dt.time)):
        return v.isoformat()
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_inline(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_k(k)} = {_toml_inline(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_text(data: dict[str, Any]) -> str:
    """``data`` as TOML: scalars and arrays first, then each table as ``[name]`` (nested
    tables inline)."""
    lines = [f"{_toml_k(k)} = {_toml_inline(v)}" for k, v in data.items()
             if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{_toml_k(k)}]"]
            lines += [f"{_toml_k(kk)} = {_toml_inline(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def toml_trials(n: int, rng: np.random.Generator, out: Path) -> Iterator[Trial]:
    """``n`` fuzzed study files (:func:`fuzz_study`, checked to be TOML that ``tomllib``
    reads, but for its own limits: integers of more than 4300 digits, nesting past its
    recursion limit) fed to ``rt deep sweep --study F --dry-run --out O``: a plan (exit
    0) or one ``rt: error:`` line (exit 2), no traceback, nothing under ``O`` (nor in the
    working folder)."""
    import tomllib

    base = out / "toml"
    worker = StudyWorker()
    try:
        for k in range(n):
            for _ in range(50):
                data, what = fuzz_study(rng)
                text = toml_text(data)
                try:
                    tomllib.loads(text)
                    break
                except tomllib.TOMLDecodeError:
                    continue  # the generator's own mistake: draw again
                except (ValueError, RecursionError):
                    break  # valid TOML past tomllib's limits: keep it
            f = base / f"s{k:04d}.toml"
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text(text, encoding="utf-8")
            cwd, o = base / f"cwd{k:04d}", base / f"out{k:04d}"
            cwd.mkdir()
            argv = ["deep", "sweep", "--study", str(f), "--dry-run", "--out", str(o)]
            res = worker.run(argv, cwd, timeout=120)
            errs = error_lines(res["stderr"])
            lines = [x for x in res["stderr"].splitlines() if x.strip()]
            wrote = o.exists() or any(cwd.iterdir())
            if "Traceback" in res["stderr"] or not isinstance(res["rc"], int):
                kind = "traceback"
            elif res["rc"] == 0 and _plan_ok(res["stdout"]):
                kind = "plan"
            elif res["rc"] == 2 and len(errs) == 1 and len(lines) == 1:
                kind = "one-line error" + ("" if str(f) in errs[0] else " (file not named)")
            else:
                kind = f"exit {res['rc']}"
            if wrote:
                kind += ", wrote files"
            ok = kind in ("plan", "one-line error", "one-line error (file not named)")
            first = (errs[0] if errs else lines[-1] if lines else
                     res["stdout"].splitlines()[0] if res["stdout"] else "")
            shutil.rmtree(cwd, ignore_errors=True)
            shutil.rmtree(o, ignore_errors=True)
            if ok:
                f.unlink()
            yield Trial("study-toml", kind, ok, f"{what}: {first[:200]}",
                        [shlex.join(["rt", *argv])],
                        extra={"detected": kind.startswith("one-line error"),
                               "tracebacks": int(kind.startswith("traceback"))})
    finally:
        worker.close()


def _plan_ok(stdout: str) -> bool:
    """A dry run's plan: ``sweep ...: N runs in ...`` then N lines ``<status>  <folder>  rt
    deep train ...`` (no control character in them)."""
    m = re.search(r"^sweep .*: (\d+) runs in", stdout, re.M)
    lines = re.findall(r"^ *(?:new|resume|done)  \S.*  rt deep train .*$", stdout, re.M)
    return bool(m) and int(m.group(1)) == len(lines) and not any(
        ord(c) < 32 and c != "\t" for line in lines for c in line)


def study_trials(args: argparse.Namespace, rng: dict[str, np.random.Generator], out: Path,
                 add: Callable[[Trial], None], bar) -> StudyReference:
    """Every section of the study part (``--parts study``), each trial given to ``add``."""
    out = out / "study"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    bar.set_description("study reference")
    ref = make_study_reference(out)
    bar.update(1)
    bar.set_description("study kills")
    for i in range(args.trials):
        add(sweep_kill_trial(i, rng["study-kills"], ref, out, "sweep"))
        add(sweep_kill_trial(i, rng["study-kills"], ref, out, "worker"))
    bar.set_description("study concurrent")
    for i in range(args.concurrent_trials):
        for kind in ("same study", "two studies", "colliding names"):
            add(concurrent_trial(i, rng["study-concurrent"], ref, out, kind))
    bar.set_description("study files")
    for t in file_trials(args.file_trials, rng["study-files"], ref, out):
        add(t)
    bar.set_description("study toml")
    for t in toml_trials(args.toml_trials, rng["study-toml"], out):
        add(t)
    return ref


def study_rows(trials: list[Trial]) -> list[dict[str, Any]]:
    """One row per study fault kind: trials, landed, detected (a clear error or, after a
    kill, a rerun that knew the state), recovered, identical after recovery, same output
    (no error needed), silently different (and of those undetectable: a valid value
    changed), tracebacks, handled."""
    rows: dict[str, dict[str, Any]] = {}
    for t in trials:
        if t.section not in STUDY_SECTIONS:
            continue
        key = t.kind
        if t.section == "study-files":
            key = t.kind
        if t.section == "study-toml":
            key = "fuzzed TOML study file"
        r = rows.setdefault(key, {"section": t.section, "fault": key, "trials": 0, "landed": 0,
                                  "detected": 0, "recovered": 0, "identical": 0, "same": 0,
                                  "silent": 0, "undetectable": 0, "tracebacks": 0,
                                  "handled": 0, "plans": 0, "kills": 0, "example": ""})
        x = t.extra
        r["trials"] += 1
        r["landed"] += t.landed
        r["detected"] += bool(x.get("detected"))
        r["recovered"] += bool(x.get("recovered"))
        r["identical"] += bool(x.get("identical"))
        r["tracebacks"] += int(x.get("tracebacks", 0))
        r["handled"] += t.handled
        r["kills"] += int(x.get("kills", 0))
        if t.section == "study-files":
            r["same"] += all(v == "same" for v in x["outcome"].values())
            r["silent"] += bool(x.get("silent"))
            r["undetectable"] += bool(x.get("undetectable"))
        if t.section == "study-toml":
            r["plans"] += t.kind == "plan"
            r["same"] = r["plans"]
        if not t.handled and not r["example"].startswith(("NOT HANDLED", "UNDETECTABLE")):
            r["example"] = ("UNDETECTABLE (a valid file): " if x.get("informational") else
                            "NOT HANDLED: ") + t.detail
        elif not r["example"] or (t.section == "study-toml" and t.kind != "plan"
                                  and "rt: error" not in r["example"]):
            r["example"] = t.detail
    order = {s: i for i, s in enumerate(STUDY_SECTIONS)}
    return sorted(rows.values(), key=lambda r: (order[r["section"]], r["fault"]))


def _silent(r: dict[str, Any]) -> str:
    """``silently different`` of a row: ``N`` or ``N (K valid)``, K of them damages that
    left a valid file (undetectable without a checksum)."""
    return f"{r['silent']} ({r['undetectable']} valid)" if r["silent"] else "0"


def study_table(rows: list[dict[str, Any]]) -> str:
    """:func:`study_rows` as a Markdown table (``-``: not applicable)."""
    lines = ["| fault | trials | detected (clear error) | recovered | identical after "
             "recovery | same output | silently different | tracebacks | "
             "handled | example |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        proc = r["section"] in ("study-kills", "study-concurrent")
        na = "-"
        kills = f" ({r['kills']} kills)" if r["section"] == "study-kills" else ""
        lines.append(
            f"| {r['fault']} | {r['trials']}{kills} | {r['detected']} | "
            f"{r['recovered'] if proc else na} | {r['identical'] if proc else na} | "
            f"{na if proc else r['same']} | "
            f"{na if proc else _silent(r)} | "
            f"{r['tracebacks']} | {r['handled']} | "
            f"{r['example'][:170].replace('|', chr(92) + '|')} |")
    return "\n".join(lines)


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
    p.add_argument("--parts", default="run", type=_parts,
                   help="comma-separated parts: run (the sections above, one rt deep train "
                        "at a time), study (rt deep sweep / report: kills, concurrent sweeps, "
                        "damaged files, fuzzed study files); default: run")
    p.add_argument("--trials", type=int, default=3,
                   help="study part: trials of each kill (of the sweep, of a training)")
    p.add_argument("--concurrent-trials", type=int, default=None,
                   help="study part: trials of each pair of sweeps at once (default: "
                        "ceil(trials / 3))")
    p.add_argument("--file-trials", type=int, default=None,
                   help="study part: damaged study.json / final.json / evals.csv, by turns "
                        "(default: 15 x trials)")
    p.add_argument("--toml-trials", type=int, default=None,
                   help="study part: fuzzed TOML study files (default: 40 x trials)")
    args = p.parse_args(argv)
    if args.concurrent_trials is None:
        args.concurrent_trials = -(-args.trials // 3)
    if args.file_trials is None:
        args.file_trials = 15 * args.trials
    if args.toml_trials is None:
        args.toml_trials = 40 * args.trials
    return args


def _parts(text: str) -> tuple[str, ...]:
    parts = tuple(dict.fromkeys(x.strip() for x in text.split(",") if x.strip()))
    bad = [x for x in parts if x not in ("run", "study")]
    if bad or not parts:
        raise argparse.ArgumentTypeError(f"{text!r}: expected run, study or run,study")
    return parts


def run(args: argparse.Namespace, argv: list[str] | None = None,
        ) -> tuple[list[Trial], dict[str, Any]]:
    """Run every section of the ``--parts`` asked for; returns the trials and the summary
    (also written to ``--out``).

    ``argv``: the script's arguments, recorded as the command in the summary.
    """
    import torch
    from tqdm import tqdm

    from rt.deep.run_files import cpu_model

    torch.set_num_threads(1)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="rt-faults-"))
    out.mkdir(parents=True, exist_ok=True)
    parts = getattr(args, "parts", ("run",))
    if "run" in parts:
        for name in ("reference", *SECTIONS):
            if (out / name).exists():
                shutil.rmtree(out / name)
    rng = {s: np.random.default_rng([args.seed, i])
           for i, s in enumerate((*SECTIONS, *STUDY_SECTIONS))}
    total = 0
    if "run" in parts:
        total += (1 + args.kills + args.sigterms + args.flips + (not args.no_end_to_end)
                  + args.truncations + args.disk + args.fuzz + args.mdps + args.text_flips)
    if "study" in parts:
        total += (1 + 2 * args.trials + 3 * args.concurrent_trials + args.file_trials
                  + args.toml_trials)
    bar = tqdm(total=total, disable=args.no_progress, unit="fault", dynamic_ncols=True)
    trials: list[Trial] = []

    def add(t: Trial) -> None:
        trials.append(t)
        bar.set_postfix(section=t.section, unhandled=sum(
            (not x.handled) and x.landed and x.section != "text" for x in trials))
        bar.update(1)

    t0 = time.perf_counter()
    ref = None
    if "run" in parts:
        bar.set_description("reference")
        ref = make_reference(out)
        bar.update(1)
        bar.set_description("kills")
        for i in range(args.kills):
            add(kill_trial(i, rng["kills"], ref, out, signal.SIGKILL,
                           force_write=args.write_first and i == 0, max_kills=args.max_kills))
        bar.set_description("sigterms")
        for i in range(args.sigterms):
            add(kill_trial(i, rng["sigterms"], ref, out, signal.SIGTERM,
                           max_kills=args.max_kills))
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
    study_ref = None
    sources = source_digest()
    if "study" in parts:
        study_ref = study_trials(args, rng, out, add, bar)
    bar.close()

    rows = summarize([t for t in trials if t.section not in STUDY_SECTIONS])
    tot = totals(trials)
    unhandled = [t for t in trials if t.landed and not t.handled and t.section != "text"
                 and not t.extra.get("informational")]
    words = sys.argv[1:] if argv is None else argv
    summary = {"command": shlex.join(["python", "benchmarks/faults.py", *words]),
               "seed": args.seed, "out": str(out), "parts": list(parts),
               "machine": cpu_model(), "date": time.strftime("%Y-%m-%d"),
               "seconds": round(time.perf_counter() - t0, 1),
               "reference": ref.command if ref else "",
               "reference_seconds": round(ref.wall, 2) if ref else None,
               "study_reference": study_ref.commands if study_ref else [],
               "study_reference_seconds": round(study_ref.wall, 1) if study_ref else None,
               "totals": tot, "rows": rows, "study_rows": study_rows(trials),
               "sources_changed": changed_sources(ref.sources if ref else sources),
               "unhandled": [t.__dict__ for t in unhandled],
               "trials": [t.__dict__ for t in trials]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    md = []
    if rows:
        md += [table(rows), "", landing_table(landing_rows(summary["trials"])), ""]
    if summary["study_rows"]:
        md += [study_table(summary["study_rows"]), ""]
    (out / "summary.md").write_text("\n".join(md))
    return trials, summary


def main(argv: list[str] | None = None) -> int:
    """Run, print the summary tables; 0 if every fault was handled, else 1.

    With ``--report SUMMARY_JSON`` print the tables of an earlier run instead.
    """
    args = parse_args(argv)
    if args.report:
        summary = json.loads(Path(args.report).read_text())
        summary["study_rows"] = study_rows([Trial(**t) for t in summary["trials"]
                                            if t["section"] in STUDY_SECTIONS])
    else:
        _, summary = run(args, argv)
    print(f"command: {summary['command']}")
    print(f"machine: {summary.get('machine', '?')}, {summary.get('date', '?')}")
    if summary.get("reference"):
        print(f"reference: {summary['reference']} ({summary['reference_seconds']} s)")
        print(table(summary["rows"]))
        print()
        print(landing_table(landing_rows(summary["trials"])))
        print()
    if summary.get("study_rows"):
        print(f"study reference ({summary['study_reference_seconds']} s for study A):")
        for c in summary["study_reference"]:
            print(f"    {c}")
        print(study_table(summary["study_rows"]))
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
