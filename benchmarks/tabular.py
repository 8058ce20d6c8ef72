"""Benchmark: finite-horizon backward induction, ``rt.tabular.solve.backward_induction`` against
pymdptoolbox's ``FiniteHorizon`` and a plain-loop reference, on the same random MDPs.

MDPs: ``S`` states, ``A`` actions, horizon ``T``; a banded sparse kernel (each ``(s, a)`` moves
to ``K = 5`` random states within ``+-BAND`` of ``s``, wrapping around, with random
probabilities), a random state-action reward in [0, 1) and ``R_T = 0``; ``gamma = 0.99``
(pymdptoolbox refuses ``gamma = 0`` and prints a convergence warning at ``gamma = 1``).
Storage: sparse everywhere (rt: one CSR (S * A, S); pymdptoolbox: A CSR (S, S)); dense as
well where it fits in memory (S <= 1000: rt (S, A, S), pymdptoolbox (A, S, S)).

Every implementation runs in this one process, one BLAS thread (set before numpy is
imported), best of ``--repeat`` runs; the values ``V[0]`` of all implementations are compared
(max abs difference printed).  Timings are of the solve only; building/validating the
inputs is timed separately (``rt create``: :meth:`MDP.create`, ``mdptoolbox init``: its
constructor, which validates P and R).

Usage::

    python benchmarks/tabular.py            # full table (S = 1e2 .. 1e5) and scaling in A, T
    python benchmarks/tabular.py --quick    # S = 1e2, 1e3 only, one repeat (seconds)
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from rt.tabular.mdp import MDP  # noqa: E402
from rt.tabular.solve import backward_induction  # noqa: E402

try:
    import mdptoolbox.mdp as mdptoolbox_mdp
except ImportError:  # pragma: no cover - optional (pip install -e ".[bench]")
    mdptoolbox_mdp = None

try:
    from rlberry_scool.agents.dynprog.utils import backward_induction as rlberry_bi
except ImportError:
    try:
        from rlberry.agents.dynprog.utils import backward_induction as rlberry_bi
    except ImportError:
        rlberry_bi = None

K = 5  #: next states per (s, a)
BAND = 10  #: half-width of the band of next states
GAMMA = 0.99
DENSE_MAX_S = 1000  #: largest S stored densely (rt + mdptoolbox: 2 * 8 A S^2 bytes)
LOOP_MAX_S = 1000  #: largest S for the pure-Python loop reference


def random_banded(S: int, A: int, seed: int = 0) -> tuple[sp.csr_array, np.ndarray]:
    """P as CSR (S * A, S) (row ``s * A + a``) and r (S, A)."""
    rng = np.random.default_rng(seed)
    rows = S * A
    s = np.repeat(np.arange(S), A)
    offsets = rng.integers(-BAND, BAND + 1, size=(rows, K))
    cols = (s[:, None] + offsets) % S
    w = rng.random((rows, K)) + 0.05
    w /= w.sum(axis=1, keepdims=True)
    P = sp.csr_array((w.ravel(), cols.ravel(), np.arange(0, rows * K + 1, K)), shape=(rows, S))
    P.sum_duplicates()
    return P, rng.random((S, A))


def loop_backward_induction(P: sp.csr_array, r: np.ndarray, T: int, gamma: float) -> np.ndarray:
    """Reference: plain loops over t, s, a and the stored next states; returns V (T + 1, S)."""
    S, A = r.shape
    indptr, indices, data = P.indptr.tolist(), P.indices.tolist(), P.data.tolist()
    rl = r.tolist()
    V = [[0.0] * S for _ in range(T + 1)]
    for t in range(T - 1, -1, -1):
        nxt, cur = V[t + 1], V[t]
        for s in range(S):
            best = -float("inf")
            for a in range(A):
                row = s * A + a
                q = 0.0
                for k in range(indptr[row], indptr[row + 1]):
                    q += data[k] * nxt[indices[k]]
                q = rl[s][a] + gamma * q
                if q > best:
                    best = q
            cur[s] = best
    return np.array(V)


def best_time(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    """(best wall time in seconds, result of the last call)."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def toolbox(P_actions, r: np.ndarray, T: int, gamma: float, validate: bool = True):
    """pymdptoolbox FiniteHorizon, constructed but not run.

    ``validate=False`` skips ``mdptoolbox.util.check``: for a sparse P its stochasticity test
    computes ``matrix.sum(axis=1) - ones(S)``, an (S, 1) matrix minus an (S,) vector, which
    broadcasts to a dense (S, S) array (74.5 GiB at S = 1e5).
    """
    with contextlib.ExitStack() as stack:
        stack.enter_context(contextlib.redirect_stdout(io.StringIO()))
        stack.enter_context(warnings.catch_warnings())
        warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)  # from its validation
        if not validate:
            stack.enter_context(_no_toolbox_check())
        return mdptoolbox_mdp.FiniteHorizon(P_actions, r, gamma, T)


@contextlib.contextmanager
def _no_toolbox_check():
    util = mdptoolbox_mdp._util
    saved = util.check
    util.check = lambda P, R: None
    try:
        yield
    finally:
        util.check = saved


def bench_one(S: int, A: int, T: int, repeat: int, dense: bool, loop: bool,
              toolbox_check_max_s: int) -> dict:
    """Time every implementation on one random MDP; returns a row of the table.

    The solvers are run interleaved (rt, toolbox, rt, toolbox, ...) and the best of
    ``repeat`` runs is kept, so that load from other processes hits all of them alike.
    """
    P, r = random_banded(S, A)
    row: dict = {"S": S, "A": A, "T": T, "nnz": P.nnz}
    row["rt create"], mdp = best_time(
        lambda: MDP.create(P, r, T, n_actions=A, reward_kind="state_action"), 1
    )
    solvers: dict[str, Callable[[], np.ndarray]] = {
        "rt sparse": lambda: backward_induction(mdp, GAMMA).V[0],
    }
    if mdptoolbox_mdp is not None:
        P_actions = tuple(sp.csr_matrix(P[a::A]) for a in range(A))
        validate = S <= toolbox_check_max_s
        row["mdptoolbox init"], fh = best_time(
            lambda: toolbox(P_actions, r, T, GAMMA, validate), 1
        )
        if not validate:
            row["note"] = "toolbox init without its check"
        solvers["mdptoolbox sparse"] = partial(_run_toolbox, fh)
    if dense:
        Pd = P.toarray().reshape(S, A, S)
        mdp_d = MDP.create(Pd, r, T, reward_kind="state_action")
        solvers["rt dense"] = lambda: backward_induction(mdp_d, GAMMA).V[0]
        if mdptoolbox_mdp is not None:
            fh_d = toolbox(np.ascontiguousarray(Pd.transpose(1, 0, 2)), r, T, GAMMA)
            solvers["mdptoolbox dense"] = partial(_run_toolbox, fh_d)
        if rlberry_bi is not None:  # pragma: no cover - not installed here
            # rlberry's documented signature: backward_induction(R (S, A), P (S, A, S),
            # horizon, gamma) -> (Q (H, S, A), V (H, S)); numba-jitted: the first call
            # compiles (the best of several runs excludes it when repeat > 1).
            solvers["rlberry dense"] = lambda: rlberry_bi(r, Pd, T, GAMMA)[1][0]
    times = {name: float("inf") for name in solvers}
    values: dict[str, np.ndarray] = {}
    for _ in range(repeat):
        for name, fn in solvers.items():
            t, values[name] = best_time(fn, 1)
            times[name] = min(times[name], t)
    if loop:
        times["loop"], V_loop = best_time(lambda: loop_backward_induction(P, r, T, GAMMA), 1)
        values["loop"] = V_loop[0]
    row.update(times)
    V_ref = values["rt sparse"]
    row["max |dV|"] = max((np.abs(v - V_ref).max() for k, v in values.items() if k != "rt sparse"),
                          default=float("nan"))
    return row


def _run_toolbox(fh) -> np.ndarray:
    fh.run()
    return fh.V[:, 0].copy()


COLUMNS = [
    "rt sparse",
    "mdptoolbox sparse",
    "rt dense",
    "mdptoolbox dense",
    "loop",
    "rlberry dense",
    "rt create",
    "mdptoolbox init",
]


def print_table(rows: list[dict]) -> None:
    """Markdown table: times in ms and ratios to ``rt sparse``."""
    cols = [c for c in COLUMNS if any(c in r for r in rows)]
    head = ["S", "A", "T", "nnz", *[f"{c} (ms)" for c in cols], "toolbox/rt (sparse)",
            "loop/rt", "max abs dV"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        cells = [str(r["S"]), str(r["A"]), str(r["T"]), str(r["nnz"])]
        cells += [f"{1e3 * r[c]:.2f}" if c in r else "-" for c in cols]
        ratio = r.get("mdptoolbox sparse", np.nan) / r["rt sparse"]
        lratio = r.get("loop", np.nan) / r["rt sparse"]
        cells += [f"{ratio:.2f}", "-" if np.isnan(lratio) else f"{lratio:.0f}",
                  f"{r['max |dV|']:.1e}"]
        if "note" in r:
            cells[-1] += f" ({r['note']})"
        print("| " + " | ".join(cells) + " |")


def slope(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of log(y) against log(x): time ~ x^slope."""
    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="S = 1e2, 1e3 only, one repeat")
    p.add_argument("--repeat", type=int, default=5, help="best of this many runs")
    p.add_argument("--toolbox-check-max-s", type=int, default=1000,
                   help="largest S for which pymdptoolbox's own validation runs (see toolbox())")
    args = p.parse_args(argv)
    repeat = 1 if args.quick else args.repeat
    sizes = [100, 1000] if args.quick else [100, 1000, 10_000, 100_000]
    A, T = 4, 100
    print(f"# backward induction, gamma = {GAMMA}, K = {K} next states per (s, a), band {BAND}")
    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}"
          f", {platform.processor() or platform.machine()}, one BLAS thread, best of {repeat}"
          f", load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    if mdptoolbox_mdp is None:
        print("pymdptoolbox: not installed (pip install -e '.[bench]')")
    if rlberry_bi is None:
        print("rlberry / rlberry-scool: not installed; its backward_induction is not timed")
    if mdptoolbox_mdp is not None:
        try:
            toolbox(np.eye(2)[None], np.zeros((2, 1)), 1, 0.0)
        except AssertionError as e:
            print(f"pymdptoolbox refuses gamma = 0: AssertionError: {e}")
    print("\n## time against S (A = 4, T = 100)\n")
    check = args.toolbox_check_max_s
    rows = [bench_one(S, A, T, repeat, S <= DENSE_MAX_S,
                      S <= (100 if args.quick else LOOP_MAX_S), check) for S in sizes]
    print_table(rows)
    big = [r for r in rows if r["S"] >= 1000]
    if len(big) >= 2:
        for c in ("rt sparse", "mdptoolbox sparse"):
            if c in big[0]:
                print(f"\n{c}: time ~ S^{slope([r['S'] for r in big], [r[c] for r in big]):.2f}"
                      f" for S = {big[0]['S']} .. {big[-1]['S']}")
    if args.quick:
        return 0
    S = 10_000
    print(f"\n## time against A (S = {S}, T = {T})\n")
    rows_a = [bench_one(S, a, T, repeat, False, False, check) for a in (2, 4, 8, 16)]
    print_table(rows_a)
    print("\n## time against T (S = 10000, A = 4)\n")
    rows_t = [bench_one(S, A, t, repeat, False, False, check) for t in (25, 50, 100, 200)]
    print_table(rows_t)
    for c in ("rt sparse", "mdptoolbox sparse"):
        if c in rows_a[0]:
            sa = slope([r["A"] for r in rows_a], [r[c] for r in rows_a])
            st = slope([r["T"] for r in rows_t], [r[c] for r in rows_t])
            print(f"\n{c}: time ~ A^{sa:.2f}, ~ T^{st:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
