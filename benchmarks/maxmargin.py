"""Max-margin solve time against the number of ranked pairs and against S, per cvxpy solver.

Pairs are same-start pairs of uniformly random puddle-world trajectories (time-dependent r~,
u-parametrization, d = (T + 1) S); the S sweep uses square puddle grids of growing width.
Prints one table row per (sweep, solver, size) and the log-log slope of time vs size.

    .venv/bin/python benchmarks/maxmargin.py --max-pairs 30000
"""

from __future__ import annotations

import argparse
import time

import cvxpy as cp
import numpy as np

from rt.tabular.maxmargin import MaxMarginError, build_design, solve_logistic, solve_max_margin
from rt.tabular.trajectories import make_pairs, sample_trajectories
from rt.tabular.worlds import paper_puddle_grid, puddle_world

# (name, norm, cvxpy solver); the logistic L-BFGS runs for comparison
FORMS = [("LP/HiGHS", "linf", "HIGHS"), ("LP/Clarabel", "linf", "CLARABEL"),
         ("LP/SCS", "linf", "SCS"), ("LP/OSQP", "linf", "OSQP"),
         ("SOCP/Clarabel", "l2", "CLARABEL"), ("SOCP/SCS", "l2", "SCS"),
         ("QP/OSQP", "l2_qp", "OSQP")]


def design(mdp, n_pairs: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    pi = np.full((mdp.T, mdp.S, mdp.A), 1.0 / mdp.A)
    K = 50
    while True:
        traj = sample_trajectories(mdp, pi, K, rng)
        pairs = make_pairs(traj, max_pairs=n_pairs, rng=rng)
        if len(pairs) >= n_pairs or K > 20000:
            return build_design(traj, pairs, 0.5).D
        K *= 2


def time_one(D, norm, solver, budget_s: float):
    t0 = time.perf_counter()
    try:
        _, info = solve_max_margin(D, norm=norm, solver=solver, allow_inaccurate=True,
                                   solver_options={"time_limit": budget_s} if solver == "HIGHS"
                                   else None)
        status = info["status"]
    except MaxMarginError as exc:
        status = "error: " + str(exc).split("status")[-1][:30].strip()
    return time.perf_counter() - t0, status


def slope(x, y):
    ok = np.isfinite(y) & (np.asarray(y) > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(np.asarray(x)[ok]), np.log(np.asarray(y)[ok]), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-pairs", type=int, default=30_000)
    ap.add_argument("--per-solve-budget", type=float, default=60.0,
                    help="skip larger sizes for a solver once one solve exceeds this (s)")
    args = ap.parse_args()
    installed = set(cp.installed_solvers())
    sizes = [n for n in (100, 300, 1000, 3000, 10_000, 30_000, 100_000) if n <= args.max_pairs]
    mdp = puddle_world()
    print(f"cvxpy {cp.__version__}; solvers {sorted(installed)}")
    print(f"## time vs pairs: puddle world 8x8, T=18, d={(mdp.T + 1) * mdp.S}")
    print("| solver | " + " | ".join(f"{n}" for n in sizes) + " | slope |")
    print("|---|" + "---|" * (len(sizes) + 1))
    Ds = {n: design(mdp, n) for n in sizes}
    for name, norm, solver in FORMS:
        if solver not in installed:
            continue
        times, cells = [], []
        for n in sizes:
            if times and times[-1] > args.per_solve_budget:
                times.append(np.nan)
                cells.append("skip")
                continue
            t, status = time_one(Ds[n], norm, solver, args.per_solve_budget)
            times.append(t)
            cells.append(f"{t:.3g}" + ("" if status == "optimal" else f" ({status})"))
        print(f"| {name} | " + " | ".join(cells) + f" | {slope(sizes[:len(times)], times):.2f} |",
              flush=True)
    times = []
    for n in sizes:
        t0 = time.perf_counter()
        solve_logistic(Ds[n], maxiter=300)
        times.append(time.perf_counter() - t0)
    print("| logistic/L-BFGS (300 it) | " + " | ".join(f"{t:.3g}" for t in times)
          + f" | {slope(sizes, times):.2f} |")

    widths = (6, 8, 12, 16)
    n = min(3000, args.max_pairs)
    print(f"\n## time vs S: square puddle grids, T=18, {n} pairs")
    print("| solver | " + " | ".join(f"S={w * w}" for w in widths) + " | slope |")
    print("|---|" + "---|" * (len(widths) + 1))
    Ds = {w: design(puddle_world(paper_puddle_grid(w, w)), n) for w in widths}
    Ss = [w * w for w in widths]
    for name, norm, solver in FORMS:
        if solver not in installed:
            continue
        res = [time_one(Ds[w], norm, solver, args.per_solve_budget) for w in widths]
        cells = [f"{t:.3g}" + ("" if s == "optimal" else f" ({s})") for t, s in res]
        print(f"| {name} | " + " | ".join(cells) + f" | {slope(Ss, [t for t, _ in res]):.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
