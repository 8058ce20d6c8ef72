"""``rt deep sweep``: ``rt deep train`` over a grid of any of its options x seeds.

An axis of the grid is any option of ``rt deep train`` (``env``, ``gamma``, ``tweak_lr``,
``hidden``, ...) or ``method``, the named presets of :mod:`rt.deep.presets` (``td3``, ``rt``,
...), so that a study reads like the paper's table::

    rt deep sweep --grid method=td3,rt --grid gamma=0.95,0.99 --seeds 0-4 \\
        --train-args "--total-steps 200000 --td3-compile --tweak-compile" --out runs/s
    rt deep sweep --study studies/paper-hopper.toml          # the same, from a TOML file

Values are typed as ``rt deep train`` types them (``true``/``false`` for a switch, ``"64 64"``
for a list option); seeds as ``0-4`` or ``0,1,2``. Options that are not axes go to every run
through ``--train-args`` (one string, as typed after ``rt deep train``) or the study file's
``[train]`` table (see :mod:`rt.deep.study`). Each run gets its own folder
``<out>/[<env>-]<method>-g<gamma>[-<axis><value>...]-s<seed>`` and its log in
``<out>/logs/``; ``<out>/study.json`` records the grid and the runs for ``rt deep report``.
``--dry-run`` prints each run's folder, status (new / resume / done) and command, and under
an interrupted run how far it got (its last evaluation's step and return).

Engines: ``--engine local`` (the default) runs ``--jobs`` trainings at a time on this
machine; ``--engine ray`` runs one Ray task per run (``num_cpus=1``), on a local Ray instance
or on the cluster at ``--ray-address HEAD:6379`` (``--out`` on a filesystem all nodes share;
see ``docs/cluster.md``). A task whose worker dies is retried (``--max-retries``) and resumes
from the run's last checkpoint.

Re-running the same command is safe and is how a sweep is continued:

* a finished run (``final.json``) is reused, but only if its saved config equals the one the
  sweep would run (otherwise ``ValueError`` names the run and the differing options; so does
  a stored ``study.json`` whose run of that folder had other grid values or fixed options);
* an interrupted run (``checkpoint.pt`` without ``final.json``) continues with ``--resume``;
* a run that another sweep (or an orphaned trainer) is training (its lock is held) is skipped;
  so is a run that ``study.json`` lists under another study (other fixed options: a sweep of
  that study, started meanwhile, took the folder name over first), which the closing table
  then leaves out; a run another sweep finished meanwhile is not started again;
* Ctrl-C (or SIGTERM) passes SIGTERM on to the running trainings, which write a checkpoint
  before they exit (see ``rt deep train``); a ``kill -9`` of the sweep SIGTERMs them too.

At the end it prints the table of :mod:`rt.deep.commands.compare`, writes the learning curves
(``<out>/learning_curves.png``) and the ``rt deep report`` command of the study.
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path

from rt.deep import engines, planning, runs, study
from rt.deep.planning import PlannedRun

__all__ = ["Config", "command_line", "expand_argv", "plan", "run"]

ENGINES = ("local", "ray")
#: The default folder of a sweep without ``--out`` and without ``out`` in its study file.
DEFAULT_OUT = "runs/sweep"


@dataclass
class Config:
    grid: tuple[str, ...] = field(default=(), metadata={
        "help": "axes of the grid, each AXIS=V1,V2,...: AXIS is any rt deep train option "
                "(gamma, env, tweak_lr, hidden='64 64', tweak=true, ...) or 'method' (the "
                "presets td3, rt, ...); repeat --grid, or give several, for more axes; none: the "
                "study file's [grid]"})
    seeds: tuple[str, ...] = field(default=(), metadata={
        "help": "seeds of every cell: 0-4, 0,1,2 or 0 1 2; none: the study file's seeds, or 0"})
    study: str = field(default="", metadata={
        "help": "a TOML study file ([grid], [train], seeds, out; see studies/*.toml); "
                "--grid, --seeds, --train-args and --out win over it"})
    train_args: str = field(default="", metadata={
        "help": "further rt deep train options for every run, as one string, e.g. "
                "'--total-steps 200000 --td3-compile'"})
    reward_from_study: str = field(default="", metadata={
        "help": "a study folder of finished r~ runs: train fresh agents on their frozen r~ "
                "(the grid's reward_from axis names their methods, e.g. reward_from=rt, and "
                "an optional reward_from_seed axis their seeds; default: each run's own)"})
    out: str = field(default="", metadata={
        "help": f"folder for the run folders; none: the study file's out, or {DEFAULT_OUT} "
                "(with --engine ray: a path every node shares)"})
    engine: str = field(default="local", metadata={
        "help": "local: --jobs trainings at a time here; ray: one Ray task per run",
        "choices": ENGINES})
    jobs: int = field(default=2, metadata={
        "help": "runs at a time (one torch thread each; at most one per core); with --engine "
                "ray and no --ray-address: the CPUs of the local Ray instance"})
    stack_seeds: bool = field(default=False, metadata={
        "help": "with --engine local: train the seeds of each cell in one process, their "
                "networks stacked (rt deep train --seeds; faster for small networks, not "
                "bit-identical to single runs)"})
    ray_address: str = field(default="", metadata={
        "help": "with --engine ray: the cluster's head, HOST:6379; none: start a local "
                "instance"})
    max_retries: int = field(default=3, metadata={
        "help": "with --engine ray: retries of a run whose worker died (it resumes from its "
                "last checkpoint)"})
    ray_gpus: float = field(default=0.0, metadata={
        "help": "with --engine ray: GPUs Ray reserves for each run (0.25: four runs share "
                "one GPU)"})
    figure: str = field(default="", metadata={
        "help": "learning-curve figure; none: <out>/learning_curves.png"})
    dry_run: bool = field(default=False, metadata={
        "help": "print each run's folder, status and command; run and write nothing"})

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ValueError(f"engine={self.engine!r}, expected 'local' or 'ray'")
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ValueError(f"jobs={self.jobs!r}, expected an integer >= 1")
        if (isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int)
                or self.max_retries < 0):
            raise ValueError(f"max_retries={self.max_retries!r}, expected an integer >= 0")
        if (isinstance(self.ray_gpus, bool) or not isinstance(self.ray_gpus, (int, float))
                or not 0 <= self.ray_gpus <= 64):
            raise ValueError(f"ray_gpus={self.ray_gpus!r}, expected a number in [0, 64]")
        if self.stack_seeds and self.engine != "local":
            raise ValueError("stack_seeds=True needs --engine local (a Ray task is one run)")
        if self.ray_address and self.engine != "ray":
            raise ValueError(f"ray_address={self.ray_address!r} needs --engine ray")
        if isinstance(self.grid, str) or isinstance(self.seeds, (str, int)):
            raise ValueError("grid and seeds are lists of strings, e.g. grid=('gamma=0.9',)")


def expand_argv(argv: list[str]) -> list[str]:
    """``--grid A=.. --grid B=..`` -> ``--grid A=.. B=..`` (every ``--grid`` adds axes; the
    option itself takes several values, and a second one would replace the first)."""
    out: list[str] = []
    specs: list[str] = []
    at = -1
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--train-args" and i + 1 < len(argv):  # its value is never a --grid
            out += argv[i:i + 2]
            i += 2
            continue
        if tok == "--grid" or tok.startswith("--grid="):
            if at < 0:
                at = len(out)
            if tok.startswith("--grid="):
                specs.append(tok.split("=", 1)[1])
            i += 1
            while i < len(argv) and not argv[i].startswith("-"):
                specs.append(argv[i])
                i += 1
            continue
        out.append(tok)
        i += 1
    if at >= 0:
        out[at:at] = ["--grid", *specs] if specs else ["--grid"]
    return out


def _out(cfg: Config, data: dict) -> Path:
    out = Path(cfg.out or data.get("out") or DEFAULT_OUT)
    return out.resolve() if cfg.engine == "ray" else out


def command_line(cfg: Config) -> str:
    """The ``rt deep sweep`` command line of ``cfg`` (options at their default left out)."""
    argv = ["rt", "deep", "sweep"]
    default = Config()
    for f in fields(Config):
        v = getattr(cfg, f.name)
        if v == getattr(default, f.name):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(v, bool):
            argv.append(flag if v else "--no-" + flag[2:])
        elif isinstance(v, tuple):
            argv += [flag, *map(str, v)]
        elif isinstance(v, str):
            argv.append(f"{flag}={v}")
        else:
            argv += [flag, str(v)]
    return shlex.join(argv)


def load(cfg: Config) -> tuple[study.Study, Path]:
    """The study of ``cfg`` (its file and command line) and its folder; ``ValueError`` for
    bad input (see :func:`rt.deep.study.make_study`)."""
    s, data = study.make_study(study_file=cfg.study, grid=cfg.grid, seeds=cfg.seeds,
                               train_args=cfg.train_args,
                               reward_from_study=cfg.reward_from_study)
    return s, _out(cfg, data)


def plan(cfg: Config) -> list[PlannedRun]:
    """The runs of ``cfg``'s grid in order, with their status (see :func:`rt.deep.planning.plan`).

    Raises ``ValueError`` for a bad axis, value, ``train_args`` or a folder that holds a run
    of another config; nothing is written.
    """
    s, out = load(cfg)
    return planning.plan(s, out)


def run(cfg: Config) -> int:
    """Plan the grid, write ``study.json``, train what is not done, then compare.

    Returns 0, 1 if any run failed, 3 if runs were skipped because another process was
    training them (they are not finished), 130 if interrupted (the runs checkpointed). The
    closing table and figure show the finished runs only.
    """
    s, out = load(cfg)
    planned = planning.plan(s, out)
    todo = [r for r in planned if r.status != "done"]
    envs = ", ".join(dict.fromkeys(r.config.env for r in planned))
    where = f"{cfg.jobs} at a time" if cfg.engine == "local" else \
        f"on Ray ({cfg.ray_address or 'a local instance'})"
    print(f"sweep {envs}: {len(planned)} runs in {out} ({len(planned) - len(todo)} done, "
          f"{sum(r.status == 'resume' for r in todo)} to resume, "
          f"{sum(r.status == 'new' for r in todo)} new), {where}")
    notes = dict.fromkeys((r.method, k, a, b) for r in planned for k, (a, b) in r.overrides.items())
    for method, k, a, b in notes:
        print(f"note   {method}: {k}={b!r} replaces the preset's {k}={a!r}")
    if cfg.dry_run:
        for r in planned:
            print(f"{r.status:>6}  {r.run_dir}  rt deep train {shlex.join(r.argv)}")
            if r.status == "resume":
                print(f"{'':>6}  ({planning.progress(r.run_dir, r.config.total_steps)})")
        return 0
    started = False
    if cfg.engine == "ray":  # before anything is written
        import importlib.util

        engines.check_ray_address(cfg.ray_address)
        if importlib.util.find_spec("ray") is None:
            raise ValueError('engine=\'ray\' needs Ray: pip install "reward-tweaking[cluster]"')
        started = engines.ray_connect(cfg.ray_address, cfg.jobs)
    try:
        (out / "logs").mkdir(parents=True, exist_ok=True)
        planning.write_study(s, planned, out, command_line(cfg))
        if cfg.engine == "ray":
            failed, interrupted, skipped = engines.run_ray(
                planned, out, address=cfg.ray_address, max_retries=cfg.max_retries,
                num_cpus=cfg.jobs, num_gpus=cfg.ray_gpus)
        else:
            failed, interrupted, skipped = engines.run_local(planned, out, cfg.jobs,
                                                             stack_seeds=cfg.stack_seeds)
    finally:
        if started:
            import ray

            ray.shutdown()
    if interrupted:
        print("interrupted: the running trainings wrote checkpoints; run the same command "
              "again to continue", file=sys.stderr)
        return 130
    # a skipped run that another study's sweep took over and finished is not this study's
    finished = [str(r.run_dir) for r in planned if (r.run_dir / runs.FINAL).exists()
                and not (r.name in skipped and engines._taken(r))]
    unfinished = len(planned) - len(finished)
    if finished:
        from rt.deep.commands import compare

        figure = cfg.figure or str(out / "learning_curves.png")
        steps = ", ".join(dict.fromkeys(str(r.config.total_steps) for r in planned))
        print(f"finished runs: {len(finished)} of {len(planned)}"
              + (f" ({unfinished} not finished are left out of the table)" if unfinished
                 else ""))
        compare.run(compare.Config(runs=tuple(finished), out=figure,
                                   title=f"{envs}, {steps} steps"))
        print(f"the study's table and figures: rt deep report {shlex.quote(str(out))} "
              f"--out {shlex.quote(str(out / 'report'))}")
    if failed:
        print(f"{len(failed)} run(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    if skipped:
        print(f"{len(skipped)} run(s) skipped, another process is training them: "
              f"{', '.join(skipped)}; run the sweep again when it has stopped", file=sys.stderr)
        return 3
    return 0
