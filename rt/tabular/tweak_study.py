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
import json
import os
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from rt.tabular.maxmargin import MaxMarginError
from rt.tabular.mdp import MDP
from rt.tabular.solve import backward_induction
from rt.tabular.surrogate import kappa_pi_reward
from rt.tabular.tweak import LOSSES, PARAMS, TweakConfig, TweakResult, reward_tweaking
from rt.tabular.worlds import make_world

#: The study's worlds: name -> (registry name, parameters).  The chain is the one where the
#: plain gamma-agent fails (positive steps, goal bonus 3: total-optimal 19, rushing 14).
STUDY_WORLDS: dict[str, tuple[str, dict]] = {
    "puddle": ("puddle", {}),
    "chain": ("chain", {"N": 12, "T": 16, "step_reward": 1.0, "goal_reward": 3.0}),
}
#: The study's discounts: 0, 0.1, ..., 0.9.
STUDY_GAMMAS: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(10))


def study_world(name: str) -> MDP:
    """The MDP of :data:`STUDY_WORLDS` ``name`` (ValueError naming it when unknown)."""
    if name not in STUDY_WORLDS:
        raise ValueError(f"world = {name!r}, expected one of {tuple(STUDY_WORLDS)}")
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


def run_record(world: str, param: str, loss: str, gamma: float, seed: int,
               base: TweakConfig) -> dict:
    """One study cell: run Algorithm 1 and summarize it as a flat JSON-able dict.

    ``theorem2`` at gamma = 0 is undefined (r~ = u / gamma^t): recorded with
    ``status = "undefined"`` and no run.  A solver failure
    (:class:`~rt.tabular.maxmargin.MaxMarginError`) is recorded as ``status =
    "solver_error"`` with its message, ``reached = False``.
    """
    mdp = study_world(world)
    cfg = dataclasses.replace(base, param=param, loss=loss, seed=seed)
    rec: dict = dict(world=world, param=param, loss=loss, gamma=float(gamma), seed=int(seed),
                     pairs=cfg.pairs, pairing=cfg.pairing, bound=cfg.bound)
    if param == "theorem2" and gamma == 0:
        rec.update(status="undefined", reached=False)
        return rec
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
        r_scale=res.r_scale,
        fit_status=last.fit_status,
        margin=last.margin,
        direction_margin=last.direction_margin,
        accuracy=last.accuracy,
        kappa_corr=kappa_correlation(res, mdp),
        seconds=time.perf_counter() - t0,
    )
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
                                ("worlds", worlds, tuple(STUDY_WORLDS))):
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
        path = cell_path(out, *cell)
        if path.exists():
            rec = json.loads(path.read_text())
        else:
            rec = run_record(*cell, base)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")  # one writer per process
            tmp.write_text(json.dumps(rec, sort_keys=True))
            tmp.replace(path)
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
