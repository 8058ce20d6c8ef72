"""``rt deep compare``: learning curves and a results table of several run folders.

Groups run folders by a label (the folder name with a trailing ``-s<seed>`` removed), plots
each group's evaluation return against environment steps (one thin line per seed, the mean
bold) and prints, per run and per group, the last evaluation, the mean of the last
``--tail`` evaluations and the final re-evaluations of the best and the last policy
(``final.json``, when the run finished), and the last evaluation's mean episode length and
forward distance (``evals.csv``'s ``episode_length`` / ``forward_distance``). A number that is
not there (a run that has not finished, an ``evals.csv`` from before those columns, an env
that reports no position) is left blank.
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rt.deep import runs


@dataclass
class Config:
    runs: tuple[str, ...] = field(default=(), metadata={"help": "run folders to compare"})
    out: str = field(default="", metadata={"help": "PNG to write the curves to ('' = none)"})
    tail: int = field(default=3, metadata={"help": "evaluations averaged at the end"})
    title: str = field(default="", metadata={"help": "figure title"})


def group_label(run_dir: Path) -> str:
    """``fp32-ref-s0`` -> ``fp32-ref``: the run's name without its seed suffix."""
    return re.sub(r"-s\d+$", "", run_dir.name)


def summarize(run_dir: Path, tail: int) -> dict:
    """Per-run numbers: steps, returns (array), last, tail mean, final best / last means."""
    rows = runs.read_evals(run_dir)
    if not rows:
        raise ValueError(f"{run_dir}: evals.csv has no rows")
    ret = np.array([r["return_mean"] for r in rows])
    final_path = run_dir / runs.FINAL
    final = runs.read_final(final_path) if final_path.exists() else None
    return {
        "steps": np.array([r["step"] for r in rows]),
        "returns": ret,
        "last": float(ret[-1]),
        "tail": float(ret[-tail:].mean()),
        "best_final": final["best"]["mean"] if final else float("nan"),
        "last_final": final["last"]["mean"] if final else float("nan"),
        # the last evaluation's mean episode length and forward distance (NaN: not logged,
        # or the env reports no position): standing still scores on Hopper too
        "length": float(rows[-1].get("episode_length", float("nan"))),
        "distance": float(rows[-1].get("forward_distance", float("nan"))),
    }


def run(cfg: Config) -> int:
    if not cfg.runs:
        raise ValueError("runs is empty: pass run folders, e.g. --runs runs/a-s0 runs/b-s0")
    if cfg.tail < 1:
        raise ValueError(f"tail={cfg.tail}, expected >= 1")
    groups: dict[str, list[tuple[Path, dict]]] = defaultdict(list)
    for r in cfg.runs:
        path = Path(r)
        if not (path / runs.EVALS).exists():
            raise ValueError(f"runs: {r!r} has no {runs.EVALS}")
        groups[group_label(path)].append((path, summarize(path, cfg.tail)))
    def num(v: float, width: int, digits: int) -> str:
        return " " * width if np.isnan(v) else f"{v:>{width}.{digits}f}"

    head = f"{'run':<34} {'steps':>8} {'last eval':>10} {'tail mean':>10} {'best (final)':>13} " \
           f"{'last (final)':>13} {'length':>7} {'distance':>9}"
    print(head)
    for label, items in groups.items():
        for path, s in items:
            print(f"{path.name:<34} {int(s['steps'][-1]):>8} {num(s['last'], 10, 1)} "
                  f"{num(s['tail'], 10, 1)} {num(s['best_final'], 13, 1)} "
                  f"{num(s['last_final'], 13, 1)} {num(s['length'], 7, 1)} "
                  f"{num(s['distance'], 9, 2)}".rstrip())
        mean = {k: float(np.mean([s[k] for _, s in items]))
                for k in ("last", "tail", "best_final", "last_final", "length", "distance")}
        print(f"{'mean of ' + label:<34} {'':>8} {num(mean['last'], 10, 1)} "
              f"{num(mean['tail'], 10, 1)} {num(mean['best_final'], 13, 1)} "
              f"{num(mean['last_final'], 13, 1)} {num(mean['length'], 7, 1)} "
              f"{num(mean['distance'], 9, 2)}".rstrip())
    if cfg.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.5))
        for k, (label, items) in enumerate(groups.items()):
            color = f"C{k}"
            for _, s in items:
                ax.plot(s["steps"], s["returns"], color=color, alpha=0.35, lw=1)
            n = min(len(s["steps"]) for _, s in items)
            mean = np.mean([s["returns"][:n] for _, s in items], axis=0)
            ax.plot(items[0][1]["steps"][:n], mean, color=color, lw=2.2,
                    label=f"{label} (mean of {len(items)})")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation return (true total reward)")
        ax.set_title(cfg.title or "learning curves")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(cfg.out, dpi=110)
        plt.close(fig)
        print(f"wrote {cfg.out}")
    return 0
