"""The engines that train a study's planned runs (``rt deep sweep --engine local|ray``).

:func:`run_local` (a process pool, ``--jobs`` at a time) and :func:`run_ray` (one Ray task
per run, on a local instance or a cluster: :func:`ray_connect`, :func:`check_ray_address`)
train the :class:`rt.deep.planning.PlannedRun` s that are not done; both start ``rt deep
train`` as a child process per run (per group of seeds with ``--stack-seeds``:
:func:`seed_groups`), so the run's own lock (:class:`rt.deep.runs.RunLock`) and checkpoints
protect it whichever engine runs it. A sweep holds each run's ``.sweep.lock`` while it trains
it (:func:`_claim`) and skips a run another process holds or another study took over.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rt.config import flatten
from rt.deep import run_files, runs
from rt.deep.config import TrainConfig
from rt.deep.planning import (
    STUDY_FILE,
    SWEEP_LOCK,
    PlannedRun,
    _jsonable,
    _status,
    _stored_runs,
    start_flags,
)

__all__ = ["check_ray_address", "final_line", "ray_connect", "run_local", "run_ray",
           "seed_groups"]


def _claim(r: PlannedRun, bar, skipped: list[str]) -> runs.RunLock | None:
    """The lock of run ``r`` for this sweep, or None (said, counted on ``bar`` and added to
    ``skipped``) when another process is training it, or when, since the plan, another
    sweep took it over (:func:`_taken`); None too (said and counted, not skipped) when
    another sweep of this study finished it meanwhile."""
    lock = _lock(r.run_dir)
    why = "another process is training it (its lock is held)" if lock is None else _taken(r)
    if lock is not None and not why and (r.run_dir / runs.FINAL).exists():
        lock.release()
        print(f"done   {r.name}: finished by another sweep meanwhile", flush=True)
        bar.update(1)
        return None
    if why:
        if lock is not None:
            lock.release()
        again = "; run the sweep again when it has stopped" if lock is None else ""
        print(f"skip   {r.name}: {why}{again}")
        bar.update(1)
        skipped.append(r.name)
        return None
    return lock


def _taken(r: PlannedRun) -> str:
    """Why this sweep must not train ``r`` although it holds its lock now ("" if it may):
    since the plan, the folder got a run of another config, or ``study.json`` lists the
    run under another study (with other fixed options: a sweep of that study took the
    folder over)."""
    out = r.run_dir.parent
    try:
        _status(r.run_dir, r.config)
        entry = _stored_runs(out).get(r.name)
    except ValueError as e:
        return str(e)
    if entry is None:
        return ""
    default = {k: _jsonable(v) for k, v in flatten(TrainConfig()).items()}
    mine = {k: _jsonable(v) for k, v in r.fixed.items()}
    theirs = entry[1]
    differ = sorted(k for k in {*theirs, *mine}
                    if theirs.get(k, default.get(k)) != mine.get(k, default.get(k)))
    if not differ:
        return ""
    detail = ", ".join(f"{k}: {theirs.get(k, default.get(k))!r} there vs "
                       f"{mine.get(k, default.get(k))!r} here" for k in differ)
    return (f"{out / STUDY_FILE} lists it under another study (fixed {detail}), whose sweep "
            "took the folder over")


def _lock(run_dir: Path) -> runs.RunLock | None:
    """The sweep's lock ``run_dir/.sweep.lock`` while it trains the run (None if another
    sweep holds it, or if a trainer -- an orphan of a killed sweep, say -- holds the run's
    own lock :class:`rt.deep.runs.RunLock`)."""
    try:
        runs.RunLock(run_dir).acquire().release()  # is a trainer already in there?
        return runs.RunLock(run_dir, SWEEP_LOCK).acquire()
    except runs.RunFolderError:
        return None


def _die_with_parent(parent: int | None = None) -> None:
    """``preexec_fn`` of a training child: SIGTERM it when its parent dies (Linux
    ``PR_SET_PDEATHSIG``; a SIGTERM-ed run checkpoints and exits), so that a ``kill -9`` of
    the sweep (or of a Ray worker) leaves no orphans training on. A parent that died between
    the ``fork`` and the ``prctl`` sends no signal: the child then sees another parent pid
    than ``parent`` and exits before it starts training. Elsewhere: nothing."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if parent is not None and os.getppid() != parent:
        os._exit(1)


def _start(argv: Sequence[str], log_path: Path) -> subprocess.Popen:
    """``rt deep train argv`` as a child (dies with this process), output appended to
    ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "rt.cli", "deep", "train", *argv]
    with log_path.open("a") as log:
        log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(cmd)}\n")
        log.flush()
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                preexec_fn=functools.partial(_die_with_parent, os.getpid()))


def final_line(run_dir: Path) -> str:
    """``last ..., best ...`` of a finished run, or why there is none."""
    try:
        final = run_files.read_json(run_dir / runs.FINAL)
        return f"last {final['last']['mean']:.1f}, best {final['best']['mean']:.1f}"
    except (OSError, KeyError, ValueError, TypeError):
        return f"stopped before the end (no {runs.FINAL}; run the sweep again to continue)"


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


@contextlib.contextmanager
def _sigterm_as_interrupt():
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if main_thread else None
    try:
        yield
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _progress(total: int, initial: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="run", dynamic_ncols=True,
                disable=not sys.stderr.isatty())


def _report(name: str, rc: int, wall: float, run_dir: Path, log: Path,
            failed: list[str]) -> None:
    if rc == 0:
        print(f"done   {name} in {wall:.0f} s: {final_line(run_dir)}", flush=True)
    else:
        failed.append(name)
        print(f"FAILED {name} (exit {rc}): see {log}", flush=True)


def _without(argv: Sequence[str], *flags: str) -> tuple[str, ...]:
    """``argv`` without the given options and their values (``--seed 3``)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in flags:
            skip = True
            continue
        out.append(a)
    return tuple(out)


def seed_groups(todo: Sequence[PlannedRun], stack: bool) -> list[list[PlannedRun]]:
    """The runs to train, in groups of one process each: one run per group, or with
    ``stack`` the runs that differ only in their seed (same options, same start flags,
    folders ``<name>-s<seed>`` side by side), in plan order, for ``rt deep train --seeds``
    (:mod:`rt.deep.multiseed`)."""
    if not stack:
        return [[r] for r in todo]
    groups: dict[Any, list[PlannedRun]] = {}
    for r in todo:
        suffix = f"-s{r.seed}"
        if not r.name.endswith(suffix):  # a name made unique otherwise: alone
            groups[("alone", r.name)] = [r]
            continue
        key = (_without(r.base_argv, "--seed", "--run-dir"), tuple(start_flags(r.run_dir)),
               r.run_dir.parent, r.name[:-len(suffix)])
        groups.setdefault(key, []).append(r)
    return list(groups.values())


def _group_argv(group: Sequence[PlannedRun]) -> list[str]:
    """``rt deep train``'s arguments for a group of :func:`seed_groups`."""
    r = group[0]
    if len(group) == 1:
        return [*r.base_argv, *start_flags(r.run_dir)]
    stem = r.name[:-len(f"-s{r.seed}")]
    pattern = str(r.run_dir.parent / f"{stem}-s{{seed}}")
    return [*_without(r.base_argv, "--seed", "--run-dir"), "--seeds",
            ",".join(str(g.seed) for g in group), "--run-dir", pattern,
            *start_flags(r.run_dir)]


def _group_name(group: Sequence[PlannedRun]) -> str:
    r = group[0]
    if len(group) == 1:
        return r.name
    return f"{r.name[:-len(f'-s{r.seed}')]}-s{','.join(str(g.seed) for g in group)}"


def run_local(planned: list[PlannedRun], out: Path, jobs: int, *, stack_seeds: bool = False
              ) -> tuple[list[str], bool, list[str]]:
    """Train the runs that are not done, ``jobs`` child processes at a time.

    Parameters
    ----------
    planned : the runs of :func:`rt.deep.planning.plan`.
    out : the study folder (logs in ``out/logs``).
    jobs : trainings (processes) at a time.
    stack_seeds : train the seeds of each cell in one process, their networks stacked
        (``rt deep train --seeds``, :mod:`rt.deep.multiseed`; :func:`seed_groups`).

    Returns
    -------
    (failed, interrupted, skipped) : names of the runs that failed; whether Ctrl-C /
        SIGTERM stopped the sweep (it passed SIGTERM on to the running trainings, which
        checkpoint and exit); names of the runs skipped because another process held them.
    """
    todo = [r for r in planned if r.status != "done"]
    failed: list[str] = []
    skipped: list[str] = []
    running: dict[str, tuple[subprocess.Popen, list[runs.RunLock], float, list[PlannedRun]]] = {}
    queue = seed_groups(todo, stack_seeds)
    bar = _progress(len(planned), len(planned) - len(todo))
    with _sigterm_as_interrupt():
        try:
            while queue or running:
                while queue and len(running) < jobs:
                    group = queue.pop(0)
                    claimed = [(r, _claim(r, bar, skipped)) for r in group]
                    group = [r for r, lock in claimed if lock is not None]
                    locks = [lock for _, lock in claimed if lock is not None]
                    if not group:
                        continue
                    name = _group_name(group)
                    proc = _start(_group_argv(group), out / "logs" / f"{name}.log")
                    running[name] = (proc, locks, time.perf_counter(), group)
                    print(f"start  {name} ({', '.join(dict.fromkeys(r.status for r in group))}"
                          f"{f'; {len(group)} seeds in one process' if len(group) > 1 else ''})",
                          flush=True)
                time.sleep(0.2)
                for name, (proc, locks, t0, group) in list(running.items()):
                    if proc.poll() is None:
                        continue
                    for lock in locks:
                        lock.release()
                    del running[name]
                    bar.update(len(group))
                    for r in group:
                        _report(r.name, proc.returncode, time.perf_counter() - t0, r.run_dir,
                                out / "logs" / f"{name}.log", failed)
        except KeyboardInterrupt:
            for proc, *_ in running.values():
                proc.send_signal(signal.SIGTERM)  # each run checkpoints, then exits
            for proc, locks, *_ in running.values():
                proc.wait()
                for lock in locks:
                    lock.release()
            return failed, True, skipped
        finally:
            bar.close()
    return failed, False, skipped


# ------------------------------------------------------------------------------- ray
def check_ray_address(address: str, timeout: float = 3.0) -> None:
    """``ValueError`` naming ``address`` if nothing answers there within ``timeout`` s
    (``HOST:PORT``, or ``ray://HOST:PORT`` for Ray Client; ``auto`` is left to Ray)."""
    import socket

    if address in ("", "auto"):
        return
    text = address
    default_port = 6379
    if text.startswith("ray://"):
        text, default_port = text[len("ray://"):], 10001
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = text, str(default_port)
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"ray_address={address!r}: expected HOST:PORT, e.g. "
                         "10.0.0.1:6379") from None
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=timeout):
            pass
    except OSError as e:
        raise ValueError(f"ray_address={address!r} does not answer ({e.strerror or e}): start "
                         "the head with `ray start --head --port=6379` (see docs/cluster.md), "
                         "or leave --ray-address out for a local Ray instance") from None


def _ray_task(base_argv: list[str], run_dir: str, log: str, lock_wait: float = 120.0
              ) -> tuple[str, int]:
    """One run on a Ray worker: ``rt deep train`` as a child (``--resume`` after a
    checkpoint, so a retried task continues a preempted run). Returns (status, exit code):
    ``done`` (finished before), ``busy`` (another trainer held the run's lock for
    ``lock_wait`` s) or ``ran``."""
    with contextlib.suppress(ValueError):  # (not the main thread: nothing to do)
        # ray.cancel raises KeyboardInterrupt through SIGINT's handler: restore it where the
        # worker inherited SIGINT ignored (a sweep started in the background by a script)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    path = Path(run_dir)
    if (path / runs.FINAL).exists():
        return "done", 0
    deadline = time.monotonic() + lock_wait
    while True:  # a preempted attempt's child may still be writing its checkpoint
        try:
            runs.RunLock(path).acquire().release()
            break
        except runs.RunFolderError:
            if time.monotonic() > deadline:
                return "busy", 0
            time.sleep(0.5)
    if (path / runs.FINAL).exists():
        return "done", 0
    proc = _start([*base_argv, *start_flags(path)], Path(log))
    try:
        while proc.poll() is None:  # (not proc.wait(): ray.cancel's KeyboardInterrupt is
            time.sleep(0.2)          # raised only while Python bytecode runs)
        return "ran", proc.returncode
    except KeyboardInterrupt:  # ray.cancel: the training checkpoints, then stops
        proc.send_signal(signal.SIGTERM)
        while proc.poll() is None:
            with contextlib.suppress(KeyboardInterrupt):
                time.sleep(0.2)
        raise


def ray_connect(address: str = "", num_cpus: int | None = None) -> bool:
    """Connect to Ray (``address``: a cluster's head; ``""``: start a local instance of
    ``num_cpus`` CPUs) unless this process is connected already; returns whether it
    connected now. ``ValueError`` naming the address when ``ray.init`` fails (``rt deep
    sweep`` calls it before it writes anything)."""
    import ray

    if ray.is_initialized():
        return False
    try:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ValueError(f"ray_address={address!r}: ray.init failed ({e})") from None
    return True


def run_ray(planned: list[PlannedRun], out: Path, *, address: str = "", max_retries: int = 3,
            num_cpus: int | None = None, num_gpus: float = 0.0
            ) -> tuple[list[str], bool, list[str]]:
    """Train the runs that are not done as Ray tasks (see :func:`_ray_task`).

    Parameters
    ----------
    planned : the runs of :func:`rt.deep.planning.plan`; their folders must be on storage
        every worker reads and writes at the same (absolute) path.
    out : the study folder (logs in ``out/logs``).
    address : the cluster's head (``HOST:6379``); ``""``: a local instance of ``num_cpus``
        CPUs (an instance this process already started is used as it is).
    max_retries : retries of a task whose worker died (the retry resumes the run).
    num_cpus, num_gpus : CPUs of a local instance; GPUs reserved per run.

    Returns
    -------
    (failed, interrupted, skipped) : as :func:`run_local` (Ctrl-C / SIGTERM cancel the
        tasks, whose trainings checkpoint and exit).
    """
    import ray

    todo = [r for r in planned if r.status != "done"]
    started = ray_connect(address, num_cpus)
    skipped: list[str] = []
    task = ray.remote(num_cpus=1, num_gpus=num_gpus, max_retries=max_retries)(_ray_task)
    failed: list[str] = []
    bar = _progress(len(planned), len(planned) - len(todo))
    pending: dict[Any, tuple[PlannedRun, runs.RunLock, float]] = {}
    try:
        with _sigterm_as_interrupt():
            try:
                for r in todo:
                    lock = _claim(r, bar, skipped)
                    if lock is None:
                        continue
                    ref = task.remote(list(r.base_argv), str(r.run_dir),
                                      str(out / "logs" / f"{r.name}.log"))
                    pending[ref] = (r, lock, time.perf_counter())
                    print(f"submit {r.name} ({r.status})", flush=True)
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                    for ref in ready:
                        r, lock, t0 = pending.pop(ref)
                        lock.release()
                        bar.update(1)
                        try:
                            status, rc = ray.get(ref)
                        except Exception as e:  # noqa: BLE001 - a task that failed for good
                            print(f"FAILED {r.name}: {type(e).__name__}: "
                                  f"{str(e).strip().splitlines()[-1][:300]}", flush=True)
                            failed.append(r.name)
                            continue
                        if status == "busy":
                            print(f"skip   {r.name}: another process is training it (its lock "
                                  "is held); run the sweep again when it has stopped")
                            skipped.append(r.name)
                            continue
                        _report(r.name, rc, time.perf_counter() - t0, r.run_dir,
                                out / "logs" / f"{r.name}.log", failed)
            except KeyboardInterrupt:
                for ref in pending:
                    ray.cancel(ref)  # the task SIGTERMs its training: it checkpoints
                with contextlib.suppress(Exception):
                    ray.wait(list(pending), num_returns=len(pending), timeout=120)
                for _r, lock, _t0 in pending.values():
                    lock.release()
                return failed, True, skipped
    finally:
        bar.close()
        if started:
            ray.shutdown()
    return failed, False, skipped
