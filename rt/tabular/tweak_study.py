"""The tabular study of Algorithm 1 (``rt tabular tweak-study``): for which gamma does a learned
r~ make the gamma-agent total-optimal, how large is r~, and how does it compare with Theorem 1's
kappa-PI r~ (paper, Sec. 4 "Learning the Surrogate Objective", Algorithm 1, Theorems 1-2).

Grid (:data:`STUDY_WORLDS`, gammas, :data:`~rt.tabular.tweak.PARAMS` x
:data:`~rt.tabular.tweak.LOSSES`, seeds): one :func:`~rt.tabular.tweak.reward_tweaking` run per
cell, without the early stop at the known optimum (the learner stops by its own patience rule).
Each run is summarized by :func:`run_record` into a flat dict and cached as one JSON file under
the output folder (:func:`run_grid` skips cells already there: the study is resumable, and the
same seed gives the same record).

Per run (:func:`run_record`): whether the final gamma-agent with the learned r~ earns ``v_1^*``
(exact backward induction of the true MDP, :func:`rt.tabular.solve.policy_value`), the episodes
used until it first did (``episodes_to_optimum``) and in all, ``max |r~| / max |r|`` over the
visited entries, the last fit's status and margins, and ``kappa_corr``: the Pearson correlation
between the learned r~ and Theorem 1's kappa-PI r~ (:func:`kappa_reference`) over the visited
``(t, s)``: 1 means "the same reward up to a positive affine map on the data", lower values say
that Algorithm 1 found a different r~.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from rt.tabular.existence import stationary_reward_exists
from rt.tabular.maxmargin import MaxMarginError
from rt.tabular.mdp import MDP
from rt.tabular.solve import backward_induction
from rt.tabular.surrogate import kappa_pi_reward
from rt.tabular.tweak import (
    LOSSES,
    PARAMS,
    PLAN_LOSSES,
    TweakConfig,
    TweakResult,
    reward_tweaking,
)
from rt.tabular.worlds import large_puddle_world, make_world

#: The study's worlds: name -> (registry name, parameters).  The chain is the one where the
#: plain gamma-agent fails (positive steps, goal bonus 3: total-optimal 19, rushing 14).
STUDY_WORLDS: dict[str, tuple[str, dict]] = {
    "puddle": ("puddle", {}),
    "chain": ("chain", {"N": 12, "T": 16, "step_reward": 1.0, "goal_reward": 3.0}),
}
#: Worlds of the study that are not in the registry: name -> factory (issue 30: the larger
#: puddle, 16 x 16 with T = 40, for how episodes to v* grow with S and T).
EXTRA_WORLDS: dict[str, Callable[[], MDP]] = {"puddle16": large_puddle_world}
#: The form of :mod:`rt.tabular.existence`'s LP that asks whether an r~ of each
#: parametrization exists (theorem2's r~ is a time r~).
EXISTENCE_FORM = {"stationary": "state", "time": "time", "theorem2": "time"}
#: The study's discounts: 0, 0.1, ..., 0.9.
STUDY_GAMMAS: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(10))


def study_world(name: str) -> MDP:
    """The MDP of :data:`STUDY_WORLDS` ``name`` (ValueError naming it when unknown)."""
    if name in EXTRA_WORLDS:
        return EXTRA_WORLDS[name]()
    if name not in STUDY_WORLDS:
        raise ValueError(f"world = {name!r}, expected one of "
                         f"{tuple(STUDY_WORLDS) + tuple(EXTRA_WORLDS)}")
    reg, params = STUDY_WORLDS[name]
    return make_world(reg, **params)


def kappa_reference(mdp: MDP, gamma: float) -> np.ndarray:
    """(T + 1, S) Theorem 1's kappa-PI r~ at ``gamma``, row T terminal.

    The state form ``r(s) + (1 - gamma) sum_s' P(s' | s, pi*) v*_{t+1}(s')`` when the reward
    does not depend on the action; otherwise the state-action form evaluated at the
    total-optimal action ``pi*(t, s)`` (backward induction's greedy tie rule).
    """
    try:
        r, r_T = kappa_pi_reward(mdp, gamma, form="state")
        return np.vstack([r, r_T[None]])
    except ValueError:
        r, r_T = kappa_pi_reward(mdp, gamma, form="state_action")
        pi = backward_induction(mdp, 1.0).policy
        return np.vstack([np.take_along_axis(r, pi[:, :, None], axis=2)[:, :, 0], r_T[None]])


def kappa_correlation(res: TweakResult, mdp: MDP) -> float:
    """Pearson correlation of the learned r~ (T + 1, S) with :func:`kappa_reference` over the
    ``(t, s)`` the buffer visited; NaN when nothing was learned or either side is constant."""
    if res.r_tilde is None:
        return float("nan")
    vis = res.buffer.visited()
    a = res.r_tilde[vis]
    b = kappa_reference(mdp, res.gamma)[vis]
    if a.size < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


@functools.lru_cache(maxsize=256)
def existence(world: str, param: str, gamma: float) -> tuple[bool, float]:
    """``(exists, m*)``: does an r~ of ``param``'s form make ``pi*`` gamma-optimal on
    ``world`` (:func:`rt.tabular.existence.stationary_reward_exists`, exact LP, ``|r~| <= 1``,
    margin on pi*'s reachable set; checked by backward induction)?  ``(False, 0)`` at
    gamma = 0 for theorem2 (undefined)."""
    if gamma >= 1.0:
        return True, float("inf")
    res = stationary_reward_exists(study_world(world), gamma, form=EXISTENCE_FORM[param])
    return bool(res.exists), float(res.margin)


def run_record(world: str, param: str, loss: str, gamma: float, seed: int,
               base: TweakConfig) -> dict:
    """One study cell: run Algorithm 1 and summarize it as a flat JSON-able dict.

    ``theorem2`` at gamma = 0 (r~ = u / gamma^t) and with a plan loss is undefined: recorded
    with ``status = "undefined"`` and no run.  ``exists`` / ``exists_margin``: the existence
    LP's answer for the parametrization (:func:`existence`); ``optimum_in_data``: the buffer's
    best return is ``v_1^*`` at the end (why a seed failed: exploration or the fit).  A solver
    failure (:class:`~rt.tabular.maxmargin.MaxMarginError`) is recorded as ``status =
    "solver_error"`` with its message, ``reached = False``.
    """
    mdp = study_world(world)
    rec: dict = dict(world=world, param=param, loss=loss, gamma=float(gamma), seed=int(seed),
                     pairs=base.pairs, pairing=base.pairing, bound=base.bound)
    if param == "theorem2" and (gamma == 0 or loss in PLAN_LOSSES):
        rec.update(status="undefined", reached=False)
        return rec
    cfg = dataclasses.replace(base, param=param, loss=loss, seed=seed)
    rec["exists"], rec["exists_margin"] = existence(world, param, float(gamma))
    t0 = time.perf_counter()
    try:
        res = reward_tweaking(mdp, gamma, cfg)
    except MaxMarginError as exc:  # a solver failure is a recorded outcome, never a success
        rec.update(status="solver_error", reached=False, error=str(exc),
                   seconds=time.perf_counter() - t0)
        return rec
    last = res.log[-1]
    rec.update(
        status=res.status,
        reached=res.reached_optimum,
        plain_total=res.plain_total,
        final_total=res.final_total,
        optimal_total=res.optimal_total,
        episodes_to_optimum=res.trajectories_to_reach(res.optimal_total),
        episodes=last.n_trajectories,
        iterations=len(res.log),
        best_return=last.best_return,
        optimum_in_data=bool(last.best_return >= res.optimal_total - 1e-9),
        r_scale=res.r_scale,
        fit_status=last.fit_status,
        margin=last.margin,
        direction_margin=last.direction_margin,
        accuracy=last.accuracy,
        kappa_corr=kappa_correlation(res, mdp),
        seconds=time.perf_counter() - t0,
    )
    return rec


def cached_record(path: Path, make: Callable[[], dict]) -> dict:
    """The record cached at ``path``, else ``make()`` written there atomically (a temporary
    file per process, then renamed: one writer per cell)."""
    if path.exists():
        return json.loads(path.read_text())
    rec = make()
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(rec, sort_keys=True))
    tmp.replace(path)
    return rec


def cell_path(out: Path, world: str, param: str, loss: str, gamma: float, seed: int) -> Path:
    """The cache file of one cell."""
    return out / "runs" / f"{world}_{param}_{loss}_g{gamma:.2f}_s{seed}.json"


def run_grid(
    out: str | Path,
    worlds: Sequence[str],
    gammas: Sequence[float],
    params: Sequence[str],
    losses: Sequence[str],
    seeds: Iterable[int],
    base: TweakConfig,
    *,
    progress: bool = True,
) -> list[dict]:
    """Every cell of the grid, from the cache under ``out`` when there, else run and cached.

    A cached record is reused only if it was made with the same base settings
    (``base`` is stored next to the records in ``out/config.json``; a mismatch raises
    ``ValueError`` naming the folder, so that old and new runs are never mixed).
    """
    out = Path(out)
    for name, vals, allowed in (("params", params, PARAMS), ("losses", losses, LOSSES),
                                ("worlds", worlds, tuple(STUDY_WORLDS) + tuple(EXTRA_WORLDS))):
        bad = [v for v in vals if v not in allowed]
        if bad:
            raise ValueError(f"{name} contains {bad[0]!r}, expected values in {allowed}")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    meta = out / "config.json"
    want = dataclasses.asdict(dataclasses.replace(base, seed=0))
    if meta.exists():
        have = json.loads(meta.read_text())
        if have != want:
            raise ValueError(f"out = {str(out)!r} holds runs made with other settings "
                             f"({meta}); use another --out or delete it")
    else:
        meta.write_text(json.dumps(want, indent=1, sort_keys=True))
    cells = [(w, p, lo, float(g), int(s)) for w in worlds for p in params for lo in losses
             for g in gammas for s in seeds]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cells), desc="tweak-study", unit="run")
    records = []
    for cell in cells:
        rec = cached_record(cell_path(out, *cell), lambda c=cell: run_record(*c, base))
        records.append(rec)
        if bar is not None:
            bar.set_postfix_str(f"{cell[0]} {cell[1]} {cell[2]} g={cell[3]:g}")
            bar.update()
    if bar is not None:
        bar.close()
    return records


def load_cached(out: str | Path, worlds: Sequence[str], gammas: Sequence[float],
                params: Sequence[str], losses: Sequence[str], base: TweakConfig) -> list[dict]:
    """Every cached record under ``out`` inside the grid (any seed), sorted; nothing is run.

    Refuses (``ValueError`` naming the folder) when ``out`` has no runs or was made with other
    base settings than ``base``.
    """
    out = Path(out)
    meta = out / "config.json"
    if not meta.exists():
        raise ValueError(f"out = {str(out)!r} holds no study runs (no {meta})")
    if json.loads(meta.read_text()) != dataclasses.asdict(dataclasses.replace(base, seed=0)):
        raise ValueError(f"out = {str(out)!r} holds runs made with other settings ({meta})")
    want = {(w, p, lo, round(float(g), 6)) for w in worlds for p in params for lo in losses
            for g in gammas}
    recs = [json.loads(f.read_text()) for f in sorted((out / "runs").glob("*.json"))]
    recs = [r for r in recs if (r["world"], r["param"], r["loss"], round(r["gamma"], 6)) in want]
    return sorted(recs, key=lambda r: (r["world"], r["param"], r["loss"], r["gamma"], r["seed"]))


def summarize(records: Sequence[dict]) -> dict[tuple, dict]:
    """``(world, param, loss, gamma) -> summary`` over seeds: ``frac_reached`` (the final
    greedy policy earns v_1^*), ``frac_ever`` (it did at some iteration), ``n``,
    ``episodes_median`` (episodes to the optimum, over the seeds that reached it),
    ``r_scale_max`` (largest ``max |r~| / max |r|``), ``kappa_corr_median``, ``undefined``."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault((r["world"], r["param"], r["loss"], r["gamma"]), []).append(r)
    out = {}
    for key, rs in groups.items():
        if all(r["status"] == "undefined" for r in rs):
            out[key] = dict(n=len(rs), undefined=True, frac_reached=float("nan"),
                            exists=float("nan"), frac_in_data=float("nan"),
                            frac_ever=float("nan"),
                            episodes_median=float("nan"), r_scale_max=float("nan"),
                            kappa_corr_median=float("nan"))
            continue
        eps = [r["episodes_to_optimum"] for r in rs if r["reached"]
               and r["episodes_to_optimum"] is not None]
        scale = [r["r_scale"] for r in rs if r.get("r_scale") is not None
                 and np.isfinite(r["r_scale"])]
        corr = [r["kappa_corr"] for r in rs if r.get("kappa_corr") is not None
                and np.isfinite(r["kappa_corr"])]
        out[key] = dict(
            n=len(rs), undefined=False,
            frac_reached=float(np.mean([r["reached"] for r in rs])),
            frac_ever=float(np.mean([r.get("episodes_to_optimum") is not None for r in rs])),
            exists=float(np.mean([r["exists"] for r in rs])) if all(
                "exists" in r for r in rs) else float("nan"),
            frac_in_data=float(np.mean([r["optimum_in_data"] for r in rs])) if all(
                "optimum_in_data" in r for r in rs) else float("nan"),
            episodes_median=float(np.median(eps)) if eps else float("nan"),
            r_scale_max=float(np.max(scale)) if scale else float("nan"),
            kappa_corr_median=float(np.median(corr)) if corr else float("nan"),
        )
    return out


def _fmt(x: float, kind: str) -> str:
    if not np.isfinite(x):
        return "-"
    if kind == "frac":
        return f"{x:.1f}"
    if kind == "int":
        return f"{x:.0f}"
    return f"{x:.2g}"


def markdown_tables(summary: dict[tuple, dict], worlds: Sequence[str], gammas: Sequence[float],
                    params: Sequence[str], losses: Sequence[str]) -> str:
    """Markdown: per world, three tables with rows ``param / loss`` and columns gamma:
    fraction of seeds reaching ``v_1^*`` (at the end, and at some iteration), median episodes
    to it, the largest ``max |r~| / max |r|`` and the median correlation with the kappa-PI
    r~."""
    lines = []
    heads = [("frac_reached", "frac", "fraction of seeds whose final gamma-agent earns v_1^*"),
             ("frac_ever", "frac", "fraction of seeds whose gamma-agent earned v_1^* at some "
                                   "iteration (it may have left it later)"),
             ("episodes_median", "int", "median episodes until it first did (seeds that did)"),
             ("frac_in_data", "frac", "fraction of seeds whose data holds an optimal trajectory "
                                      "at the end"),
             ("exists", "frac", "the existence LP: does an r~ of this parametrization make pi* "
                                "gamma-optimal (1 = yes; exact LP, same for every seed)"),
             ("r_scale_max", "g", "largest max|r~| / max|r| over seeds"),
             ("kappa_corr_median", "g", "median correlation with Theorem 1's kappa-PI r~")]
    for w in worlds:
        for key, kind, title in heads:
            lines.append(f"**{w}: {title}**")
            lines.append("")
            lines.append("| param / loss | " + " | ".join(f"{g:g}" for g in gammas)
                         + " | seeds |")
            lines.append("|---|" + "---|" * (len(gammas) + 1))
            for p in params:
                for lo in losses:
                    cells, ns = [], set()
                    for g in gammas:
                        s = summary.get((w, p, lo, float(g)))
                        cells.append("n/a" if s is None or s["undefined"]
                                     else _fmt(s[key], kind))
                        if s is not None:
                            ns.add(s["n"])
                    seeds = "-" if not ns else "-".join(str(n) for n in sorted({min(ns),
                                                                               max(ns)}))
                    lines.append(f"| {p} / {lo} | " + " | ".join(cells) + f" | {seeds} |")
            lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- random MDPs
#: Sizes of the generality study's MDPs, cycled by index: S in 50, 100, 200; T in 10, 20, 30.
RANDOM_SIZES: tuple[tuple[int, int], ...] = tuple((S, T) for T in (10, 20, 30)
                                                  for S in (50, 100, 200))
#: Discount grid of :func:`grid_gamma_crit`.
GAMMA_GRID: tuple[float, ...] = tuple(round(0.01 * k, 2) for k in range(1, 100))


def grid_gamma_crit(mdp: MDP, grid: Sequence[float] = GAMMA_GRID) -> tuple[float, list[float]]:
    """``(gamma_crit, failing)`` on a grid: ``failing`` the grid discounts whose plain
    gamma-agent does not earn ``v_1^*`` (exact backward induction), ``gamma_crit`` the smallest
    grid value above all of them (0 when none fails).  A grid estimate: the exact
    :func:`rt.tabular.critical.critical_discount` took 10 minutes on the 16 x 16 puddle."""
    from rt.tabular.solve import total_reward_of_gamma_optimal

    v = backward_induction(mdp, 1.0).value(mdp)
    tol = 1e-9 * max(1.0, abs(v))
    failing = [float(g) for g in grid if total_reward_of_gamma_optimal(mdp, g) < v - tol]
    above = [float(g) for g in grid if not failing or g > max(failing)]
    return (above[0] if above else 1.0) if failing else 0.0, failing


def random_study(out: str | Path, n_mdps: int, base: TweakConfig, *, A: int = 3,
                 n_gammas: int = 3, param: str = "stationary",
                 progress: bool = True) -> tuple[list[dict], list[dict]]:
    """The generality study of issue 30: Algorithm 1 on ``n_mdps`` seeded random MDPs
    (:func:`rt.tabular.worlds.random_mdp`, sizes :data:`RANDOM_SIZES` cycled), each at
    ``n_gammas`` discounts below its grid gamma_crit (the quartiles of the failing grid
    discounts, :func:`grid_gamma_crit`).  Generator seeds whose MDP has fewer failing
    discounts (the plain agent is already optimal) are skipped and listed.

    Per run: the existence LP's answer for ``param`` (``exists``, ``exists_margin``), whether
    Algorithm 1's final gamma-agent earns ``v_1^*`` (exact backward induction), episodes to
    it, whether the data held an optimal trajectory.  Cached per run under ``out/runs``
    (resumable; ``out/config.json`` holds ``base`` and is checked as in :func:`run_grid`).

    Returns ``(records, skipped)``.
    """
    from rt.tabular.worlds import random_mdp

    if isinstance(n_mdps, bool) or not isinstance(n_mdps, int) or n_mdps < 1:
        raise ValueError(f"n_mdps = {n_mdps!r}, expected an integer >= 1")
    if param not in EXISTENCE_FORM:
        raise ValueError(f"param = {param!r}, expected one of {tuple(EXISTENCE_FORM)}")
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    meta = out / "config.json"
    want = dict(tweak=dataclasses.asdict(dataclasses.replace(base, seed=0)), A=A,
                n_gammas=n_gammas, param=param, sizes=[list(x) for x in RANDOM_SIZES])
    if meta.exists() and json.loads(meta.read_text()) != want:
        raise ValueError(f"out = {str(out)!r} holds runs made with other settings ({meta}); "
                         "use another --out or delete it")
    meta.write_text(json.dumps(want, indent=1, sort_keys=True))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_mdps * n_gammas, desc="tweak-random", unit="run")
    records, skipped, gen_seed = [], [], 0
    while len({r["mdp"] for r in records}) < n_mdps:
        S, T = RANDOM_SIZES[gen_seed % len(RANDOM_SIZES)]
        mdp = random_mdp(S=S, A=A, T=T, seed=gen_seed)
        crit, failing = grid_gamma_crit(mdp)
        if len(failing) < n_gammas:
            skipped.append(dict(seed=gen_seed, S=S, T=T, gamma_crit=crit, failing=failing))
            gen_seed += 1
            continue
        qs = np.quantile(failing, np.linspace(0.25, 0.75, n_gammas), method="nearest")
        for g in sorted({float(q) for q in qs}):
            path = out / "runs" / f"random_s{gen_seed}_S{S}_T{T}_g{g:.2f}.json"
            info = dict(mdp=gen_seed, S=S, A=A, T=T, gamma_crit=crit)
            records.append(cached_record(
                path, lambda g=g, m=mdp, info=info: {**_random_record(m, g, base, param), **info}))
            if bar is not None:
                bar.set_postfix_str(f"mdp {gen_seed} S={S} T={T} g={g:g}")
                bar.update()
        gen_seed += 1
    if bar is not None:
        bar.close()
    return records, skipped


def _random_record(mdp: MDP, gamma: float, base: TweakConfig, param: str) -> dict:
    """One run of the generality study (the fields of :func:`random_study`)."""
    ex = stationary_reward_exists(mdp, gamma, form=EXISTENCE_FORM[param])
    rec: dict = dict(gamma=float(gamma), param=param, loss=base.loss, exists=bool(ex.exists),
                     exists_margin=float(ex.margin))
    t0 = time.perf_counter()
    try:
        res = reward_tweaking(mdp, gamma, dataclasses.replace(base, param=param))
    except MaxMarginError as exc:
        rec.update(status="solver_error", reached=False, error=str(exc),
                   seconds=time.perf_counter() - t0)
        return rec
    last = res.log[-1]
    rec.update(status=res.status, reached=res.reached_optimum, plain_total=res.plain_total,
               final_total=res.final_total, optimal_total=res.optimal_total,
               episodes_to_optimum=res.trajectories_to_reach(res.optimal_total),
               episodes=last.n_trajectories, best_return=last.best_return,
               optimum_in_data=bool(last.best_return >= res.optimal_total - 1e-9),
               fit_status=last.fit_status, margin=last.margin,
               seconds=time.perf_counter() - t0)
    return rec


def random_table(records: Sequence[dict]) -> str:
    """Markdown: one row per run, then the fraction of existence-"yes" runs that Algorithm 1
    solved."""
    lines = ["| MDP seed | S | T | gamma_crit (grid) | gamma | plain | v_1^* | existence LP (m*) "
             "| reached | episodes to v* | optimum in data |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(records, key=lambda r: (r["mdp"], r["gamma"])):
        lines.append(
            f"| {r['mdp']} | {r['S']} | {r['T']} | {r['gamma_crit']:.2f} | {r['gamma']:.2f} | "
            f"{r.get('plain_total', float('nan')):.3g} | "
            f"{r.get('optimal_total', float('nan')):.3g} | "
            f"{'yes' if r['exists'] else 'no'} ({r['exists_margin']:.2g}) | "
            f"{'yes' if r['reached'] else 'no'} | {r.get('episodes_to_optimum') or '-'} | "
            f"{'yes' if r.get('optimum_in_data') else 'no'} |")
    yes = [r for r in records if r["exists"]]
    solved = sum(r["reached"] for r in yes)
    lines += ["", f"existence LP says yes in {len(yes)} of {len(records)} runs; Algorithm 1 "
                  f"reaches v_1^* in {solved} of those ({solved / max(len(yes), 1):.2f}); "
                  f"in {sum(r['reached'] for r in records if not r['exists'])} of the "
                  f"{len(records) - len(yes)} 'no' runs."]
    return "\n".join(lines)
