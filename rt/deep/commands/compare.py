"""``rt deep compare``: learning curves and a results table of several run folders.

A view of the report (:mod:`rt.deep.report`): the runs are read by
:func:`rt.deep.records.collect` (run folders, folders of run folders or study folders; also
a folder with ``evals.csv`` but no ``config.json``, e.g. ``benchmarks/sb3_td3_hopper.py``'s)
and drawn by :func:`rt.deep.figures.plot_learning_curves`, the report's learning-curve
figure, in one panel. Groups run folders by a label (:func:`rt.deep.records.group_label`:
the folder name with a trailing ``-s<seed>`` removed); the figure shows each group's IQM
over its seeds at each evaluation step with its 95% bootstrap CI. The table prints, per run
and per group (the mean over its seeds), the last evaluation, the mean of the last ``--tail``
evaluations, the final re-evaluations of the last policy (the headline) and of the best
checkpoint (``final.json``, when the run finished; optimistic: the max over evaluations),
and the last evaluation's mean episode length and forward distance (``evals.csv``'s
``episode_length`` / ``forward_distance``). A number that is not there (a run that has not
finished, an ``evals.csv`` from before those columns, an env that reports no position) is
left blank.
"""

from __future__ import annotations

import dataclasses
import shlex
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from rt.deep import figures, records, runs
from rt.deep.records import RunRecord


@dataclass
class Config:
    runs: tuple[str, ...] = field(default=(), metadata={"help": "run folders to compare"})
    out: str = field(default="", metadata={"help": "PNG to write the curves to ('' = none)"})
    tail: int = field(default=3, metadata={"help": "evaluations averaged at the end"})
    title: str = field(default="", metadata={"help": "figure title"})


#: The columns of the table after the run's name: (header, width, digits).
COLUMNS: tuple[tuple[str, int, int], ...] = (
    ("last eval", 10, 1), ("tail mean", 10, 1), ("last (final)", 13, 1),
    ("best (final)", 13, 1), ("length", 7, 1), ("distance", 9, 2))
#: The line under the table.
NOTE = ("last (final): the last policy's final re-evaluation (the headline); best (final): "
        "the best checkpoint's (optimistic: the max over evaluations)")


def summarize(rec: RunRecord, tail: int) -> dict[str, float]:
    """Per-run numbers of a record with evaluations: steps (the last evaluation's), the last
    evaluation, the mean of the last ``tail``, the final last / best means, and the last
    evaluation's episode length and distance (NaN: not logged, or the env reports no
    position: standing still scores on Hopper too)."""
    ret = rec.returns
    last_row = rec.evals[-1]
    return {
        "steps": float(rec.steps[-1]),
        "last eval": float(ret[-1]),
        "tail mean": float(ret[-tail:].mean()),
        "last (final)": rec.last,
        "best (final)": rec.best,
        "length": float(last_row.get("episode_length", float("nan"))),
        "distance": float(last_row.get("forward_distance", float("nan"))),
    }


def _num(v: float, width: int, digits: int) -> str:
    return " " * width if np.isnan(v) else f"{v:>{width}.{digits}f}"


def table(groups: dict[str, list[tuple[str, dict[str, float]]]]) -> str:
    """The table: a row per run (name, steps, :data:`COLUMNS`), then a ``mean of <group>``
    row per group (the mean over its runs; blank where a run lacks the number), then
    :data:`NOTE`."""
    head = f"{'run':<34} {'steps':>8} " + " ".join(f"{h:>{w}}" for h, w, _ in COLUMNS)
    lines = [head]
    for label, items in groups.items():
        for name, s in items:
            lines.append((f"{name:<34} {int(s['steps']):>8} " + " ".join(
                _num(s[h], w, d) for h, w, d in COLUMNS)).rstrip())
        mean = {h: float(np.mean([s[h] for _, s in items])) for h, _, _ in COLUMNS}
        lines.append((f"{'mean of ' + label:<34} {'':>8} " + " ".join(
            _num(mean[h], w, d) for h, w, d in COLUMNS)).rstrip())
    return "\n".join([*lines, NOTE])


def run(cfg: Config) -> int:
    if not cfg.runs:
        raise ValueError("runs is empty: pass run folders, e.g. --runs runs/a-s0 runs/b-s0")
    if cfg.tail < 1:
        raise ValueError(f"tail={cfg.tail}, expected >= 1")
    found = [dataclasses.replace(r, method=records.group_label(r.path))
             for r in records.collect(cfg.runs, bare=True)]
    for r in found:
        if not r.evals:
            raise ValueError(f"runs: {str(r.path)!r} has no {runs.EVALS} (or no rows in it)")
    groups: dict[str, list[tuple[str, dict[str, float]]]] = defaultdict(list)
    for r in found:
        groups[r.method].append((r.path.name, summarize(r, cfg.tail)))
    print(table(groups))
    if cfg.out:
        title = cfg.title or "learning curves"
        fig = figures.plot_learning_curves(
            found, metrics=(("return_mean", "evaluation return (true total reward)"),),
            panel=lambda r: title,
            color={m: f"C{i % 10}" for i, m in enumerate(groups)})  # in the order given
        command = shlex.join(["rt", "deep", "compare", "--runs", *cfg.runs, "--out", cfg.out,
                              "--tail", str(cfg.tail), *(["--title", cfg.title]
                                                         if cfg.title else [])])
        figures.save(fig, cfg.out, command, "png", dpi=110)
        print(f"wrote {cfg.out}")
    return 0
