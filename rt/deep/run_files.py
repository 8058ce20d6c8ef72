"""The files of a run folder besides its ``.pt`` files (those: :mod:`rt.deep.checkpoints`;
the layout: :mod:`rt.deep.runs`), written atomically (:mod:`rt.deep.atomic`) and read
strictly, a damaged file raising :class:`rt.deep.runs.RunFolderError` naming it:

* ``config.json``: the config, library versions and machine (:func:`write_config`,
  :func:`record_resume`, :func:`read_config`, :func:`check_resumable`, ...);
* ``evals.csv``: one row per evaluation (:func:`write_evals`, :func:`read_evals`) and
  ``learning_curve.png`` drawn from it (:func:`plot_learning_curve`);
* ``final.json`` and other JSON files (:func:`write_json`, :func:`read_json`, and
  :func:`read_final`, strict about its numbers).
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.metadata
import io
import json
import math
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rt.deep import atomic
from rt.deep.runs import CONFIG, CURVE, EVALS, RunFolderError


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
    atomic.write_text_atomic(path, json.dumps(payload, indent=2, default=str) + "\n")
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
    atomic.write_text_atomic(path, json.dumps(payload, indent=2, default=str) + "\n")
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
    fields = list(dict.fromkeys(k for row in rows for k in row))  # every row's, in order
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\r\n")
    w.writeheader()
    for row in rows:  # a row from before a column existed (a resumed run) leaves it blank
        w.writerow({k: "" if k not in row else _fmt_count(row[k]) if k in EVALS_COUNTS
                    else _fmt(row[k]) for k in fields})
    atomic.write_text_atomic(path, buf.getvalue())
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
    atomic.write_bytes_atomic(path, buf.getvalue())
    return path


def write_json(path: Path, payload: dict) -> Path:
    """Write ``payload`` as JSON atomically (NaN written as ``NaN``)."""
    return atomic.write_text_atomic(path, json.dumps(payload, indent=2, default=float) + "\n")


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
