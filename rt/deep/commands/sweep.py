"""``rt deep sweep``: ``rt deep train`` over a grid of gamma x {with, without r~} x seeds.

The paper's Hopper study (Sec. 5.2, appendix table) is such a grid: 8 discounts, finite-horizon
TD3 with and without reward tweaking, 5 seeds.  This command runs any grid of it as separate
``rt deep train`` processes, ``jobs`` at a time (one torch thread each: on a CPU, one run per
core), each in its own run folder ``<out>/g<gamma>-<tweak|no-tweak>-s<seed>``, with its log in
``<out>/logs/``.  At the end it prints the table of :mod:`rt.deep.commands.compare` and writes
the learning curves of every group (``<out>/learning_curves.png``).

Re-running the same command is safe and is how a sweep is continued:

* a finished run (``final.json``) is reused, but only if its saved config equals the one the
  sweep would run (otherwise ``ValueError`` names the run and the differing options);
* an interrupted run (``checkpoint.pt`` without ``final.json``) continues with ``--resume``;
* a run that another sweep is training (its folder's lock is held) is skipped;
* Ctrl-C (or SIGTERM) passes SIGTERM on to the running trainings, which write a checkpoint
  before they exit (see ``rt deep train``); run the command again to continue.

Options that are not part of the grid go to every run through ``--train-args`` (a string, as
typed after ``rt deep train``), e.g. ``--train-args "--td3-compile --tweak-compile"``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from rt.config import add_dataclass_args, from_namespace
from rt.deep import runs
from rt.deep.train import RUN_ONLY, TrainConfig

__all__ = ["Config", "Run", "plan", "run"]

#: TrainConfig fields the sweep sets itself (not allowed in ``train_args``).
GRID_FIELDS = ("env", "gamma", "seed", "tweak", "total_steps", "run_dir", "resume", "overwrite",
               "progress")
#: The sweep's own lock in a run folder (held by the sweep while it trains the run).
SWEEP_LOCK = ".sweep.lock"
#: Fields that may differ between a saved run and the sweep's config of it.
IGNORED = RUN_ONLY


@dataclass
class Config:
    env: str = field(default="Hopper-v5", metadata={"help": "gymnasium environment id"})
    gammas: tuple[float, ...] = field(default=(0.95, 0.99), metadata={
        "help": "discounts of the agent"})
    seeds: tuple[int, ...] = field(default=(0, 1), metadata={"help": "seeds"})
    tweak: str = field(default="both", metadata={
        "help": "both: each gamma and seed with and without reward tweaking; on; off",
        "choices": ("both", "on", "off")})
    total_steps: int = field(default=200_000, metadata={"help": "environment steps per run"})
    jobs: int = field(default=2, metadata={
        "help": "runs at a time (one torch thread each; at most one per core)"})
    out: str = field(default="runs/sweep", metadata={"help": "folder for the run folders"})
    train_args: str = field(default="--td3-compile --tweak-compile", metadata={
        "help": "further rt deep train options for every run, as one string"})
    figure: str = field(default="", metadata={
        "help": "learning-curve figure (default <out>/learning_curves.png)"})
    dry_run: bool = field(default=False, metadata={
        "help": "print each run's status and command, run nothing"})

    def __post_init__(self) -> None:
        if not self.gammas:
            raise ValueError("gammas is empty: pass at least one discount")
        if not self.seeds:
            raise ValueError("seeds is empty: pass at least one seed")
        if self.tweak not in ("both", "on", "off"):
            raise ValueError(f"tweak={self.tweak!r}, expected 'both', 'on' or 'off'")
        if self.total_steps < 1:
            raise ValueError(f"total_steps={self.total_steps}, expected >= 1")
        if self.jobs < 1:
            raise ValueError(f"jobs={self.jobs}, expected >= 1")


@dataclass(frozen=True)
class Run:
    """One cell of the grid: its folder, its training config, its status and command."""

    name: str
    run_dir: Path
    config: TrainConfig
    status: str  # "new", "resume" or "done"
    argv: tuple[str, ...]  # the rt deep train arguments


def _train_config(argv: list[str]) -> TrainConfig:
    parser = argparse.ArgumentParser(prog="rt deep train", exit_on_error=False,
                                     allow_abbrev=False)
    add_dataclass_args(parser, TrainConfig)
    try:
        ns, unknown = parser.parse_known_args(argv)
    except argparse.ArgumentError as e:
        raise ValueError(f"train_args: rt deep train rejects it: {e}") from None
    if unknown:
        raise ValueError(f"train_args: rt deep train has no option {unknown[0]!r} "
                         f"(see rt deep train --help); arguments {shlex.join(argv)!r}")
    return from_namespace(TrainConfig, ns)


def _check_train_args(train_args: list[str]) -> None:
    for tok in train_args:
        opt = tok.split("=", 1)[0]
        for f in GRID_FIELDS:
            flag = "--" + f.replace("_", "-")
            if opt in (flag, "--no-" + f.replace("_", "-")):
                raise ValueError(f"train_args contains {opt!r}: the sweep sets {f} itself "
                                 "(use its own option instead)")


def _check_grid(tc: TrainConfig, env: str, gamma: float, seed: int, tweak: bool,
                total_steps: int, run_dir: Path) -> None:
    """The parsed run config must hold the grid's values (an option in ``train_args`` that
    reached a grid field some other way would silently make two cells one run)."""
    want = {"env": env, "gamma": float(gamma), "seed": seed, "tweak": tweak,
            "total_steps": total_steps, "run_dir": str(run_dir)}
    got = {"env": tc.env, "gamma": tc.gamma, "seed": tc.seed, "tweak": tc.tweak,
           "total_steps": tc.total_steps, "run_dir": tc.run.run_dir}
    bad = {k: (got[k], v) for k, v in want.items() if got[k] != v}
    if bad:
        detail = ", ".join(f"{k}={a!r} instead of {b!r}" for k, (a, b) in bad.items())
        raise ValueError(f"train_args overrides the grid ({detail}): remove it from train_args")


def _status(run_dir: Path, cfg: TrainConfig) -> str:
    if (run_dir / runs.FINAL).exists():
        try:
            runs.check_resumable(run_dir, cfg, ignore=IGNORED)
        except ValueError as e:
            detail = str(e).split("config differs ", 1)[-1]
            raise ValueError(f"{run_dir} holds a finished run with another config {detail}: "
                             "choose another --out, or remove the folder to run it "
                             "again") from None
        return "done"
    if (run_dir / runs.CHECKPOINT).exists():
        return "resume"  # rt deep train --resume checks the config itself
    return "new"


def plan(cfg: Config) -> list[Run]:
    """The grid's runs in order (gamma, then with/without r~, then seed), with their status.

    Raises ``ValueError`` for a bad ``train_args`` or a finished run with a different config.
    """
    extra = shlex.split(cfg.train_args)
    _check_train_args(extra)
    tweaks = {"both": (True, False), "on": (True,), "off": (False,)}[cfg.tweak]
    out = []
    for gamma in cfg.gammas:
        for tweak in tweaks:
            for seed in cfg.seeds:
                name = runs.run_name(gamma, tweak, seed)
                run_dir = Path(cfg.out) / name
                argv = ["--env", cfg.env, "--gamma", repr(float(gamma)), "--seed", str(seed),
                        "--tweak" if tweak else "--no-tweak", "--total-steps",
                        str(cfg.total_steps), "--no-progress", "--run-dir", str(run_dir), *extra]
                tc = _train_config(argv)
                _check_grid(tc, cfg.env, gamma, seed, tweak, cfg.total_steps, run_dir)
                status = _status(run_dir, tc)
                if status == "resume":
                    argv.append("--resume")
                out.append(Run(name, run_dir, tc, status, tuple(argv)))
    return out


def _lock(run_dir: Path) -> runs.RunLock | None:
    """The sweep's lock ``run_dir/.sweep.lock`` while it trains the run (None if another
    sweep holds it, or if a trainer -- an orphan of a killed sweep, say -- holds the run's
    own lock :class:`rt.deep.runs.RunLock`)."""
    try:
        runs.RunLock(run_dir).acquire().release()  # is a trainer already in there?
        return runs.RunLock(run_dir, SWEEP_LOCK).acquire()
    except runs.RunFolderError:
        return None


def _die_with_parent() -> None:
    """``preexec_fn`` of a training child: SIGTERM it when the sweep dies (Linux
    ``PR_SET_PDEATHSIG``; a SIGTERM-ed run checkpoints and exits), so that a ``kill -9`` of
    the sweep leaves no orphans training on. Elsewhere: nothing."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


def _final_line(run_dir: Path) -> str:
    try:
        final = runs.read_json(run_dir / runs.FINAL)
        return f"last {final['last']['mean']:.1f}, best {final['best']['mean']:.1f}"
    except (OSError, KeyError, ValueError):
        return f"stopped before the end (no {runs.FINAL}; run the sweep again to continue)"


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def run(cfg: Config) -> int:
    """Run the grid (``jobs`` at a time), then compare; returns 1 if any run failed."""
    from tqdm import tqdm

    runs_ = plan(cfg)
    out = Path(cfg.out)
    todo = [r for r in runs_ if r.status != "done"]
    print(f"sweep {cfg.env}: {len(runs_)} runs in {out} ({len(runs_) - len(todo)} done, "
          f"{sum(r.status == 'resume' for r in todo)} to resume, "
          f"{sum(r.status == 'new' for r in todo)} new), {cfg.jobs} at a time")
    if cfg.dry_run:
        for r in runs_:
            print(f"{r.status:>6}  rt deep train {shlex.join(r.argv)}")
        return 0
    (out / "logs").mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2) + "\n")
    failed: list[str] = []
    main_thread = threading.current_thread() is threading.main_thread()
    previous = (signal.signal(signal.SIGTERM, _raise_interrupt)  # SIGTERM: as Ctrl-C
                if main_thread else None)
    running: dict[str, tuple[subprocess.Popen, object, float]] = {}
    queue = list(todo)
    bar = tqdm(total=len(runs_), initial=len(runs_) - len(todo), unit="run", dynamic_ncols=True,
               disable=not sys.stderr.isatty())
    try:
        while queue or running:
            while queue and len(running) < cfg.jobs:
                r = queue.pop(0)
                lock = _lock(r.run_dir)
                if lock is None:
                    print(f"skip   {r.name}: another process is training it (its lock is "
                          "held); run the sweep again when it has stopped")
                    bar.update(1)
                    continue
                log = (out / "logs" / f"{r.name}.log").open("a")
                cmd = [sys.executable, "-m", "rt.cli", "deep", "train", *r.argv]
                log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(cmd)}\n")
                log.flush()
                proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                        preexec_fn=_die_with_parent)
                log.close()
                running[r.name] = (proc, lock, time.perf_counter())
                print(f"start  {r.name} ({r.status})", flush=True)
            time.sleep(0.2)
            for name, (proc, lock, t0) in list(running.items()):
                if proc.poll() is None:
                    continue
                lock.release()
                del running[name]
                bar.update(1)
                wall = time.perf_counter() - t0
                if proc.returncode == 0:
                    print(f"done   {name} in {wall:.0f} s: {_final_line(out / name)}", flush=True)
                else:
                    failed.append(name)
                    print(f"FAILED {name} (exit {proc.returncode}): see "
                          f"{out / 'logs' / (name + '.log')}", flush=True)
    except KeyboardInterrupt:
        for proc, _lock_file, _ in running.values():
            proc.send_signal(signal.SIGTERM)  # each run checkpoints, then exits
        for proc, _lock_file, _ in running.values():
            proc.wait()
        print("interrupted: the running trainings wrote checkpoints; run the same command "
              "again to continue", file=sys.stderr)
        return 130
    finally:
        bar.close()
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    finished = [str(r.run_dir) for r in runs_ if (r.run_dir / runs.EVALS).exists()]
    if finished:
        from rt.deep.commands import compare

        figure = cfg.figure or str(out / "learning_curves.png")
        compare.run(compare.Config(runs=tuple(finished), out=figure,
                                   title=f"{cfg.env}, {cfg.total_steps} steps"))
    if failed:
        print(f"{len(failed)} run(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
