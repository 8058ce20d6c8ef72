"""Run folders: config, evaluation log, learning curve, atomic checkpoints.

Layout of a run directory::

    config.json          the TrainConfig and library versions
    evals.csv            one row per evaluation (deterministic columns only: no wall time)
    learning_curve.png   mean +- std of the evaluation return against env steps
    final.json           re-evaluation of the best and of the last policy
    checkpoint.pt        latest full training state (networks, optimizers, buffer, RNGs)
    best_actor.pt        actor weights of the best evaluation so far
    tb/                  TensorBoard events
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.metadata
import json
import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

CONFIG = "config.json"
EVALS = "evals.csv"
CURVE = "learning_curve.png"
FINAL = "final.json"
CHECKPOINT = "checkpoint.pt"
BEST = "best_actor.pt"
TB = "tb"


def versions() -> dict[str, str]:
    """Versions of the libraries a result depends on."""
    out = {"python": platform.python_version()}
    for name in ("rt", "gymnasium", "mujoco", "torch", "numpy"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def machine() -> dict[str, object]:
    """What the arithmetic depends on: CPU, AMX bf16 support and what ``auto`` resolves to."""
    from rt.deep.cpu import has_amx_bf16, resolve_precision

    return {"platform": platform.platform(), "processor": platform.machine(),
            "amx_bf16": has_amx_bf16(), "auto_precision": resolve_precision("auto")}


def write_config(run_dir: Path, cfg: Any) -> Path:
    """Write ``config.json``: the dataclass ``cfg``, :func:`versions` and :func:`machine`."""
    path = run_dir / CONFIG
    payload = {"config": dataclasses.asdict(cfg), "versions": versions(), "machine": machine()}
    _atomic_write_text(path, json.dumps(payload, indent=2, default=str) + "\n")
    return path


def read_config(run_dir: Path) -> dict:
    """The ``config`` part of ``config.json``."""
    return json.loads((run_dir / CONFIG).read_text())["config"]


def check_resumable(run_dir: Path, cfg: Any, ignore: Sequence[str] = ("resume", "run_dir")) -> None:
    """Raise ``ValueError`` if ``run_dir``'s saved config differs from ``cfg`` (bar ``ignore``).

    An option missing from the saved config (a run started before the option existed) counts
    as its default value.
    """
    saved = read_config(run_dir)
    now = json.loads(json.dumps(dataclasses.asdict(cfg), default=str))
    default = json.loads(json.dumps(dataclasses.asdict(type(cfg)()), default=str))
    diff = {k: (saved.get(k, default.get(k)), v) for k, v in now.items()
            if k not in ignore and saved.get(k, default.get(k)) != v}
    if diff:
        detail = ", ".join(f"{k}: saved {a!r} vs now {b!r}" for k, (a, b) in diff.items())
        raise ValueError(f"--resume in {run_dir}: config differs ({detail})")


def write_evals(run_dir: Path, rows: list[dict[str, float]]) -> Path:
    """(Re)write ``evals.csv`` from all evaluation rows (so a resume drops rows past the
    checkpoint)."""
    path = run_dir / EVALS
    if not rows:
        return path
    fields = list(rows[0].keys())
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for row in rows:
            w.writerow({k: _fmt(row[k]) for k in fields})
    os.replace(tmp, path)
    return path


def read_evals(run_dir: Path) -> list[dict[str, float]]:
    """Rows of ``evals.csv`` as floats."""
    with (run_dir / EVALS).open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _fmt(v: Any) -> str:
    return repr(float(v)) if isinstance(v, (float, np.floating)) else str(v)


def plot_learning_curve(run_dir: Path, rows: list[dict[str, float]], title: str) -> Path:
    """Save the evaluation return (mean +- std over episodes) against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = run_dir / CURVE
    step = np.array([r["step"] for r in rows])
    mean = np.array([r["return_mean"] for r in rows])
    std = np.array([r["return_std"] for r in rows])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(step, mean, marker="o", ms=3)
    ax.fill_between(step, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (true total reward)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def save_atomic(obj: Any, path: Path) -> Path:
    """``torch.save(obj)`` to a temporary file in the same folder, then ``os.replace``: a
    reader (or a resume after a kill) sees either the old or the new file, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
    return path


def load(path: Path) -> Any:
    """Load a file written by :func:`save_atomic` (tensors, numbers, strings, containers)."""
    if not path.exists():
        raise ValueError(f"checkpoint {path} does not exist")
    return torch.load(path, map_location="cpu", weights_only=True)


def arrays_to_tensors(d: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """numpy arrays -> tensors (so checkpoints load with ``weights_only=True``)."""
    return {k: torch.from_numpy(np.array(v)) for k, v in d.items()}


def tensors_to_arrays(d: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    return {k: v.numpy() for k, v in d.items()}


def write_json(path: Path, payload: dict) -> Path:
    _atomic_write_text(path, json.dumps(payload, indent=2, default=float) + "\n")
    return path
