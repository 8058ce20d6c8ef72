"""The Swimmer pilot's table (docs/results.md, "Swimmer"): per run of
studies/results/swimmer-pilot (read by :func:`rt.deep.records.collect`), the evaluation
return at fixed budgets, the first step at which it reaches 250 and 300, the final
re-evaluation of the last policy (the headline) and of the best checkpoint, the best
evaluation (both optimistic: the max over evaluations), and the training speed (from
TensorBoard, where the run folder has it).

    python studies/swimmer_pilot.py studies/results/swimmer-pilot
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from rt.deep import records, run_files, runs

#: environment steps at which the table reads the evaluation return
BUDGETS = (100_000, 200_000, 300_000, 500_000, 700_000, 1_000_000)


def first_step(rows: list[dict[str, float]], level: float) -> float:
    """The first evaluation step with ``return_mean >= level`` (NaN if none)."""
    return next((r["step"] for r in rows if r["return_mean"] >= level), math.nan)


def return_at(rows: list[dict[str, float]], step: int) -> float:
    """The evaluation return at ``step`` (NaN if the run has not reached it)."""
    return next((r["return_mean"] for r in rows if int(r["step"]) == step), math.nan)


def steps_per_second(run_dir: Path) -> float:
    """Median of the run's ``charts/steps_per_second`` (NaN without TensorBoard events)."""
    tb = run_dir / runs.TB
    if not tb.is_dir():
        return math.nan
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tb), size_guidance={"scalars": 0})
    acc.Reload()
    if "charts/steps_per_second" not in acc.Tags().get("scalars", []):
        return math.nan
    values = sorted(e.value for e in acc.Scalars("charts/steps_per_second"))
    return values[len(values) // 2]


def _f(v: float, digits: int = 0) -> str:
    return "-" if math.isnan(v) else f"{v:.{digits}f}"


def table(folder: Path) -> str:
    """The markdown table of the pilot runs in ``folder``."""
    head = ["run", "gamma", "hidden", "steps", *(f"{b // 1000}k" for b in BUDGETS),
            "first >= 250", "first >= 300", "final last", "final best (optimistic)",
            "best eval (optimistic)", "steps/s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    found = [r for r in records.collect([folder]) if r.config is not None]
    for run in sorted(found, key=lambda r: r.path.name):
        cfg, rows = run.config, list(run.evals)
        best = max((r["return_mean"] for r in rows), default=math.nan)
        cells = [run.path.name, f"{cfg.gamma:g}", "x".join(map(str, cfg.td3.hidden)),
                 f"{int(rows[-1]['step']) if rows else 0}",
                 *(_f(return_at(rows, b)) for b in BUDGETS),
                 _f(first_step(rows, 250)), _f(first_step(rows, 300)), _f(run.last),
                 _f(run.best), _f(best), _f(steps_per_second(run.path))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the pilot's study folder")
    args = parser.parse_args(argv)
    print(f"CPU: {run_files.cpu_model()}")
    print(table(args.folder))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
