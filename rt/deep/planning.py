"""A study's runs and its record: :func:`plan` and ``<out>/study.json``.

:func:`plan` turns a :class:`rt.deep.study.Study` into :class:`PlannedRun` s (folder, parsed
config, status, ``rt deep train`` arguments); every run's arguments are parsed by the same
parser and the same ``TrainConfig`` checks as ``rt deep train`` before anything runs, and the
runs of a frozen-r~ study find their source runs (:func:`frozen_source`). :func:`write_study`
writes ``<out>/study.json``, the contract with ``rt deep report`` (see :func:`study_json`;
:func:`read_study_json` reads and checks it). :mod:`rt.deep.engines` trains the runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rt.config import flatten
from rt.deep import run_files, runs
from rt.deep.config import RUN_ONLY, TrainConfig
from rt.deep.study import METHOD, SOURCE_SEED, Study, _leaves, _train_config, option_argv

__all__ = ["PlannedRun", "frozen_source", "plan", "read_study_json", "start_flags",
           "study_json", "write_study"]

#: The name of ``<out>/study.json`` (read by ``rt deep report``).
STUDY_FILE = "study.json"
#: The sweep's own lock in a run folder (held while the sweep trains the run).
SWEEP_LOCK = ".sweep.lock"
#: The lock of ``<out>/study.json``'s update (held while a sweep reads, merges and writes it).
STUDY_LOCK = ".study.lock"
#: The most runs a study may plan (checked from the axis lengths, before any run is built:
#: the paper's Hopper grid is 80 runs, the testbed study 450).
MAX_RUNS = 10_000

#: A run of the grid before it is parsed (:func:`_cells`): (axis values, seed, the options
#: it must train with, its arguments, the preset options it overrides).
_Cell = tuple[dict[str, Any], int, dict[str, Any], list[str], dict[str, tuple[Any, Any]]]
#: A parsed run (:func:`_parse_cells`): (name, axis values, seed, config, flat config,
#: arguments, method, the preset options it overrides).
_Parsed = tuple[str, dict[str, Any], int, TrainConfig, dict[str, Any], list[str], str,
                dict[str, tuple[Any, Any]]]


@dataclass(frozen=True)
class PlannedRun:
    """One cell x seed of a study: its folder, training config, status and command."""

    name: str
    run_dir: Path
    config: TrainConfig
    status: str  # "new", "resume" or "done"
    argv: tuple[str, ...]  # the rt deep train arguments (with --resume / --overwrite)
    method: str = ""
    seed: int = 0
    values: dict[str, Any] = field(default_factory=dict)  # axis -> value
    #: options of the method preset that an axis or a fixed option replaced:
    #: option -> (the preset's value, the run's value)
    overrides: dict[str, tuple[Any, Any]] = field(default_factory=dict)
    #: the fixed options of its study (:attr:`Study.fixed`): which study it belongs to
    fixed: dict[str, Any] = field(default_factory=dict)

    @property
    def gamma(self) -> float:
        return float(self.config.gamma)

    @property
    def base_argv(self) -> tuple[str, ...]:
        """The arguments without ``--resume`` / ``--overwrite`` (decided when it starts)."""
        return tuple(a for a in self.argv if a not in ("--resume", "--overwrite"))


# ------------------------------------------------------------------- frozen-r~ sources
def _source_index(source: Path) -> list[tuple[Path, dict[str, Any]]]:
    """``(run folder, flat config)`` of every run folder of ``source`` (with a config)."""
    out = []
    for d in sorted(p for p in source.iterdir() if (p / runs.CONFIG).is_file()):
        out.append((d, flatten(TrainConfig.from_saved(run_files.read_config(d)))))
    return out


def frozen_source(index: list[tuple[Path, dict[str, Any]]], source: str, method: str,
                  env: str, gamma: float, seed: int) -> Path:
    """The run of a source study whose frozen r~ a fresh agent is paid.

    The one run of ``index`` (:func:`_source_index` of ``source``) of ``method``
    (:func:`rt.deep.presets.method_of` of its config), ``env``, ``gamma`` and ``seed``; it
    must have finished (``final.json``: its last r~ and best checkpoint are written).
    ``ValueError`` naming what was looked for when none or several match, or when it has not
    finished.
    """
    from rt.deep.presets import method_of

    found = [d for d, flat in index if flat["env"] == env and flat["gamma"] == gamma
             and flat["seed"] == seed and method_of(flat) == method]
    what = f"{method} run of env={env!r}, gamma={gamma!r}, seed={seed}"
    if not found:
        raise ValueError(f"reward_from_study={source!r} holds no {what}")
    if len(found) > 1:
        raise ValueError(f"reward_from_study={source!r} holds {len(found)} {what}s ("
                         f"{', '.join(d.name for d in found)}): one source per run is needed")
    if not (found[0] / runs.FINAL).exists():
        raise ValueError(f"the source run {found[0]} has not finished: finish its study "
                         "first (its r~ files are written at the end)")
    return found[0]


# ------------------------------------------------------------------------------- plan
def _status(run_dir: Path, cfg: TrainConfig) -> str:
    """``done`` / ``resume`` / ``new``; ``ValueError`` if the folder holds a run of another
    config (it names the folder and the differing options)."""
    if (run_dir / runs.CONFIG).exists():
        try:
            run_files.check_resumable(run_dir, cfg, ignore=RUN_ONLY)
        except ValueError as e:
            detail = str(e).split("config differs ", 1)[-1]
            what = "finished" if (run_dir / runs.FINAL).exists() else "started"
            raise ValueError(f"{run_dir} holds a {what} run with another config {detail}: "
                             "choose another --out, or remove the folder to run it "
                             "again") from None
    if (run_dir / runs.FINAL).exists():
        return "done"
    if (run_dir / runs.CHECKPOINT).exists():
        return "resume"
    if (run_dir / runs.PREVIOUS).exists():  # --overwrite would delete the way back
        raise ValueError(f"{run_dir} holds {runs.PREVIOUS} but no {runs.CHECKPOINT} (deleted "
                         f"after a 'damaged' error?): `mv {run_dir / runs.PREVIOUS} "
                         f"{run_dir / runs.CHECKPOINT}` to resume from it (one checkpoint "
                         "interval older), or delete it to train the run again from the "
                         "start")
    if (run_dir / runs.CARRIED).exists():  # starting it anew would throw the carried steps away
        raise ValueError(f"{run_dir} holds a checkpoint carried in parts ({runs.CARRIED}, "
                         "carry.checkpoint.part-*) and no checkpoint.pt: join it with `bash "
                         "studies/carry_unfinished.sh restore`, or delete the parts to train "
                         "the run again from the start")
    return "new"


def progress(run_dir: Path, total: int) -> str:
    """How far an interrupted run got, for ``--dry-run``: its last evaluation's step of its
    ``total`` steps (``total_steps``) and that evaluation's return (``evals.csv``; its
    checkpoint may be up to one checkpoint interval behind it, which ``--resume`` then
    trains again), or why that is not known. Reads no checkpoint (they hold the replay
    buffer)."""
    if not (run_dir / runs.EVALS).exists():
        return f"no evaluation yet, of {total} steps"
    try:
        last = run_files.read_evals(run_dir)[-1]
    except runs.RunFolderError as e:
        return f"progress unknown: {e}"
    return (f"last evaluation at step {int(last['step'])} of {total} "
            f"({last['step'] / total:.0%}), return {last['return_mean']:.1f}")


def start_flags(run_dir: Path) -> list[str]:
    """What a run's ``rt deep train`` needs besides its config when it starts now:
    ``--resume`` after a checkpoint, ``--overwrite`` if it stopped before its first
    checkpoint (its files hold nothing to continue), else nothing."""
    if (run_dir / runs.CHECKPOINT).exists():
        return ["--resume"]
    if runs.existing_run_files(run_dir):
        return ["--overwrite"]
    return []


def _check_env(env: str) -> None:
    from rt.deep.evaluate import check_env

    check_env(env)


def plan(study: Study, out: str | Path) -> list[PlannedRun]:
    """The study's runs in grid order (axes in order, the last fastest, then the seeds).

    Every run's arguments are parsed as ``rt deep train`` parses them and must give a config
    that holds the run's grid values (an option of ``train_args`` that reached a grid option
    some other way would silently merge two cells); no two runs may train the same config.

    Parameters
    ----------
    study : the grid, seeds and fixed options.
    out : the study folder (its run folders are ``out / PlannedRun.name``).

    Returns
    -------
    list of PlannedRun : with status ``new`` / ``resume`` / ``done`` read from the folders.

    Raises
    ------
    ValueError
        Nothing written: a bad option or value, an unknown env, two runs of one config, a
        folder holding a run of another config, or a stored ``study.json`` whose run of the
        same folder has other grid values or fixed options (each names the run folder).
    """
    out = Path(out)
    fixed = study.fixed
    _check_size(study)
    parsed = _parse_cells(study, _cells(study, fixed))
    names = runs.unique_names([(p[0], p[1], p[2]) for p in parsed])
    return _planned_runs(study, out, fixed, names, parsed)


def _check_size(study: Study) -> None:
    """``ValueError`` if the grid has more than :data:`MAX_RUNS` runs (from the axis
    lengths: before any run is built)."""
    axes = list(study.axes)
    n_runs = math.prod(len(study.axes[a]) for a in axes) * len(study.seeds)
    if n_runs > MAX_RUNS:
        sizes = " x ".join(f"{len(study.axes[a])} {a}" for a in axes)
        raise ValueError(f"the grid has {n_runs} runs ({sizes} x {len(study.seeds)} seeds): "
                         f"more than {MAX_RUNS}; split it into several studies")


def _cells(study: Study, fixed: dict[str, Any]) -> list[_Cell]:
    """Each run of the grid, in order, as ``(values, seed, want, argv, overrides)``: its axis
    values, its seed, the options it must train with (flat name -> value; ``fixed``: the
    study's fixed options), its ``rt deep train`` arguments (without ``train_args`` and
    ``--run-dir``) and the options of its method preset that it overrides (option -> (the
    preset's value, the run's value))."""
    from rt.deep.presets import get_preset, preset_argv

    axes = list(study.axes)
    fixed_argv: list[str] = []
    for k, v in study.train.items():
        fixed_argv += option_argv(k, v)
    cells = []
    source = study.reward_from_study
    index = _source_index(Path(source)) if source else []
    default = flatten(TrainConfig())
    for combo in itertools.product(*(study.axes[a] for a in axes)):
        values = dict(zip(axes, combo, strict=True))
        for seed in study.seeds:
            preset = get_preset(values[METHOD]) if METHOD in values else {}
            argv = preset_argv(values[METHOD]) if METHOD in values else []
            want = dict(preset)
            for axis, v in values.items():
                if axis not in (METHOD, SOURCE_SEED):
                    want[axis] = v
            if source:  # the frozen r~ of the source study's run of this env, gamma, seed
                at = {**default, **want, **fixed}
                want["reward_from"] = str(frozen_source(
                    index, source, values["reward_from"], at["env"], at["gamma"],
                    values.get(SOURCE_SEED, seed)))
            for axis in values:
                if axis not in (METHOD, SOURCE_SEED):
                    argv += option_argv(axis, want[axis])
            want.update(fixed)
            want["seed"] = seed
            argv += ["--seed", str(seed), *fixed_argv, "--no-progress"]
            overrides = {k: (preset[k], want[k]) for k in preset if want[k] != preset[k]}
            cells.append((values, seed, want, argv, overrides))
    return cells


def _parse_cells(study: Study, cells: list[_Cell]) -> list[_Parsed]:
    """Each cell of :func:`_cells` parsed as ``rt deep train`` parses its arguments, as
    ``(name, values, seed, config, flat config, argv, method, overrides)``; the names come
    from the parsed configs (gamma and method also when they are not axes). ``ValueError``
    if ``train_args`` overrides a grid value."""
    from rt.deep.presets import method_of

    parsed = []
    for values, seed, want, argv, overrides in cells:
        tc = _train_config([*argv, *study.train_args])  # (train_args hold no --run-dir)
        got = flatten(tc)
        want = {**want, "progress": False}
        bad = {k: (got[k], v) for k, v in want.items() if got[k] != v}
        if bad:
            detail = ", ".join(f"{k}={a!r} instead of {b!r}" for k, (a, b) in bad.items())
            raise ValueError(f"train_args overrides the grid ({detail}): remove it from "
                             "train_args")
        method = values.get(METHOD) or method_of(got)
        name = runs.run_name(method, tc.gamma, seed, values)
        parsed.append((name, values, seed, tc, got, argv, method, overrides))
    return parsed


def _planned_runs(study: Study, out: Path, fixed: dict[str, Any], names: list[str],
                  parsed: list[_Parsed]) -> list[PlannedRun]:
    """The :class:`PlannedRun` s of the cells :func:`_parse_cells` parsed, in folders
    ``out / name`` (``names``: unique), their status read from the folders; ``ValueError``
    for two runs of one config, an unknown env, a folder of another study or of another
    config."""
    stored = _stored_runs(out)
    checked_envs: set[str] = set()
    configs: dict[str, str] = {}
    result = []
    for name, (_, values, seed, tc, got, argv, method, overrides) in zip(names, parsed,
                                                                          strict=True):
        run_dir = out / name
        argv = [*argv, "--run-dir", str(run_dir), *study.train_args]
        tc = dataclasses.replace(tc, run=dataclasses.replace(tc.run, run_dir=str(run_dir)))
        key = json.dumps({k: runs.name_value(v) for k, v in got.items() if k not in RUN_ONLY},
                         sort_keys=True)
        if key in configs:
            raise ValueError(f"runs {configs[key]} and {name} would train the same config: an "
                             "option of train_args / [train] (or an axis) overrides what tells "
                             "their methods apart; remove it")
        configs[key] = name
        if tc.env not in checked_envs:
            _check_env(tc.env)
            checked_envs.add(tc.env)
        _check_stored(stored, name, run_dir, method, values, seed, fixed)
        status = _status(run_dir, tc)
        if status != "done":
            argv += start_flags(run_dir)
        result.append(PlannedRun(name, run_dir, tc, status, tuple(argv), method=method, seed=seed,
                          values=dict(values), overrides=overrides, fixed=dict(fixed)))
    return result


# ------------------------------------------------------------------------- study.json
def _jsonable(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_finite_num(v: Any) -> bool:
    """A JSON number that is a finite float (not an integer past a float's range)."""
    try:
        return _is_num(v) and math.isfinite(float(v))
    except OverflowError:
        return False


def _check_study_entry(entry: Any, where: str) -> dict[str, Any]:
    """One study of a ``study.json``, its types checked (``ValueError`` naming the key)."""
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected an object, got {type(entry).__name__}")
    for key, tp, what in (("runs", list, "a list"), ("fixed", dict, "an object"),
                          ("axes", dict, "an object"), ("seeds", list, "a list"),
                          ("description", str, "a string"), ("command", str, "a string")):
        if key in entry and not isinstance(entry[key], tp):
            raise ValueError(f"{where}: {key!r} is {entry[key]!r}, expected {what}")
    if "runs" not in entry:
        raise ValueError(f"{where}: no 'runs' list")
    for i, r in enumerate(entry["runs"]):
        at = f"{where}: runs[{i}]"
        if not isinstance(r, dict):
            raise ValueError(f"{at} is {r!r}, expected an object")
        for key in ("name", "run_dir", "method"):
            if not isinstance(r.get(key), str) or not r[key]:
                raise ValueError(f"{at}: {key!r} is {r.get(key)!r}, expected a string")
        if Path(r["run_dir"]).is_absolute() or ".." in Path(r["run_dir"]).parts:
            raise ValueError(f"{at}: run_dir={r['run_dir']!r} must be a folder inside the "
                             "study folder")
        if not _is_finite_num(r.get("gamma")):
            raise ValueError(f"{at}: 'gamma' is {r.get('gamma')!r}, expected a number")
        if not isinstance(r.get("seed"), int) or isinstance(r["seed"], bool) or r["seed"] < 0:
            raise ValueError(f"{at}: 'seed' is {r.get('seed')!r}, expected an integer >= 0")
        for key in ("values", "overrides"):
            if not isinstance(r.get(key, {}), dict):
                raise ValueError(f"{at}: {key!r} is {r[key]!r}, expected an object")
        if not isinstance(r.get("env", ""), str):
            raise ValueError(f"{at}: 'env' is {r['env']!r}, expected a string")
        _check_option_types(r.get("values", {}), f"{at}: values")
    for i, seed in enumerate(entry.get("seeds", [])):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"{where}: seeds[{i}] is {seed!r}, expected an integer >= 0")
    for axis, values in entry.get("axes", {}).items():
        if not isinstance(values, list):
            raise ValueError(f"{where}: axes[{axis!r}] is {values!r}, expected a list")
        for i, v in enumerate(values):
            _check_option_types({axis: v}, f"{where}: axes", index=i)
    _check_option_types(entry.get("fixed", {}), f"{where}: fixed")
    return entry


def _check_option_types(values: dict[str, Any], where: str, index: int | None = None
                        ) -> None:
    """Each value of ``values`` (option or axis name -> value, from a ``study.json``) must
    have the JSON type of its option (``method``: a string; names this rt does not know are
    not checked): ``ValueError`` naming it (a damaged record would otherwise be carried on
    by the next sweep, or label the report's runs)."""
    def ok(tp: type, v: Any) -> bool:
        if tp is bool:
            return isinstance(v, bool)
        if tp is int:
            return isinstance(v, int) and not isinstance(v, bool)
        if tp is float:
            return _is_finite_num(v)
        return isinstance(v, str)

    for name, v in values.items():
        leaf = _leaves().get(name)
        if name == METHOD:
            good = isinstance(v, str)
        elif leaf is None:
            continue
        elif leaf.is_seq:
            good = isinstance(v, list) and all(ok(leaf.type, x) for x in v)
        else:
            good = ok(leaf.type, v)
        if not good:
            at = f"[{name!r}][{index}]" if index is not None else f"[{name!r}]"
            words = {bool: "true or false", int: "an integer", float: "a number"}
            want = "a string" if name == METHOD else words.get(leaf.type, "a string")
            if leaf is not None and leaf.is_seq:
                want = f"a list, each {want}"
            raise ValueError(f"{where}{at} is {json.dumps(v)[:80]}, expected {want}")


def read_study_json(path: str | Path) -> list[dict[str, Any]]:
    """The studies recorded in a ``study.json`` (see :func:`study_json`), types checked.

    Version 1 holds one study (the payload itself); version 2 holds several
    (``{"version": 2, "studies": [payload, ...]}``), one per set of fixed options that
    was swept into the same folder. ``ValueError`` naming the file and the bad key for
    anything else (``[]``, ``null``, a run without a name, a gamma that is not a number...).
    """
    path = Path(path)
    data = run_files.read_json(path)  # RunFolderError (a ValueError) for a file that is not JSON
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object (a study), got "
                         f"{type(data).__name__} {str(data)[:60]}")
    version = data.get("version", 1)
    if version == 1:
        return [_check_study_entry(data, str(path))]
    if version != 2:
        raise ValueError(f"{path}: version {version!r}, this rt reads versions 1 and 2")
    if not isinstance(data.get("studies"), list) or not data["studies"]:
        raise ValueError(f"{path}: 'studies' is {data.get('studies')!r}, expected a "
                         "non-empty list")
    return [_check_study_entry(e, f"{path}: studies[{i}]")
            for i, e in enumerate(data["studies"])]


def _stored_runs(out: Path) -> dict[str, Any]:
    """Run name -> ``(its entry, the fixed options of its study)`` of ``out/study.json``."""
    path = out / STUDY_FILE
    if not path.exists():
        return {}
    return {r["name"]: (r, entry.get("fixed", {}))
            for entry in read_study_json(path) for r in entry["runs"]}


def _check_stored(stored: dict[str, Any], name: str, run_dir: Path, method: str,
                  values: dict[str, Any], seed: int, fixed: dict[str, Any]) -> None:
    """A run folder that exists and that the stored ``study.json`` lists must have the same
    grid values and fixed options now (else the sweep would mix two studies in one folder)."""
    if name not in stored or not runs.existing_run_files(run_dir):
        return
    old, old_fixed = stored[name]
    now = {"method": method, "seed": seed, **{f"grid {k}": _jsonable(v)
                                              for k, v in values.items()}}
    before = {"method": old.get("method"), "seed": old.get("seed"),
              **{f"grid {k}": v for k, v in old.get("values", {}).items()}}
    new_fixed = {k: _jsonable(v) for k, v in fixed.items()}
    default = {k: _jsonable(v) for k, v in flatten(TrainConfig()).items()}
    for k in sorted(set(old_fixed) | set(new_fixed)):  # an option not set is its default
        before[f"fixed {k}"] = old_fixed.get(k, default.get(k, "(not set)"))
        now[f"fixed {k}"] = new_fixed.get(k, default.get(k, "(not set)"))
    diff = [k for k in now if before.get(k) != now[k]]
    diff += [k for k in before if k not in now]
    if diff:
        detail = ", ".join(f"{k}: stored {before.get(k, '(none)')!r} vs now "
                           f"{now.get(k, '(none)')!r}" for k in diff)
        raise ValueError(f"{run_dir} belongs to the study in {run_dir.parent / STUDY_FILE} "
                         f"with other options ({detail}): run the stored study's command "
                         "again, choose another --out, or remove the folder")


def study_json(study: Study, planned: list[PlannedRun], out: str | Path, command: str) -> dict:
    """The ``study.json`` payload (version 1), the contract with ``rt deep report``::

        {"version": 1, "env": str (or [str, ...] when env is an axis),
         "description": str, "axes": {axis: [values]}, "seeds": [int],
         "fixed": {flat option: value},
         "runs": [{"name", "run_dir" (relative to the study folder), "method", "env",
                   "gamma", "seed", "values": {axis: value},
                   "overrides": {option of the method preset replaced: value}}],
         "command": "rt deep sweep ..."}
    """
    out = Path(out)
    envs = list(dict.fromkeys(r.config.env for r in planned))
    return {
        "version": 1,
        "env": envs[0] if len(envs) == 1 else envs,
        "description": study.description,
        "axes": {k: [_jsonable(v) for v in vs] for k, vs in study.axes.items()},
        "seeds": list(study.seeds),
        "fixed": {k: _jsonable(v) for k, v in study.fixed.items()},
        **({"reward_from_study": study.reward_from_study} if study.reward_from_study else {}),
        "runs": [{"name": r.name, "run_dir": str(r.run_dir.relative_to(out)),
                  "method": r.method, "env": r.config.env, "gamma": r.gamma, "seed": r.seed,
                  "values": {k: _jsonable(v) for k, v in r.values.items()},
                  "overrides": {k: _jsonable(v[1]) for k, v in r.overrides.items()}}
                 for r in planned],
        "command": command,
    }


def write_study(study: Study, planned: list[PlannedRun], out: str | Path, command: str) -> Path:
    """Write ``<out>/study.json`` atomically (see :func:`study_json`); every study swept
    into ``out`` stays recorded.

    A study run part by part (``--grid gamma=0.5``, then ``--grid gamma=0.3``) with the same
    fixed options is one study: the stored one's runs that this plan does not list stay
    listed (after this plan's), and the axes and seeds are the union of both. A study with
    other fixed options is another study: it is added beside the stored ones (version 2,
    ``{"version": 2, "studies": [...]}``), so that ``rt deep report <out>`` shows the runs of
    all of them. A run this plan lists is dropped from the other studies' lists (the folder
    is this study's now; :func:`plan` has refused the folder if it held another study's run)
    unless another sweep holds the folder (it is training that study's run there, which has
    written nothing yet): then the run stays the other study's and this one's list leaves it
    out (its sweep skips it, see :func:`rt.deep.engines._claim`).

    Two sweeps of one folder update it in turn (a lock on ``<out>/.study.lock``), so that
    neither loses the other's study.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _study_lock(out):
        return _write_study(study, planned, out, command)


@contextlib.contextmanager
def _study_lock(out: Path):
    """Hold ``out/.study.lock`` (blocking: the other sweep's update takes milliseconds)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with (out / STUDY_LOCK).open("a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield  # closing the file releases the lock


def _held_by_a_sweep(run_dir: Path) -> bool:
    """Whether a sweep holds ``run_dir``'s :data:`SWEEP_LOCK` (it is training the run)."""
    if not (run_dir / SWEEP_LOCK).exists():
        return False
    try:
        runs.RunLock(run_dir, SWEEP_LOCK).acquire().release()
    except runs.RunFolderError:
        return True
    return False


def _write_study(study: Study, planned: list[PlannedRun], out: Path, command: str) -> Path:
    payload = study_json(study, planned, out, command)
    path = out / STUDY_FILE
    studies = read_study_json(path) if path.exists() else []
    names = {r["name"] for r in payload["runs"]}
    merged = False
    kept_studies: list[dict[str, Any]] = []
    for old in studies:
        old = {k: v for k, v in old.items() if k != "version"}
        if not merged and old.get("fixed", {}) == payload["fixed"]:
            merged = True
            payload["runs"] += [r for r in old["runs"] if r["name"] not in names]
            for axis, values in old.get("axes", {}).items():
                now = payload["axes"].setdefault(axis, [])
                now += [v for v in values if v not in now]
            payload["seeds"] = sorted({*payload["seeds"], *old.get("seeds", [])})
            envs = list(dict.fromkeys(r.get("env", "") for r in payload["runs"]))
            payload["env"] = envs[0] if len(envs) == 1 else envs
            kept_studies.append(payload)
            continue
        held = {r["name"] for r in old["runs"]
                if r["name"] in names and _held_by_a_sweep(out / r["run_dir"])}
        old["runs"] = [r for r in old["runs"] if r["name"] not in names or r["name"] in held]
        payload["runs"][:] = [r for r in payload["runs"] if r["name"] not in held]
        if old["runs"]:
            kept_studies.append(old)
    if not merged and payload["runs"]:
        kept_studies.append(payload)
    if len(kept_studies) == 1:
        return run_files.write_json(path, kept_studies[0])  # version 1: one study
    for entry in kept_studies:
        entry.pop("version", None)
    return run_files.write_json(path, {"version": 2, "studies": kept_studies})
