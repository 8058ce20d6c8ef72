"""What r~ learned: the diagnostics of ``evals.csv`` at the last evaluation, per method.

For every finished tweaking run of the given env and gamma: r~ on the last TD3 batch (mean,
std, its correlation with the true r there) and the held-out ranking accuracy of r~ beside
the accuracy of the best constant r~ on the same pairs and r~'s accuracy on equal-length
pairs only (where a constant cannot help). Median [min, max] over seeds. Regenerate the
table of ``docs/results.md`` with::

    python studies/r_tilde_diagnostics.py runs/studies/testbed --env rt/ContinuousPuddle-v0
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rt.config import flatten
from rt.deep import runs
from rt.deep.presets import method_of
from rt.deep.train import TrainConfig

COLUMNS = (("r_tilde_mean", "mean r~ on the batch"), ("r_mean", "mean r on the batch"),
           ("r_tilde_r_correlation", "corr(r~, r) on the batch"),
           ("rank_accuracy", "held-out accuracy"),
           ("rank_accuracy_constant", "same pairs, best constant r~"),
           ("rank_accuracy_equal_length", "equal-length pairs only"),
           ("equal_length_fraction", "fraction of equal-length pairs"),
           ("x_correlation", "corr(r~(s), x) over the box, t = 10"))


def x_correlation(run_dir: Path, t: int = 10, n: int = 33) -> float:
    """Correlation of the run's last r~ with the x coordinate (progress towards the goal, the
    right wall) over an n x n grid of the testbed's box at time step ``t``: a reward that pays
    progress (shaping) correlates positively; a survival bonus or a constant cost does not
    depend on x at all."""
    from rt.deep.load import load_run

    fn = load_run(run_dir, "last").reward
    u = (np.arange(n) + 0.5) / n  # positions / size, in (0, 1)
    xx, yy = np.meshgrid(u, u, indexing="ij")
    obs = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float32)
    r = np.asarray(fn(obs, np.full(len(obs), t)), float)
    return float(np.corrcoef(r, obs[:, 0])[0, 1]) if r.std() > 0 else float("nan")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", help="folders holding run folders")
    p.add_argument("--env", default="rt/ContinuousPuddle-v0")
    p.add_argument("--gamma", type=float, default=0.5)
    args = p.parse_args(argv)
    last: dict[str, list[dict[str, float]]] = {}
    for folder in args.folders:
        for run_dir in sorted(Path(folder).iterdir()):
            if not (run_dir / runs.FINAL).exists():
                continue
            cfg = TrainConfig.from_saved(runs.read_config(run_dir))
            if not cfg.tweak or cfg.env != args.env or cfg.gamma != args.gamma:
                continue
            row = dict(runs.read_evals(run_dir)[-1])
            row["x_correlation"] = x_correlation(run_dir)
            last.setdefault(method_of(flatten(cfg)), []).append(row)
    print(f"{args.env}, gamma = {args.gamma}, last evaluation: median [min, max] over seeds")
    print("| " + " | ".join(["diagnostic", *(f"{m} (n={len(v)})" for m, v in last.items())])
          + " |")
    print("|---" * (1 + len(last)) + "|")
    for key, label in COLUMNS:
        cells = []
        for rows in last.values():
            x = np.array([r[key] for r in rows], float)
            x = x[np.isfinite(x)]
            cells.append(f"{np.median(x):.3g} [{x.min():.3g}, {x.max():.3g}]" if x.size
                         else "-")
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
