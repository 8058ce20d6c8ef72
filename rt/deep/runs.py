"""Run folders: their names, files, lock, config, evaluation log, checksummed checkpoints.

Layout of a run directory (the file names below are the only place they are spelled)::

    config.json          the TrainConfig (nested, see rt.deep.train), library versions, machine
    evals.csv            one row per evaluation (deterministic columns only: no wall time):
                         returns, episode length, forward distance and speed (blank where
                         the env reports no position), critic loss and mean Q1; with r~:
                         held-out ranking accuracy beside a constant r~'s and on equal-length
                         pairs (and both on the run's own tweak_pairing), r~ mean / std /
                         min / max on the TD3 batch, its correlation with r, the tweaker
                         loss (rt.deep.train.HELDOUT/REWARD_COLUMNS)
    learning_curve.png   mean +- std of the evaluation return against env steps
    final.json           re-evaluation of the best and of the last policy (the run finished)
    checkpoint.pt        latest full training state (networks, optimizers, buffer, RNGs)
    checkpoint.prev.pt   the checkpoint before it (the way back if checkpoint.pt is damaged)
    best_actor.pt        actor weights of the best evaluation so far, with the r~ of then
    last_actor.pt        the same for the last policy, written when the run finishes (a
                         finished run needs no checkpoint.pt to be loaded or reused)
    tb/                  TensorBoard events
    .lock                held (flock) by the process training in the folder

Safety rules (tested in ``tests/test_run_folder_safety.py``):

* a fresh run refuses a folder that holds a run's files unless ``overwrite`` is given
  (:func:`prepare_fresh`); a run holds :class:`RunLock` for as long as it writes;
* every file is written to a per-process temporary file and renamed over the old one
  (:func:`save_atomic`, :func:`write_text_atomic`): a kill leaves the old or the new file;
* ``.pt`` files are plain ``torch.save`` files of a dict (``torch.load(path,
  weights_only=True)`` opens them) that holds, under :data:`DIGEST`, the sha256 of the rest
  of its content (:func:`content_digest`), checked by :func:`load`: a damaged file raises
  :class:`CheckpointError` naming the file and the way out, never loads silently (files of
  the first format, :data:`MAGIC` header, still load; docs/reliability.md "File format");
* ``.pt`` payloads record the env they were written for (:data:`ENV`, :func:`env_record`:
  id, mode, observation and action shapes), checked by :func:`check_env_record` against the
  run's config when loaded (files written before the record are not checked);
* ``final.json`` is read strictly (:func:`read_final`): numbers are numbers (not booleans,
  not integers too large for a float), a NaN mean only where no episode was re-evaluated.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import errno
import hashlib
import importlib.metadata
import io
import json
import math
import os
import platform
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

CONFIG = "config.json"
EVALS = "evals.csv"
CURVE = "learning_curve.png"
FINAL = "final.json"
#: wall seconds a finished run trained for, over all its processes, and its steps/s (not
#: part of final.json, which same seed makes the same; with other work on the cores, the
#: cost there, not the speed of the code: benchmarks/deep.py times that)
TIMING = "timing.json"
CHECKPOINT = "checkpoint.pt"
#: A checkpoint carried to another machine in parts (studies/carry_unfinished.sh keep): the
#: parts' sha256; ``restore`` joins them back into checkpoint.pt.
CARRIED = "carry.checkpoint.sha256"
PREVIOUS = "checkpoint.prev.pt"
BEST = "best_actor.pt"
LAST = "last_actor.pt"
TB = "tb"
LOCK = ".lock"
#: The files (and folder) that make a folder a run folder.
RUN_FILES = (CONFIG, EVALS, FINAL, TIMING, CHECKPOINT, PREVIOUS, BEST, LAST, CURVE, TB)
#: Key of a ``.pt`` file's dict holding :func:`content_digest` of the rest of the dict.
DIGEST = "content_sha256"
#: First bytes of a ``.pt`` file of the first format (written until 2026-12-25; every
#: committed ``best_actor.pt`` / ``last_actor.pt`` of studies/results): a sha256 digest of
#: the rest of the file (32 bytes) follows, then the ``torch.save`` payload. :func:`load`
#: reads them; nothing writes them.
MAGIC = b"RTCKPT1\n"
#: Key of a ``.pt`` payload (checkpoint, best / last actor) holding :func:`env_record`.
ENV = "env"
#: The keys of :func:`env_record`.
ENV_KEYS = ("id", "mode", "obs_shape", "action_shape")


class RunFolderError(ValueError):
    """A run folder cannot be used as asked (holds another run, is locked, is damaged)."""


class CheckpointError(RunFolderError):
    """A checkpoint file is missing, damaged or not one of ours."""


# ---------------------------------------------------------------------------- names
#: The longest run-folder name (filesystems allow 255 bytes).
MAX_NAME = 200
#: Axes spelled other than ``<axis><value>`` in a run name: a frozen-r~ run's source method
#: and source seed (``rt deep sweep`` with ``reward_from_study``, :mod:`rt.deep.study`).
NAME_PARTS = {"reward_from": "from-{}", "reward_from_seed": "r{}"}
#: Axes that are not part of the name's ``-<axis><value>`` list (they lead it).
_LEADING = ("method", "gamma", "env")


def name_value(v: Any) -> str:
    """A value as a run name spells it: floats by ``repr``, lists joined by ``x``."""
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (tuple, list)):
        return "x".join(map(name_value, v))
    return str(v)


def safe_name(text: str) -> str:
    """Only letters, digits and ``._+-`` (others become ``_``); no leading dot or dash."""
    import re

    out = re.sub(r"[^A-Za-z0-9._+-]", "_", text)
    return re.sub(r"^[.-]+", "_", out)


def values_hash(values: dict[str, Any]) -> str:
    """``h`` + 8 hex digits of a hash of ``values`` (as names spell them)."""
    text = json.dumps({k: name_value(v) for k, v in values.items()}, sort_keys=True)
    return "h" + hashlib.sha256(text.encode()).hexdigest()[:8]


def run_name(method: str, gamma: float, seed: int, values: dict[str, Any], *,
             tag: str = "") -> str:
    """The one naming scheme of run folders (``rt deep sweep``, ``rt deep train``'s default).

    ``[<env>-]<method>-g<gamma>[-<axis><value>...][-<tag>]-s<seed>``, e.g.
    ``ContinuousPuddle-v0-rt-g0.5-tweak_every12-s0``. ``values`` are the run's grid values
    (``method`` and ``gamma`` among them are not repeated; ``env`` becomes the prefix,
    without its namespace: ``rt/ContinuousPuddle-v0`` -> ``ContinuousPuddle-v0``; a bool
    axis is ``-<axis>`` or ``-no-<axis>``; the axes of :data:`NAME_PARTS` as spelled there,
    e.g. ``-from-rt-r0`` for a fresh agent on the frozen r~ of an ``rt`` run of seed 0).
    ``tag`` (e.g. :func:`options_tag`) goes before the seed. Filesystem-safe and at most
    :data:`MAX_NAME` characters before the seed (a longer one is cut and hashed);
    :func:`unique_names` makes a study's names unique. ``rt deep compare`` groups runs by
    the name without its ``-s<seed>`` suffix.
    """
    parts = [safe_name(str(values["env"]).rsplit("/", 1)[-1])] if "env" in values else []
    parts += [safe_name(method), f"g{float(gamma)!r}"]
    for axis, v in values.items():
        if axis in _LEADING:
            continue
        if axis in NAME_PARTS:
            parts.append(safe_name(NAME_PARTS[axis].format(name_value(v))))
        elif isinstance(v, bool):
            parts.append(axis if v else f"no-{axis}")
        else:
            parts.append(safe_name(f"{axis}{name_value(v)}"))
    if tag:
        parts.append(safe_name(tag))
    stem = "-".join(parts)
    if len(stem) > MAX_NAME:
        stem = f"{stem[:MAX_NAME - 10]}-{values_hash(values)}"
    return f"{stem}-s{int(seed)}"


def unique_names(cells: list[tuple[str, dict[str, Any], int]]) -> list[str]:
    """Names made unique: ``cells`` are ``(name, values, seed)``; runs whose names collide
    (case-insensitively) while their values differ get ``-h<hash of their values>`` before
    the seed."""
    groups: dict[str, list[int]] = {}
    for i, (name, _, _) in enumerate(cells):
        groups.setdefault(name.lower(), []).append(i)
    names = [c[0] for c in cells]
    for idx in groups.values():
        if len(idx) > 1:
            for i in idx:
                name, values, seed = cells[i]
                stem = name[: -len(f"-s{seed}")]
                names[i] = f"{stem}-{values_hash(values)}-s{seed}"
    if len({n.lower() for n in names}) != len(names):  # pragma: no cover - a hash collision
        raise ValueError("two runs of the grid got the same folder name: " + ", ".join(
            n for n in names if sum(m.lower() == n.lower() for m in names) > 1))
    return names


def options_tag(options: dict[str, Any]) -> str:
    """``h`` + 8 hex digits of a hash of ``options`` (``""`` if empty): two runs that differ
    in an option not spelled in their name still get different folders."""
    if not options:
        return ""
    text = json.dumps(options, sort_keys=True, default=str)
    return "h" + hashlib.sha256(text.encode()).hexdigest()[:8]


def existing_run_files(run_dir: Path) -> list[str]:
    """The names of :data:`RUN_FILES` present in ``run_dir``."""
    return [name for name in RUN_FILES if (run_dir / name).exists()]


def prepare_fresh(run_dir: Path, overwrite: bool) -> None:
    """Make ``run_dir`` ready for a new run.

    Raises :class:`RunFolderError` if it holds any of :data:`RUN_FILES` and ``overwrite`` is
    false; with ``overwrite`` those files are deleted (other files are left alone).
    """
    found = existing_run_files(run_dir)
    if found and not overwrite:
        raise RunFolderError(
            f"run_dir={str(run_dir)!r} already holds a run ({', '.join(found)}): pass --resume "
            "to continue it, --overwrite to replace it, or choose another --run-dir")
    for name in found:
        p = run_dir / name
        shutil.rmtree(p) if p.is_dir() else p.unlink()


class RunLock:
    """An exclusive lock on ``run_dir/<name>`` (``fcntl.flock``; default :data:`LOCK`, held
    while a run writes; ``rt deep sweep`` holds its own name while it trains the run).

    The kernel releases it when the process dies, so a killed run never leaves a stale
    lock. Raises :class:`RunFolderError` naming the holder's pid if another process has it.
    Where ``fcntl`` does not exist (Windows) the lock is a no-op.
    """

    def __init__(self, run_dir: Path, name: str = LOCK) -> None:
        self.path = Path(run_dir) / name
        self._file = None

    def acquire(self) -> RunLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            f = self.path.open("a+")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = f.read().strip() or "unknown"
                f.close()
                raise RunFolderError(
                    f"run_dir={str(self.path.parent)!r} is in use by another process (pid "
                    f"{holder}): wait for it to finish or stop it (SIGTERM checkpoints it)"
                ) from None
            # a holder that released meanwhile unlinked the file we opened: lock the new one
            try:
                if os.fstat(f.fileno()).st_ino == os.stat(self.path).st_ino:
                    break
            except FileNotFoundError:
                pass
            f.close()
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._file = f
        return self

    def release(self) -> None:
        """Delete the lock file (while still holding it, so no one else holds that file;
        :meth:`acquire` re-checks the path after locking) and release the lock: a finished
        run leaves no ``.lock`` behind."""
        if self._file is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
            self._file.close()  # closing releases the flock
            self._file = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def versions() -> dict[str, str]:
    """Versions of the libraries a result depends on."""
    out = {"python": platform.python_version()}
    # key: import name; value: the distribution's version (rt is distributed as
    # reward-tweaking; the name "rt" on the public index is another project)
    dists = {"rt": "reward-tweaking", "gymnasium": "gymnasium", "mujoco": "mujoco",
             "torch": "torch", "numpy": "numpy"}
    for name, dist in dists.items():
        try:
            out[name] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``'s first ``model name``; else
    ``platform.processor()``, which may be empty): two machines of one kind can differ in
    speed by 2x, and this is what tells them apart in a run's config."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine() -> dict[str, object]:
    """What the arithmetic and the speed depend on: platform, CPU model, AMX bf16 support
    and what ``auto`` resolves to."""
    from rt.deep.cpu import has_amx_bf16, resolve_precision

    return {"platform": platform.platform(), "processor": platform.machine(),
            "cpu": cpu_model(), "amx_bf16": has_amx_bf16(),
            "auto_precision": resolve_precision("auto")}


def remove_stale_temporaries(run_dir: Path) -> None:
    """Delete the temporary files (``.<name>.<pid>.tmp``) a killed writer left in
    ``run_dir``; call it with the run's :class:`RunLock` held (then no writer is active)."""
    for stale in Path(run_dir).glob(".*.tmp"):
        with contextlib.suppress(OSError):
            stale.unlink()


#: How the evaluation reset seeds of a run are made (``rt.deep.train.eval_seeds``), recorded
#: in ``config.json`` as ``eval_seeding``: 1 (runs without the key) is ``seed * 1_000_003 +
#: 10_000_000 + i`` for training-time evaluations and ``+ 20_000_000`` for the final one,
#: which collide across runs 10 seeds apart; 2 is injective in (seed, purpose, episode).
EVAL_SEEDING = 2


def write_config(run_dir: Path, cfg: Any) -> Path:
    """Write ``config.json``: the dataclass ``cfg``, :func:`versions`, :func:`machine` and
    the evaluation seeding scheme :data:`EVAL_SEEDING`."""
    path = run_dir / CONFIG
    payload = {"config": dataclasses.asdict(cfg), "versions": versions(), "machine": machine(),
               "eval_seeding": EVAL_SEEDING}
    write_text_atomic(path, json.dumps(payload, indent=2, default=str) + "\n")
    return path


def record_resume(run_dir: Path, step: int, cfg: Any) -> str:
    """Append ``{"step", "machine"}`` to ``config.json``'s ``resumed`` list (the machine a run
    continued on, since a checkpoint may travel to another machine) and return a warning
    (``""`` if none): where an option ``*precision`` of ``cfg`` is ``"auto"`` and ``auto``
    resolves otherwise here than on the machine the run last ran on (e.g. bf16 on AMX, fp32
    without), the rest of the run computes in the other precision."""
    path = Path(run_dir) / CONFIG
    payload = json.loads(path.read_text())
    here = machine()
    before = (payload.get("resumed") or [{}])[-1].get("machine") or payload.get("machine", {})
    payload.setdefault("resumed", []).append({"step": int(step), "machine": here})
    write_text_atomic(path, json.dumps(payload, indent=2, default=str) + "\n")
    from rt.config import flatten

    autos = sorted(k for k, v in flatten(cfg).items() if k.endswith("precision") and v == "auto")
    was = before.get("auto_precision")
    if autos and was is not None and was != here["auto_precision"]:
        return (f"{', '.join(autos)}='auto' resolved to {was} where this run ran until step "
                f"{step} and resolves to {here['auto_precision']} here: the rest of the run "
                f"computes in {here['auto_precision']} (recorded in {path.name}, 'resumed')")
    return ""


def read_eval_seeding(run_dir: Path) -> int:
    """The evaluation seeding scheme of the run in ``run_dir`` (see :data:`EVAL_SEEDING`;
    1 for a run written before the key existed). ``RunFolderError`` naming the file for an
    unknown scheme."""
    path = Path(run_dir) / CONFIG
    payload = json.loads(path.read_text())
    scheme = payload.get("eval_seeding", 1) if isinstance(payload, dict) else 1
    if scheme not in (1, 2) or isinstance(scheme, bool):
        raise RunFolderError(f"{path}: eval_seeding={scheme!r}, this rt knows 1 and 2")
    return int(scheme)


def read_machines(run_dir: Path) -> list[dict]:
    """The machines a run computed on, in order: ``config.json``'s ``machine`` (where it
    started; ``{}`` in configs older than that field) and those of its ``resumed`` list."""
    payload = json.loads((Path(run_dir) / CONFIG).read_text())
    return [payload.get("machine") or {}] + [r.get("machine") or {}
                                             for r in payload.get("resumed") or []]


def resolved_precision(cfg: Any, machines: Sequence[dict]) -> str:
    """The arithmetic a run computed in: its active ``*precision`` options, ``auto`` resolved
    on each machine it ran on (``"td3_precision=fp32 tweak_precision=fp32"``; a run resumed on
    a machine where ``auto`` resolves otherwise: ``"tweak_precision=fp32->bf16"``; ``auto``
    on a machine that did not record it: ``"auto?"``)."""
    from rt.config import flatten

    inactive = set(getattr(cfg, "inactive_options", tuple)())
    out = []
    for k, v in sorted(flatten(cfg).items()):
        if not k.endswith("precision") or k in inactive:
            continue
        if v == "auto":
            seen = [m.get("auto_precision") or "auto?" for m in machines] or ["auto?"]
            v = "->".join(dict.fromkeys(seen))
        out.append(f"{k}={v}")
    return " ".join(out)


def read_config(run_dir: Path) -> dict:
    """The ``config`` part of ``config.json``; :class:`RunFolderError` naming the file if it
    is missing or not valid JSON."""
    path = Path(run_dir) / CONFIG
    try:
        payload = json.loads(path.read_text())
        return payload["config"]
    except FileNotFoundError:
        raise RunFolderError(f"{path} does not exist: not a run folder") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as e:
        raise RunFolderError(f"{path} is damaged ({type(e).__name__}: {e}): restore it, or "
                             "start the run afresh with --overwrite") from None


def check_resumable(run_dir: Path, cfg: Any, ignore: Sequence[str] = ("resume", "run_dir")) -> None:
    """Raise ``ValueError`` if ``run_dir``'s saved config differs from ``cfg`` (bar ``ignore``).

    Configs are compared by their flat option names (:func:`rt.config.flatten`); the saved
    one is read with ``type(cfg).from_saved`` where it exists (old layouts, options that did
    not exist yet count as their default). Options that have no effect on either run
    (``cfg.inactive_options()`` where it exists, e.g. the ``tweak_*`` options of a run
    without r~) are not compared.
    """
    from rt.config import flatten, from_flat

    saved_dict = read_config(run_dir)
    reader = getattr(type(cfg), "from_saved", None)
    try:
        saved = reader(saved_dict) if reader else from_flat(type(cfg), saved_dict)
    except (ValueError, TypeError) as e:
        raise RunFolderError(f"{Path(run_dir) / CONFIG}: saved config cannot be read ({e})") \
            from None
    a, b = flatten(saved), flatten(cfg)
    inactive = getattr(cfg, "inactive_options", None)
    if inactive is not None and inactive() == saved.inactive_options():
        ignore = (*ignore, *inactive())  # options with no effect on either run
    diff = {k: (a[k], b[k]) for k in b if k not in ignore and a[k] != b[k]}
    if diff:
        detail = ", ".join(f"{k}: saved {x!r} vs now {y!r}" for k, (x, y) in diff.items())
        raise RunFolderError(f"--resume in {run_dir}: config differs ({detail})")


def write_evals(run_dir: Path, rows: list[dict[str, float]]) -> Path:
    """(Re)write ``evals.csv`` from all evaluation rows (so a resume drops rows past the
    checkpoint)."""
    path = run_dir / EVALS
    if not rows:
        return path
    fields = list(rows[0].keys())
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\r\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: _fmt_count(row[k]) if k in EVALS_COUNTS else _fmt(row[k])
                    for k in fields})
    write_text_atomic(path, buf.getvalue())
    return path


#: Columns of ``evals.csv`` that count (env steps, episodes): written as integers
#: (``10000``, not ``10000.0``; files written before read the same).
EVALS_COUNTS = ("step", "episodes")


def _fmt_count(v: Any) -> str:
    """A count as an integer where it is one (else as :func:`_fmt`)."""
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) \
            and math.isfinite(float(v)) and float(v) == int(v):
        return str(int(v))
    return _fmt(v)


#: Columns of ``evals.csv`` every row has, always a finite number (:func:`read_evals`).
EVALS_REQUIRED = ("step", "return_mean")


def read_evals(run_dir: Path) -> list[dict[str, float]]:
    """Rows of ``evals.csv`` as floats (an empty field reads as NaN); a damaged file raises
    :class:`RunFolderError` naming it, the row and the column.

    Damaged: not UTF-8, no header or no rows (:func:`write_evals` never writes either), cut
    short (the last line has no end of line; every line it writes has one), no column of
    :data:`EVALS_REQUIRED`, a field that is not a number, or a step / return that is not
    finite (NaN, inf, ``1e400``) or empty: a reader would otherwise drop the row or plot it
    as NaN without a word.
    """
    path = Path(run_dir) / EVALS
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise RunFolderError(f"{path} is damaged: not UTF-8 ({e})") from None
    if text and not text.endswith("\n"):
        raise RunFolderError(f"{path} is damaged: truncated (its last line, "
                             f"{text.splitlines()[-1][-40:]!r}, has no end of line)")
    reader = csv.DictReader(io.StringIO(text, newline=""))
    rows = []
    for i, row in enumerate(reader, start=2):
        try:
            rows.append({k: float(v) if v != "" else float("nan") for k, v in row.items()})
        except (TypeError, ValueError):
            bad = next(k for k, v in row.items() if not _is_number(v))
            raise RunFolderError(f"{path} is damaged: line {i}, column {bad!r} holds "
                                 f"{row[bad]!r}, not a number") from None
        for k in EVALS_REQUIRED:
            if k in row and not math.isfinite(rows[-1][k]):
                what = "is empty" if row[k] == "" else f"holds {row[k]!r}"
                raise RunFolderError(f"{path} is damaged: line {i}, column {k!r} {what}, "
                                     "not a finite number")
    header = reader.fieldnames
    if not header:
        raise RunFolderError(f"{path} is damaged: no header line (empty file)")
    missing = [k for k in EVALS_REQUIRED if k not in header]
    if missing:
        raise RunFolderError(f"{path} is damaged: no column {missing[0]!r} (header: "
                             f"{','.join(map(str, header))[:200]})")
    if not rows:
        raise RunFolderError(f"{path} is damaged: a header but no rows")
    return rows


def _is_number(v: Any) -> bool:
    if v == "":
        return True
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


def _fmt(v: Any) -> str:
    """A CSV field: floats by ``repr`` (round-trips exactly), NaN (not measured) blank."""
    if isinstance(v, (float, np.floating)):
        return "" if np.isnan(v) else repr(float(v))
    return str(v)


def plot_learning_curve(run_dir: Path, rows: list[dict[str, float]], title: str) -> Path:
    """Save the evaluation return (mean +- std over episodes) against env steps.

    The figure is freed before returning: a matplotlib figure is a reference cycle (about
    1 MiB with its Agg canvas) that ``plt.close`` leaves to the cyclic GC, whose full
    collections CPython runs only every few dozen evaluations in a training process, so
    RSS grew with every evaluation until one came (``tests/test_memory.py``).
    """
    import gc

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = run_dir / CURVE
    step = np.array([r["step"] for r in rows])
    mean = np.array([r["return_mean"] for r in rows])
    std = np.array([r["return_std"] for r in rows])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(step, mean, marker="o", ms=3, label="mean over the evaluation episodes")
    ax.fill_between(step, mean - std, mean + std, alpha=0.25,
                    label="± std over the evaluation episodes")
    ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (true total reward)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    del fig, ax
    gc.collect()  # the figure's cycle, now unreachable
    write_bytes_atomic(path, buf.getvalue())
    return path


def _tmp_path(path: Path) -> Path:
    """A temporary file beside ``path``, private to this process (two writers never share
    one)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_bytes_atomic(path: Path, data: bytes | memoryview, *, fsync: bool = False) -> Path:
    """Write ``data`` to a per-process temporary file beside ``path``, then ``os.replace``.

    A reader (or a resume after a kill) sees the old or the new file, never half of one.
    A failed write (full disk, ``ulimit -f``) removes the temporary file and raises
    ``OSError`` naming ``path`` and the size; the old file is left as it was.
    """
    path = Path(path)
    tmp = _tmp_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        reason = {errno.ENOSPC: "no space left on the device",
                  errno.EFBIG: "file size limit exceeded",
                  errno.EDQUOT: "disk quota exceeded"}.get(e.errno, e.strerror or str(e))
        raise OSError(e.errno, f"could not write {path} ({len(data) / 1e6:.1f} MB): {reason}; "
                      f"the previous {path.name} (if any) is unchanged") from None
    os.replace(tmp, path)
    return path


def write_text_atomic(path: Path, text: str) -> Path:
    """:func:`write_bytes_atomic` of UTF-8 text."""
    return write_bytes_atomic(path, text.encode())


def content_digest(obj: Any) -> str:
    """sha256 (hex) of a ``.pt`` payload's content: every key, value, tensor dtype, shape and
    byte, in order (dicts in insertion order, which ``torch.load`` keeps).

    A value is one of: dict (keys of the types below), list, tuple, str, bytes, bool, int,
    float (its exact ``float.hex``), None, ``torch.Tensor`` or ``np.ndarray``; anything else
    raises ``TypeError`` naming its type. Two payloads with the same digest load to equal
    content, whichever file bytes hold them.
    """
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def _feed(h: Any, x: Any) -> None:
    import torch

    if isinstance(x, dict):
        h.update(b"d%d;" % len(x))
        for k, v in x.items():
            _feed(h, k)
            _feed(h, v)
    elif isinstance(x, (list, tuple)):
        h.update(b"%s%d;" % (b"l" if isinstance(x, list) else b"t", len(x)))
        for v in x:
            _feed(h, v)
    elif isinstance(x, torch.Tensor):
        t = x.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy())
    elif isinstance(x, np.ndarray):
        a = np.ascontiguousarray(x)
        h.update(f"N{a.dtype.str}{a.shape};".encode())
        h.update(a.reshape(-1).view(np.uint8))
    elif isinstance(x, str):
        b = x.encode("utf-8", "surrogatepass")
        h.update(b"s%d;" % len(b) + b)
    elif isinstance(x, bytes):
        h.update(b"b%d;" % len(x) + x)
    elif x is None or isinstance(x, bool):
        h.update(b"%r;" % x)
    elif isinstance(x, int):
        h.update(b"i%d;" % x)
    elif isinstance(x, float):
        h.update(b"f" + float(x).hex().encode() + b";")
    else:
        raise TypeError(f"a .pt payload cannot hold a {type(x).__name__} ({x!r:.80}): "
                        "only dicts, lists, tuples, str, bytes, numbers, None and tensors")


def save_atomic(obj: dict, path: Path, *, keep_previous: bool = False) -> Path:
    """``torch.save`` a dict with its :func:`content_digest`, written atomically to ``path``.

    The file is a plain ``torch.save`` file of ``{**obj, DIGEST: content_digest(obj)}``:
    ``torch.load(path, weights_only=True)`` opens it, and :func:`load` checks the digest.
    With ``keep_previous`` the file it replaces is kept as :data:`PREVIOUS` beside it (a hard
    link, so ``path`` exists at every moment).
    """
    import torch

    path = Path(path)
    if not isinstance(obj, dict):
        raise TypeError(f"save_atomic({path.name}): the payload must be a dict, not "
                        f"{type(obj).__name__}")
    if DIGEST in obj:
        raise ValueError(f"save_atomic({path.name}): the payload has a key {DIGEST!r} already "
                         "(pass the dict that runs.load returned, without it)")
    buf = io.BytesIO()
    torch.save({**obj, DIGEST: content_digest(obj)}, buf)
    data = buf.getbuffer()
    prev = path.with_name(PREVIOUS)
    if keep_previous and path.exists() and not (prev.exists() and os.path.samefile(path, prev)):
        # (after a kill between these two steps both names are one file: nothing to keep)
        link = _tmp_path(prev)
        with contextlib.suppress(FileNotFoundError):
            link.unlink()
        os.link(path, link)
        os.replace(link, prev)
        with contextlib.suppress(FileNotFoundError):  # rename onto the same file is a no-op
            link.unlink()
    return write_bytes_atomic(path, data, fsync=True)


def _way_out(path: Path) -> str:
    prev = path.with_name(PREVIOUS)
    if path.name == CHECKPOINT and prev.exists():
        return (f"the previous checkpoint is {prev}: `mv {prev} {path}` and --resume again "
                "(it is one checkpoint interval older), or start afresh with --overwrite")
    if path.name == CHECKPOINT:
        return "start the run afresh with --overwrite"
    return "delete it, or start the run afresh with --overwrite"


def load(path: Path) -> Any:
    """Load a file written by :func:`save_atomic`, checking its :func:`content_digest`.

    Returns the dict that was saved (without :data:`DIGEST`). Files of the first format
    (:data:`MAGIC` header and a sha256 of the file) load, checked by that sha256. A
    missing, empty, truncated, damaged or foreign file (a ``torch.save`` file without the
    digest included) raises :class:`CheckpointError` naming it and the way out.
    """
    import torch

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} does not exist") from None
    head = len(MAGIC) + 32
    damaged = (f"{path} is damaged: its content ({len(data)} bytes) does not match its "
               f"sha256 (truncated, or bytes changed on disk): {_way_out(path)}")
    if data.startswith(MAGIC):  # the first format: the digest of the file's bytes
        if len(data) < head:
            raise CheckpointError(f"{path} is truncated ({len(data)} bytes): {_way_out(path)}")
        digest, payload = data[len(MAGIC):head], memoryview(data)[head:]
        if hashlib.sha256(payload).digest() != digest:
            raise CheckpointError(damaged)
    elif data.startswith(b"PK\x03\x04"):  # a torch.save zip
        payload = memoryview(data)
    else:
        what = "empty" if not data else "not an rt checkpoint (unknown header)"
        raise CheckpointError(f"{path} is {what}: {_way_out(path)}")
    try:
        obj = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means a bad file
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise CheckpointError(f"{path} cannot be read ({type(e).__name__}: {first[:200]}): "
                              f"{_way_out(path)}") from None
    if data.startswith(MAGIC):
        return obj
    if not isinstance(obj, dict) or not isinstance(obj.get(DIGEST), str):
        raise CheckpointError(f"{path} holds no {DIGEST} (a torch file not written by rt, or "
                              f"damaged): {_way_out(path)}")
    digest = obj.pop(DIGEST)
    try:
        ok = content_digest(obj) == digest
    except TypeError:
        ok = False
    if not ok:
        raise CheckpointError(damaged)
    return obj


def arrays_to_tensors(d: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """numpy arrays -> tensors (so checkpoints load with ``weights_only=True``)."""
    import torch

    return {k: torch.from_numpy(np.array(v)) for k, v in d.items()}


def tensors_to_arrays(d: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    return {k: v.numpy() for k, v in d.items()}


def write_json(path: Path, payload: dict) -> Path:
    """Write ``payload`` as JSON atomically (NaN written as ``NaN``)."""
    return write_text_atomic(path, json.dumps(payload, indent=2, default=float) + "\n")


def read_json(path: Path) -> dict:
    """A JSON file of a run folder; :class:`RunFolderError` naming it if damaged (not JSON,
    not UTF-8, or an integer past Python's limit of digits for parsing)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"{path} does not exist") from None
    except (ValueError, UnicodeDecodeError) as e:  # JSONDecodeError is a ValueError
        raise RunFolderError(f"{path} is damaged ({type(e).__name__}: {e})") from None


#: Numbers of ``final.json``'s ``best`` / ``last`` (:func:`rt.deep.train.final_evaluation`):
#: real-valued keys, and counts (integers >= 0). ``distance`` may be null (no position).
FINAL_REALS = ("mean", "std", "min", "max", "length", "distance", "train_eval_mean")
FINAL_COUNTS = ("episodes", "step")


def _json_spelling(v: Any) -> str:
    """``v`` as JSON spells it where that is clearer than Python (true, null)."""
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    return repr(v)


def _final_number(path: Path, key: str, v: Any, *, count: bool) -> float | int:
    """One number of ``final.json`` (``key``: dotted, ``best.mean``), checked."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        want = "an integer >= 0" if count else "a number"
        raise RunFolderError(f"{path}: {key!r} is {_json_spelling(v)}, expected {want}")
    if count:
        if not isinstance(v, int) or v < 0:
            raise RunFolderError(f"{path}: {key!r} is {v!r}, expected an integer >= 0")
        return v
    if isinstance(v, int):
        try:
            return float(v)
        except OverflowError:
            from decimal import Decimal

            raise RunFolderError(
                f"{path}: {key!r} is {Decimal(v):.6e} (an integer of {len(str(abs(v)))} "
                "digits), too large for a float") from None
    if math.isinf(v):
        raise RunFolderError(f"{path}: {key!r} is {v!r}, expected a finite number")
    return v


def read_final(path: Path) -> dict:
    """``final.json``, read strictly; :class:`RunFolderError` naming the file and the key.

    It must be an object with objects ``best`` and ``last``, each with a ``mean``. Their
    numbers (:data:`FINAL_REALS`, :data:`FINAL_COUNTS`) must be JSON numbers: ``true`` /
    ``false`` / strings are refused (``float(True)`` would read as a score of 1), an integer
    too large for a float (``1e400`` written as digits) is named with its value, infinities
    are refused; ``distance`` may be null (an env without a position).

    NaN: a run trained with ``final_episodes=0`` records ``{"best": {"mean": NaN}, "last":
    {"mean": NaN}}`` (no ``episodes``): a finished run without a final score, kept as NaN
    (:class:`rt.deep.records.RunRecord` says ``"no final score"``). Where ``episodes`` >= 1 a
    NaN is a NaN return of the re-evaluation (the env or the policy produced NaN): refused,
    since no statistic of a study can use it and it is neither "no score" nor unfinished.

    Returns
    -------
    dict
        The file, with its numbers as ``float`` (reals) and ``int`` (counts); other keys
        as they are.
    """
    path = Path(path)
    final = read_json(path)
    if not isinstance(final, dict):
        raise RunFolderError(f"{path}: {_json_spelling(final)[:60]}, expected an object with "
                             "'best' and 'last'")
    out = dict(final)
    for which in ("best", "last"):
        part = final.get(which)
        if not isinstance(part, dict):
            what = "missing" if which not in final else f"{_json_spelling(part)[:60]}"
            raise RunFolderError(f"{path}: {which!r} is {what}, expected an object with a "
                                 "'mean'")
        if "mean" not in part:
            raise RunFolderError(f"{path}: no {which + '.mean'!r} (damaged)")
        checked = dict(part)
        for key in FINAL_COUNTS:
            if key in part:
                checked[key] = _final_number(path, f"{which}.{key}", part[key], count=True)
        for key in FINAL_REALS:
            if key in part and not (key == "distance" and part[key] is None):
                checked[key] = _final_number(path, f"{which}.{key}", part[key], count=False)
        episodes = checked.get("episodes", 0)
        for key in FINAL_REALS:
            v = checked.get(key)
            if isinstance(v, float) and math.isnan(v) and episodes:
                raise RunFolderError(
                    f"{path}: {which + '.' + key!r} is NaN over {episodes} episodes, expected "
                    "a number (a NaN return of the re-evaluation: re-evaluate the run with rt "
                    "deep eval; NaN means only a run with final_episodes=0, no episodes)")
        out[which] = checked
    return out


def env_record(env_id: str, mode: str, env: Any) -> dict[str, Any]:
    """What a ``.pt`` payload records of the env it was written for (key :data:`ENV`):
    ``{"id", "mode", "obs_shape", "action_shape"}``; the shapes are those of ``env``'s
    spaces as the networks see them (:func:`rt.deep.envs.make_env` of ``env_id`` and
    ``mode``: the remaining-time feature included in mode ``"finite"``), as lists."""
    return {"id": str(env_id), "mode": str(mode),
            "obs_shape": [int(n) for n in env.observation_space.shape],
            "action_shape": [int(n) for n in env.action_space.shape]}


def _env_text(rec: dict[str, Any]) -> str:
    return (f"env={rec['id']!r}, mode={rec['mode']!r}, observations "
            f"{tuple(rec['obs_shape'])}, actions {tuple(rec['action_shape'])}")


def check_env_record(payload: Any, path: Path, expected: dict[str, Any], source: Path) -> None:
    """Refuse a ``.pt`` payload written for another env than ``expected`` (the
    :func:`env_record` of the run's config, read from ``source``).

    A payload without the record (written before it existed) is not checked.

    Raises
    ------
    RunFolderError
        naming the file, both records and ``source``, where id, mode or a shape differs;
        or naming the key where the record is not one.
    """
    if not isinstance(payload, dict) or ENV not in payload:
        return
    rec = payload[ENV]
    ok = (isinstance(rec, dict) and set(ENV_KEYS) <= set(rec)
          and isinstance(rec["id"], str) and isinstance(rec["mode"], str)
          and all(isinstance(rec[k], (list, tuple))
                  and all(isinstance(n, int) and not isinstance(n, bool) for n in rec[k])
                  for k in ("obs_shape", "action_shape")))
    if not ok:
        shown = repr(rec)
        shown = shown if len(shown) <= 120 else shown[:117] + "..."
        raise CheckpointError(f"{path}: {ENV!r} is {shown}, expected an object with "
                              f"{', '.join(ENV_KEYS)} (str, str, list of int, list of int)")
    got = {"id": rec["id"], "mode": rec["mode"], "obs_shape": list(rec["obs_shape"]),
           "action_shape": list(rec["action_shape"])}
    want = {k: list(v) if isinstance(v, (list, tuple)) else v
            for k, v in expected.items() if k in ENV_KEYS}
    differ = [k for k in ENV_KEYS if got[k] != want[k]]
    if differ:
        raise RunFolderError(
            f"{path} was written for {_env_text(got)}, but {source} says {_env_text(want)} "
            f"({', '.join(differ)} differ): the config was edited, or the file belongs to "
            "another run; restore the config or use the run the file came from")
