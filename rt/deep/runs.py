"""Run folders: the layout (the one place its file names are spelled), run-folder names and
the lock of a run being written.

Layout of a run directory::

    config.json          the TrainConfig (nested, see rt.deep.train), library versions, machine
    evals.csv            one row per evaluation (deterministic columns only: no wall time):
                         returns, episode length, forward distance and speed (blank where
                         the env reports no position), critic loss and mean Q1; with r~:
                         held-out ranking accuracy beside a constant r~'s and on equal-length
                         pairs (and both on the run's own tweak_pairing), r~ mean / std /
                         min / max on the TD3 batch, its correlation with r, the tweaker
                         loss (rt.deep.train.HELDOUT/REWARD_COLUMNS), and the correlation
                         of r~(s_t) with the forward velocity of the evaluation episodes'
                         steps (r_tilde_velocity_correlation; blank where the env reports
                         none; rows from before the column, in a resumed run, blank too)
    learning_curve.png   mean +- std of the evaluation return against env steps
    final.json           re-evaluation of the best and of the last policy (the run finished)
    checkpoint.pt        latest full training state (networks, optimizers, buffer, RNGs)
    checkpoint.prev.pt   the checkpoint before it (the way back if checkpoint.pt is damaged)
    best_actor.pt        actor weights of the best evaluation so far, with the r~ of then
    last_actor.pt        the same for the last policy, written when the run finishes (a
                         finished run needs no checkpoint.pt to be loaded or reused)
    tb/                  TensorBoard events
    .lock                held (flock) by the process training in the folder

The ``.pt`` files are written and read by :mod:`rt.deep.checkpoints`, ``config.json``,
``evals.csv``, ``learning_curve.png`` and ``final.json`` by :mod:`rt.deep.run_files`, all of
them through :mod:`rt.deep.atomic`; this module spells the names and guards the folder.

Safety rules (tested in ``tests/test_run_folder_safety.py``):

* a fresh run refuses a folder that holds a run's files unless ``overwrite`` is given
  (:func:`prepare_fresh`); a run holds :class:`RunLock` for as long as it writes;
* every file is written to a per-process temporary file and renamed over the old one
  (:mod:`rt.deep.atomic`: :func:`~rt.deep.atomic.write_bytes_atomic`,
  :func:`~rt.deep.atomic.write_text_atomic`, and :func:`rt.deep.checkpoints.save_atomic`):
  a kill leaves the old or the new file;
* ``.pt`` files are plain ``torch.save`` files of a dict (``torch.load(path,
  weights_only=True)`` opens them) that holds, under :data:`rt.deep.checkpoints.DIGEST`, the
  sha256 of the rest of its content (:func:`rt.deep.checkpoints.content_digest`), checked by
  :func:`rt.deep.checkpoints.load`: a damaged file raises
  :class:`~rt.deep.checkpoints.CheckpointError` naming the file and the way out, never loads
  silently (files of the first format, :data:`rt.deep.checkpoints.MAGIC` header, still load;
  docs/reliability.md "File format");
* ``.pt`` payloads record the env they were written for (:data:`rt.deep.checkpoints.ENV`,
  :func:`rt.deep.checkpoints.env_record`: id, mode, observation and action shapes), checked
  by :func:`rt.deep.checkpoints.check_env_record` against the run's config when loaded
  (files written before the record are not checked);
* ``final.json`` is read strictly (:func:`rt.deep.run_files.read_final`): numbers are numbers
  (not booleans, not integers too large for a float), a NaN mean only where no episode was
  re-evaluated.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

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


class RunFolderError(ValueError):
    """A run folder cannot be used as asked (holds another run, is locked, is damaged)."""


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
