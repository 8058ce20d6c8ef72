"""Run folders, folders of run folders, study folders and scores files, read into records.

The one reader of finished and unfinished runs for everything that reports on them:
``rt deep report`` (:mod:`rt.deep.report`), ``rt deep compare`` and the study scripts
(``studies/testbed_study.py``, ``hopper_study.py``, ``tweak_budget.py``,
``swimmer_pilot.py``, ``r_tilde_diagnostics.py``):

* :func:`collect` reads run folders, folders of run folders and study folders
  (``study.json``) into :class:`RunRecord` s: where the run is, its env, method, gamma and
  seed, its status, its saved config (:class:`rt.deep.train.TrainConfig`), ``final.json``
  and every row of ``evals.csv`` (each column, so that a script can read episode lengths or
  r~ diagnostics without opening the folder again);
* :func:`read_scores` reads scores files (one CSV row per run with its recorded final
  numbers, for studies whose run folders are gone);
* :func:`method_label` and :func:`method_key` name and order the methods;
  :func:`mixed_precision` / :func:`pooled_precisions` name the cells whose seeds computed in
  different precisions (``auto`` resolves to bf16 with AMX, fp32 without, so a study run on
  two kinds of machine, or a run resumed on another, can mix them; :attr:`RunRecord.precision`).

The files themselves are read by :mod:`rt.deep.run_files` (strictly:
:func:`rt.deep.run_files.read_final`, :func:`rt.deep.run_files.read_evals`,
:func:`rt.deep.run_files.read_config`; the layout is :mod:`rt.deep.runs`); this module decides
what a folder is and what its run is.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
import sys
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rt.deep import run_files, runs

__all__ = ["STUDY", "RunRecord", "collect", "read_run", "read_scores", "SCORES_REQUIRED",
           "SCORES_OPTIONAL", "method_label", "method_key", "group_label", "mixed_precision",
           "pooled_precisions", "at_step"]

#: The study file of a sweep folder (``rt.deep.planning.STUDY_FILE``, written by ``rt deep sweep``).
STUDY = "study.json"
NAN = float("nan")


@dataclass(frozen=True)
class RunRecord:
    """One run: where it is, what it is, how far it got.

    ``status`` is ``"finished"`` (``final.json`` exists), ``"unfinished"`` (config but no
    ``final.json``), ``"no final score"`` (``final.json`` without a finite ``last.mean``:
    trained with ``final_episodes=0``) or ``"not started"`` (listed in a ``study.json``, no
    ``config.json`` yet). Only finished runs enter the final-score statistics.
    ``evals`` are the rows of ``evals.csv`` (every column; empty if none), ``config`` the
    run's :class:`rt.deep.train.TrainConfig` (None for a row of a scores file and for a
    folder read with ``bare=True`` that has no ``config.json``). A run read from a scores
    file (:func:`read_scores`) has ``path`` = the file, ``line`` = its line (1-based; 0 for
    run folders), a ``final`` built from the row and no evaluations.
    """

    path: Path
    env: str
    method: str
    gamma: float
    seed: int
    status: str
    final: dict[str, Any] | None = None
    evals: tuple[dict[str, float], ...] = ()
    study: str = ""
    line: int = 0
    #: the arithmetic it computed in (:func:`rt.deep.run_files.resolved_precision`; "" if unknown)
    precision: str = ""
    #: for an agent trained on another run's frozen r~ (``reward_from``), that run's folder
    #: name: agents of different sources are different samples even where their seeds agree
    source: str = ""
    config: Any = None

    @property
    def unit(self) -> int | str:
        """The run's sample label within its cell: its seed, ``"<source>:<seed>"`` for an
        agent on a frozen r~ (``rt-g0.97-s1:0``)."""
        return f"{self.source}:{self.seed}" if self.source else self.seed

    @property
    def finished(self) -> bool:
        return self.status == "finished"

    @property
    def where(self) -> str:
        """The run's folder, or ``"<scores file>, line <n>"`` for a row of a scores file."""
        return f"{self.path}, line {self.line}" if self.line else str(self.path)

    @property
    def steps(self) -> np.ndarray:
        """The env steps of the evaluations (``evals.csv``'s ``step``; empty if none)."""
        return self.series()[0]

    @property
    def returns(self) -> np.ndarray:
        """The evaluations' mean returns (``return_mean``), at :attr:`steps`."""
        return self.series()[1]

    def series(self, key: str = "return_mean") -> tuple[np.ndarray, np.ndarray]:
        """``(steps, values)`` of column ``key`` of ``evals.csv``, the rows where both are
        finite (a column an older ``evals.csv`` lacks: empty)."""
        steps = np.array([r.get("step", NAN) for r in self.evals], dtype=float)
        values = np.array([r.get(key, NAN) for r in self.evals], dtype=float)
        ok = np.isfinite(steps) & np.isfinite(values)
        return steps[ok], values[ok]

    def final_value(self, which: str, key: str = "mean") -> float:
        """``final.json``'s ``[which][key]`` as a float (NaN if absent or not finished)."""
        if self.final is None:
            return NAN
        v = self.final.get(which, {}).get(key)
        try:
            return NAN if v is None else float(v)
        except (TypeError, ValueError):
            return NAN

    @property
    def last(self) -> float:
        """The last policy's final re-evaluation mean (``final.json`` ``last.mean``): the
        headline score of a run."""
        return self.final_value("last")

    @property
    def best(self) -> float:
        """The best checkpoint's final re-evaluation mean (``best.mean``): optimistic, since
        the checkpoint is the max over the periodic evaluations."""
        return self.final_value("best")


def collect(paths: Iterable[str | Path], scores: Iterable[str | Path] = (), *,
            bare: bool = False) -> list[RunRecord]:
    """The runs under ``paths`` (run folders, folders of run folders, or study folders) and
    in the ``scores`` files (:func:`read_scores`), in this order.

    A folder with ``study.json`` is a study: its ``runs`` list gives each run's folder
    (relative to the study), method, gamma and seed. A folder with ``config.json`` is a run:
    method = :func:`rt.deep.presets.describe` of its flat config, env / gamma / seed from the
    config. Any other folder must hold run folders (one level down, e.g. ``runs/sweep``).

    Parameters
    ----------
    paths : the folders.
    scores : the scores files.
    bare : also read a folder with ``evals.csv`` but no ``config.json`` (a run of another
        program, e.g. ``benchmarks/sb3_td3_hopper.py``): env ``""``, gamma NaN, method
        :func:`group_label` of its name, the seed of its ``-s<seed>`` suffix (0 if none).
        ``rt deep compare`` reads such folders; the report refuses them.

    Raises
    ------
    ValueError
        naming the path, for a path that does not exist or is neither a run nor a study
        folder, a ``config.json`` or ``final.json`` that cannot be read, a run whose config
        contradicts its study entry, a bad scores file (:func:`read_scores`), or no inputs.
    """
    out: list[RunRecord] = []
    seen: set[Path] = set()
    paths = [Path(p) for p in paths]
    scores = [Path(p) for p in scores]
    if not paths and not scores:
        raise ValueError("no inputs: pass run folders, study folders or scores files")
    for p in paths:
        if not p.is_dir():
            raise ValueError(f"{p}: no such folder (expected a run folder or a study folder)")
        if (p / STUDY).exists():
            found = _from_study(p)
        elif (p / runs.CONFIG).exists() or (p / runs.EVALS).exists():
            found = [read_run(p, bare=bare)]
        else:
            subs = sorted(d for d in p.iterdir() if d.is_dir() and (d / runs.CONFIG).exists())
            if not subs:
                raise ValueError(
                    f"{p} is neither a run folder (no {runs.CONFIG}) nor a study folder (no "
                    f"{STUDY}, and no run folders in it)")
            found = [read_run(d) for d in subs]
        for r in found:
            key = r.path.resolve()
            if key not in seen:
                seen.add(key)
                out.append(r)
    done: set[Path] = set()
    for f in scores:
        if f.resolve() not in done:  # the same file twice: once
            done.add(f.resolve())
            out.extend(read_scores(f))
    return out


#: Columns a scores file must have (:func:`read_scores`).
SCORES_REQUIRED: tuple[str, ...] = ("env", "method", "gamma", "seed", "last")
#: Columns a scores file may have.
SCORES_OPTIONAL: tuple[str, ...] = ("best", "length", "distance", "steps", "best_length",
                                    "best_distance")


def read_scores(path: str | Path) -> list[RunRecord]:
    """The runs of a scores file: a CSV with one row per finished run.

    Columns (header line, any order): ``env, method, gamma, seed, last`` (required; ``last``
    is the last policy's re-evaluation mean, ``final.json``'s ``last.mean``, the headline
    score) and optionally ``best`` (the best checkpoint's re-evaluation mean, ``best.mean``),
    ``length`` and ``distance`` (mean episode length and forward distance of the last
    policy's re-evaluation), ``steps`` (environment steps of the run), ``best_length`` and
    ``best_distance`` (those of the best checkpoint). A blank optional value means "not
    recorded". Lines starting with ``#`` and blank lines are skipped. Each row gives a
    finished :class:`RunRecord` with no evaluations (no learning curve), so that a study
    whose run folders are gone can be re-reported from its recorded per-run numbers.

    Raises
    ------
    ValueError
        naming the file, the line and the column: a missing or unknown column, a row with
        too many or too few values, an empty required value, a value that is not a number
        (``seed`` and ``steps``: an integer; ``gamma`` in (0, 1]; numbers finite), two rows
        with the same (env, method, gamma, seed), or no rows.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read the scores file ({e})") from None
    numbered = [(i, line) for i, line in enumerate(text.splitlines(), start=1)
                if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise ValueError(f"{path}: no header line (expected the columns "
                         f"{', '.join(SCORES_REQUIRED)})")
    header = _scores_header(path, *numbered[0])
    out: list[RunRecord] = []
    first: dict[tuple[str, str, float, int], int] = {}
    for no, line in numbered[1:]:
        row, nums = _scores_row(path, no, line, header)
        key = (row["env"], row["method"], nums["gamma"], int(nums["seed"]))
        if key in first:
            raise ValueError(f"{path}, line {no}, columns env, method, gamma, seed: "
                             f"{key[0]} {key[1]} gamma={key[2]:g} seed={key[3]} again "
                             f"(first on line {first[key]})")
        first[key] = no
        out.append(RunRecord(path, key[0], key[1], key[2], key[3], "finished",
                             _scores_final(nums), line=no))
    if not out:
        raise ValueError(f"{path}: a header but no rows")
    return out


def _scores_header(path: Path, no: int, line: str) -> list[str]:
    """The columns of a scores file's header line (line ``no``), checked: every required
    column there, none unknown or twice."""
    header = [h.strip() for h in next(csv.reader([line]))]
    for col in SCORES_REQUIRED:
        if col not in header:
            raise ValueError(f"{path}, line {no} (header): no column {col!r} (required: "
                             f"{', '.join(SCORES_REQUIRED)})")
    for col in header:
        if col not in SCORES_REQUIRED + SCORES_OPTIONAL or header.count(col) > 1:
            why = "twice" if header.count(col) > 1 else "unknown"
            raise ValueError(f"{path}, line {no} (header): column {col!r} {why} "
                             f"(columns: {', '.join(SCORES_REQUIRED + SCORES_OPTIONAL)})")
    return header


def _scores_row(path: Path, no: int, line: str, header: Sequence[str]
                ) -> tuple[dict[str, str], dict[str, float]]:
    """Row ``no`` of a scores file: ``(values by column, its numbers)``, checked (a value per
    column, the required ones not empty, numbers finite, ``seed`` / ``steps`` integers,
    ``gamma`` in (0, 1]); a blank optional number is left out."""
    values = [v.strip() for v in next(csv.reader([line]))]
    if len(values) != len(header):
        raise ValueError(f"{path}, line {no}: {len(values)} values, the header has "
                         f"{len(header)} columns ({', '.join(header)})")
    row = dict(zip(header, values, strict=True))

    def where(col: str) -> str:
        return f"{path}, line {no}, column {col!r}"

    for col in SCORES_REQUIRED:
        if row[col] == "":
            raise ValueError(f"{where(col)}: empty (required)")
    nums: dict[str, float] = {}
    for col in ("gamma", "seed", "last", *SCORES_OPTIONAL):
        if row.get(col, "") == "":
            continue
        try:
            v = float(row[col])
        except ValueError:
            raise ValueError(f"{where(col)}: {row[col]!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{where(col)}: {row[col]!r}, expected a finite number")
        if col in ("seed", "steps") and not v.is_integer():
            raise ValueError(f"{where(col)}: {row[col]!r} is not an integer")
        nums[col] = v
    if not 0.0 < nums["gamma"] <= 1.0:
        raise ValueError(f"{where('gamma')}: {row['gamma']!r}, expected 0 < gamma <= 1")
    return row, nums


def _scores_final(nums: dict[str, float]) -> dict[str, Any]:
    """The ``final`` of a scores file's row (as ``final.json`` holds it: ``best`` and ``last``
    with their ``mean`` and, where recorded, ``length`` / ``distance``; ``steps``)."""
    last = {"mean": nums["last"]}
    last.update({k: nums[k] for k in ("length", "distance") if k in nums})
    best = {"mean": nums.get("best", NAN)}
    best.update({k[5:]: nums[k] for k in ("best_length", "best_distance") if k in nums})
    final: dict[str, Any] = {"best": best, "last": last}
    if "steps" in nums:
        final["steps"] = int(nums["steps"])
    return final


#: Fixed options that say how a run computes, not what it computes: a folder whose studies
#: differ only in these pools their runs: ``rt.deep.config.RUN_ONLY`` (a test checks it is
#: included; records does not import the config, which imports gymnasium) and the compile
#: flags. Precision is not among them, since bf16 changes the numbers (unlike
#: ``rt.deep.presets.HOW_OPTIONS``, which classifies tweaker options for method labels).
HOW_IT_RUNS: tuple[str, ...] = ("run_dir", "resume", "overwrite", "progress", "device",
                                "td3_compile", "tweak_compile")


def _from_study(study_dir: Path) -> list[RunRecord]:
    """The runs of every study recorded in ``study_dir/study.json``
    (:func:`rt.deep.planning.read_study_json`). Where the folder holds several studies whose
    fixed options differ, the options that differ become part of each run's method label
    (``td3 lr=0.001``), so that runs of different studies are never pooled, except the
    options of :data:`HOW_IT_RUNS` (``tweak_compile``: how a run computes, not what); a line
    on stderr says which studies the report shows."""
    from rt.deep.planning import read_study_json

    path = study_dir / STUDY
    studies = read_study_json(path)
    differ: set[str] = set()
    if len(studies) > 1:
        keys = {k for st in studies for k in st.get("fixed", {})}
        differ = {k for k in keys
                  if len({json.dumps(st.get("fixed", {}).get(k), sort_keys=True)
                          for st in studies}) > 1}
        how = differ & set(HOW_IT_RUNS)
        differ -= how
        print(f"[rt] {path} holds {len(studies)} studies (fixed options differ in "
              f"{', '.join(sorted(differ | how))}"
              + (f"; {', '.join(sorted(how))}: how a run computes, not what, so not part "
                 "of the method labels" if how else "")
              + "); the report shows the runs of all of them: "
              + "; ".join(f"{len(st['runs'])} runs of {st.get('command', '?')!r}"
                          for st in studies), file=sys.stderr)
    out = []
    for st in studies:
        env = st.get("env", "")
        extra = {k: st.get("fixed", {}).get(k, "default") for k in sorted(differ)}
        for entry in st["runs"]:
            run_dir = study_dir / entry["run_dir"]
            meta = {"method": method_label(entry["method"], {**entry.get("values", {}),
                                                            **extra}),
                    "gamma": float(entry["gamma"]), "seed": int(entry["seed"]),
                    "env": str(entry.get("env", env if isinstance(env, str) else ""))}
            if not (run_dir / runs.CONFIG).exists():
                out.append(RunRecord(run_dir, meta["env"], meta["method"], meta["gamma"],
                                     meta["seed"], "not started", study=str(study_dir)))
            else:
                out.append(_from_run(run_dir, meta, study=str(study_dir)))
    return out


#: Study axes that are columns of the report; any other axis becomes part of the method.
#: A frozen-r~ study's source seed (``reward_from_seed``) is a seed too: the agents paid the
#: r~ of the source runs of one method pool into one cell (a bootstrap over them treats the
#: agents that share a source as independent, which makes that cell's CI too narrow).
_COLUMN_AXES = ("method", "gamma", "env", "seed", "reward_from_seed")


#: The ``evals.csv`` columns an :func:`at_step` score takes, by the ``final.json`` key they
#: stand in for.
_AT_STEP = {"mean": "return_mean", "std": "return_std", "min": "return_min",
            "max": "return_max", "length": "episode_length", "distance": "forward_distance"}


def at_step(records: Sequence[RunRecord], step: int) -> list[RunRecord]:
    """The records as read at env step ``step`` of their training: an interim read-out of
    runs that go on (``rt deep report --at-step``; the 300k table of a 1M-step study).

    A run with a periodic evaluation at ``step`` (``evals.csv``) becomes a finished record
    whose ``last`` is that evaluation (the policy of that step, over its ``eval_episodes``
    episodes: mean, std, min, max, length, distance where the columns exist, and
    ``episodes`` and ``step``) and whose ``best`` is its best periodic evaluation up to
    ``step`` (optimistic: the max over evaluations, and not re-evaluated), with its
    evaluations cut after ``step``; whether it has finished its own budget does not matter.
    A run without an evaluation at ``step`` keeps only its evaluations up to ``step`` and
    the status ``"no evaluation at <step>"`` (so the statistics leave it out and the report
    lists it). Rows of scores files have no evaluations: ``ValueError``.
    """
    if isinstance(step, bool) or not isinstance(step, int) or step < 1:
        raise ValueError(f"at_step={step!r}, expected an integer >= 1 (an env step)")
    out = []
    for r in records:
        if r.line:
            raise ValueError(f"at_step={step}: {r.where} is a row of a scores file, which has "
                             "no evaluations to read at a step")
        rows = tuple(e for e in r.evals if e.get("step", NAN) <= step)
        here = [e for e in rows if e.get("step") == step]
        if not here:
            out.append(dataclasses.replace(r, evals=rows, final=None,
                                           status=f"no evaluation at {step}"))
            continue
        top = max(rows, key=lambda e: e["return_mean"])
        episodes = int(r.config.run.eval_episodes) if r.config is not None else None
        final = {"last": _score_of(here[0], episodes), "best": _score_of(top, episodes)}
        out.append(dataclasses.replace(r, evals=rows, status="finished", final=final))
    return out


def _score_of(row: dict[str, float], episodes: int | None) -> dict[str, Any]:
    """A ``final.json`` entry made of an evaluation row of ``evals.csv`` (:func:`at_step`)."""
    d: dict[str, Any] = {k: float(row[c]) for k, c in _AT_STEP.items() if c in row}
    return {**d, "step": int(row["step"]),
            **({"episodes": episodes} if episodes is not None else {})}


def method_label(method: str, values: dict[str, Any]) -> str:
    """A study run's method as the report shows it: the method preset, followed by the values
    of the study's other axes (``rt tweak_lr=1e-05``), so that runs that differ in an axis
    are never pooled."""
    extra = [f"{k}={v}" for k, v in sorted(values.items()) if k not in _COLUMN_AXES]
    return " ".join([method, *extra])


def method_key(method: str) -> tuple[bool, str]:
    """Sort key of methods: the paper's baseline ``td3`` first, then alphabetically."""
    return (method != "td3", method)


def group_label(run_dir: Path) -> str:
    """``fp32-ref-s0`` -> ``fp32-ref``: a run folder's name without its seed suffix (the
    groups of ``rt deep compare``)."""
    return re.sub(r"-s\d+$", "", Path(run_dir).name)


def _status(final: dict[str, Any] | None) -> str:
    if final is None:
        return "unfinished"
    # trained with final_episodes=0: nothing to report
    return "finished" if math.isfinite(float(final["last"]["mean"])) else "no final score"


def _read_run_files(run_dir: Path) -> tuple[dict[str, Any] | None, tuple[dict[str, float], ...]]:
    """``final.json`` (None if absent) and the rows of ``evals.csv`` (empty if absent)."""
    final = None
    if (run_dir / runs.FINAL).exists():
        # strict: no booleans, no integers past a float, NaN only without episodes (the
        # record of final_episodes=0); RunFolderError naming the file and the key
        final = run_files.read_final(run_dir / runs.FINAL)
    evals = tuple(run_files.read_evals(run_dir)) if (run_dir / runs.EVALS).exists() else ()
    return final, evals


def read_run(run_dir: str | Path, *, bare: bool = False) -> RunRecord:
    """The record of one run folder: its saved config, ``final.json`` and ``evals.csv``
    (strictly, :mod:`rt.deep.run_files`), the method :func:`rt.deep.presets.describe` of its
    config, the precision it computed in and, for an agent on a frozen r~, its source.

    ``bare``: a folder with ``evals.csv`` and no ``config.json`` is read too (see
    :func:`collect`); otherwise it is refused.

    Raises
    ------
    ValueError
        naming the file: no ``config.json`` (without ``bare``), a config that is not a
        training config, a damaged ``final.json`` or ``evals.csv``.
    """
    return _from_run(Path(run_dir), bare=bare)


def _from_run(run_dir: Path, meta: dict[str, Any] | None = None, study: str = "",
              bare: bool = False) -> RunRecord:
    from rt.config import flatten
    from rt.deep.config import TrainConfig
    from rt.deep.presets import describe

    if not (run_dir / runs.CONFIG).exists():
        if not bare:
            raise ValueError(f"{run_dir} has {runs.EVALS} but no {runs.CONFIG}: not a run "
                             "folder this report can read")
        final, evals = _read_run_files(run_dir)
        seed = re.search(r"-s(\d+)$", run_dir.name)
        return RunRecord(run_dir, "", group_label(run_dir), NAN,
                         int(seed.group(1)) if seed else 0, _status(final), final, evals)
    saved = run_files.read_config(run_dir)  # RunFolderError (a ValueError) naming the file
    try:
        cfg = TrainConfig.from_saved(saved)
    except (ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"{run_dir / runs.CONFIG} cannot be read as a training config "
                         f"({e})") from None
    flat = flatten(cfg)
    method = describe(flat)
    if meta is not None:
        if (not math.isclose(meta["gamma"], cfg.gamma) or meta["seed"] != cfg.seed
                or meta["env"] not in ("", cfg.env)):
            raise ValueError(f"{run_dir}: {STUDY} says gamma={meta['gamma']}, seed="
                             f"{meta['seed']}, env={meta['env']!r}; its {runs.CONFIG} "
                             f"gamma={cfg.gamma}, seed={cfg.seed}, env={cfg.env!r}")
        method = meta["method"]
    final, evals = _read_run_files(run_dir)
    source = flat.get("reward_from") or ""
    return RunRecord(run_dir, cfg.env, method, float(cfg.gamma), int(cfg.seed), _status(final),
                     final, evals, study,
                     precision=run_files.resolved_precision(cfg, run_files.read_machines(run_dir)),
                     source=Path(source).name if source else "", config=cfg)


def mixed_precision(records: Sequence[RunRecord]) -> list[str]:
    """One line per (env, method, gamma) whose finished runs computed in different
    precisions (``auto`` resolves to bf16 on a CPU with AMX, to fp32 elsewhere, so one study
    run on two kinds of machine can mix them): the report pools them, and says so."""
    return pooled_precisions(((r.env, r.method, r.gamma), f"{r.env} {r.method} gamma={r.gamma:g}",
                              r.unit, r.precision) for r in records if r.finished)


def pooled_precisions(items: Iterable[tuple[Any, str, int | str, str]]) -> list[str]:
    """The lines of :func:`mixed_precision` for any pooling: ``items`` are (cell key, cell
    label, seed or :attr:`RunRecord.unit`, precision) of the runs a table pools; one line
    per cell whose seeds computed in more than one precision (empty precisions, runs with
    no precision options, skipped), in the order of the cell keys."""
    groups: dict[Any, dict[str, list[int | str]]] = defaultdict(lambda: defaultdict(list))
    labels: dict[Any, str] = {}
    for key, label, seed, precision in items:
        if precision:
            groups[key][precision].append(seed if isinstance(seed, str) else int(seed))
            labels[key] = label
    return [f"{labels[key]} pools runs of different precisions: "
            + "; ".join(f"seeds {', '.join(map(str, sorted(seeds)))}: {prec}"
                        for prec, seeds in sorted(by.items()))
            for key, by in sorted(groups.items()) if len(by) > 1]
