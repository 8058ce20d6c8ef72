"""Hopper study: does the agent stand or hop? Returns beside episode length and distance.

On Hopper-v5 a return near 1000 is what standing still earns (999 +- 0.7 over 1000 steps,
< 2 cm: ``python -m rt.deep.baselines``), and each metre of forward travel adds about 125.
So for every finished run of the given folders this prints the best checkpoint and the last
policy (``final.json``: return +- std over the final episodes, episode length, forward
distance) and the periodic evaluation at one step (``--at``, default 100k: the budget of the
fresh agents on a frozen r~, so that every method is read at the same step), then per
method: mean [min, max] over seeds and how many last policies stay up the whole episode
(mean length >= 99% of the time limit) and travel (distance >= ``--travel`` metres, default
2: more forward motion than any standing policy of ours drifted, <= 1 m). ``--out`` also
writes ``hopper_study.md`` and ``hopper_study.png`` (return, episode length and distance
against the step: per method the IQM over its seeds and its 95% bootstrap CI,
:func:`rt.deep.figures.plot_learning_curves`, the report's learning-curve figure). The
runs are read by :func:`rt.deep.records.collect`. ``--upto S`` is the interim read-out of
a study whose runs go on (the 300k table of ``studies/hopper-1m.toml``): every run that has
an evaluation at S, finished or not, read at that evaluation (``eval_episodes`` episodes:
the policy of step S, the interim headline) and at its best evaluation up to S
(optimistic), the figure up to S. The tables of ``docs/results.md``::

    python studies/hopper_study.py studies/results/hopper-g0.97 \
        studies/results/hopper-g0.97-frozen studies/results/hopper-g0.97-bonus10 \
        --out docs/figures/hopper_study
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import defaultdict

import numpy as np

from rt.config import flatten
from rt.deep import records
from rt.deep.figures import plot_learning_curves
from rt.deep.presets import with_budget
from rt.deep.records import collect, method_key, pooled_precisions
from rt.deep.report import publish

NAN = float("nan")


def horizon(env: str) -> int:
    """The env's time limit T (the episode length of a policy that never falls)."""
    from rt.deep.envs import make_env, time_limit

    e = make_env(env, "finite")
    try:
        return int(time_limit(e))
    finally:
        e.close()


def at_step(rows: list[dict[str, float]], step: int) -> dict[str, float]:
    """The periodic evaluation of ``evals.csv`` taken at ``step`` (return_mean,
    episode_length, forward_distance; NaN where the run has none at that step)."""
    for r in rows:
        if r.get("step") == step:
            return {k: r.get(k, NAN) for k in ("return_mean", "episode_length",
                                              "forward_distance")}
    return {"return_mean": NAN, "episode_length": NAN, "forward_distance": NAN}


def _method_once(rec, seen: set) -> str:
    """The run's method (with its budget) for the tables; ``ValueError`` if ``seen`` already
    holds its (method, seed, source): the same run given twice under two folders."""
    method = with_budget(rec.method, flatten(rec.config))
    if (method, rec.seed, rec.source) in seen:
        raise ValueError(f"{rec.where}: method {method!r} has seed {rec.seed} twice"
                         + (f" on the r~ of {rec.source}" if rec.source else ""))
    seen.add((method, rec.seed, rec.source))
    return method


def _columns(d: dict) -> dict[str, float]:
    """A ``final.json`` entry (of :func:`rt.deep.records.at_step`) as :func:`at_step`'s
    evals.csv columns."""
    return {"return_mean": d["mean"], "episode_length": d.get("length", NAN),
            "forward_distance": d.get("distance", NAN)}


def gather(folders: list[str], step: int) -> list[dict]:
    """One row per finished run: method, seed, source (the folder name of the run whose
    frozen r~ it was paid, ``""`` if none), steps, its final.json's best and last, its
    evaluation rows, the evaluation at ``step``, the precision it computed in
    (:func:`rt.deep.run_files.resolved_precision`) and the record itself (``"record"``, of
    :func:`rt.deep.records.collect`). ``ValueError`` if a method has a seed twice for one
    source (the same run given twice under two folders)."""
    out, seen = [], set()
    for rec in collect(folders):
        if not rec.finished:
            continue
        source = rec.source
        method = _method_once(rec, seen)
        rows = list(rec.evals)
        out.append({"method": method, "seed": rec.seed, "source": source, "env": rec.env,
                    "steps": int(rec.config.total_steps), "best": rec.final["best"],
                    "last": rec.final["last"], "rows": rows, "at": at_step(rows, step),
                    "precision": rec.precision, "record": rec})
    out.sort(key=lambda r: (method_key(r["method"]), r["source"], r["seed"]))
    return out


def mixed_precision(rows: list[dict]) -> list[str]:
    """A line per table row (method, and source for frozen agents) that pools seeds computed
    in different precisions (``auto`` resolves per machine; a run resumed on another kind of
    machine changes mid-run): the tables print them as warnings above themselves."""
    return pooled_precisions(
        ((method_key(r["method"]), r["source"]), r["method"] + (
            f" on the r~ of {r['source']}" if r["source"] else ""), r["seed"], r["precision"])
        for r in rows)


def _f(v, digits: int = 1) -> str:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return "-"
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


def _k(steps: float) -> str:
    return f"{int(steps) // 1000}k" if math.isfinite(float(steps)) else "-"


def per_run(rows: list[dict], step: int) -> str:
    """The per-run table (markdown)."""
    head = (f"| method | seed | steps | last policy: return, length, distance | best "
            "checkpoint (optimistic): return, length, distance (step) | evaluation at "
            f"{_k(step)}: return, length, distance |\n|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        b, la, a = r["best"], r["last"], r["at"]
        seed = f"{r['seed']} (r~ of {r['source']})" if r["source"] else str(r["seed"])
        lines.append(
            f"| {r['method']} | {seed} | {_k(r['steps'])} | "
            f"{_f(la['mean'])} ± {_f(la.get('std'))}, {_f(la.get('length'), 0)}, "
            f"{_f(la.get('distance'), 2)} m | "
            f"{_f(b['mean'])} ± {_f(b.get('std'))}, {_f(b.get('length'), 0)}, "
            f"{_f(b.get('distance'), 2)} m ({_k(b.get('step', NAN))}) | "
            f"{_f(a['return_mean'])}, {_f(a['episode_length'], 0)}, "
            f"{_f(a['forward_distance'], 2)} m |")
    return "\n".join(lines)


def _spread(x: list[float], digits: int = 1) -> str:
    x = [v for v in x if math.isfinite(v)]
    if not x:
        return "-"
    if len(x) == 1:
        return _f(x[0], digits)
    return f"{_f(np.mean(x), digits)} [{_f(min(x), digits)}, {_f(max(x), digits)}]"


def outcome(run: dict, T: int, travel: float) -> tuple[bool, bool]:
    """(stays up, travels): the last policy's mean episode length >= 0.99 T; its mean forward
    distance >= ``travel`` metres."""
    return up_and_travels(float(run["last"].get("length", NAN)),
                          float(run["last"].get("distance", NAN)), T, travel)


def up_and_travels(length: float, distance: float, T: int, travel: float
                   ) -> tuple[bool, bool]:
    """(stays up, travels): mean episode ``length`` >= 0.99 T; mean forward ``distance`` >=
    ``travel`` metres (NaN: neither)."""
    return bool(length >= 0.99 * T), bool(distance >= travel)


def per_method(rows: list[dict], step: int, travel: float, horizons: dict[str, int]) -> str:
    """The per-method table (markdown): mean [min, max] over seeds."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups[r["method"]].append(r)
    lines = [f"| method | n | last policy: return | length | distance (m) | stays up | "
             f"travels >= {travel:g} m | best checkpoint (optimistic): return | distance (m) | "
             f"evaluation at {_k(step)}: return |", "|---|---|---|---|---|---|---|---|---|---|"]
    for m in sorted(groups, key=method_key):
        g = groups[m]
        ups = [outcome(r, horizons[r["env"]], travel) for r in g]
        lines.append(
            f"| {m} | {len(g)} | {_spread([r['last']['mean'] for r in g])} | "
            f"{_spread([float(r['last'].get('length', NAN)) for r in g], 0)} | "
            f"{_spread([float(r['last'].get('distance', NAN)) for r in g], 2)} | "
            f"{sum(u for u, _ in ups)}/{len(g)} | {sum(t for _, t in ups)}/{len(g)} | "
            f"{_spread([r['best']['mean'] for r in g])} | "
            f"{_spread([float(r['best'].get('distance', NAN)) for r in g], 2)} | "
            f"{_spread([r['at']['return_mean'] for r in g])} |")
    return "\n".join(lines)


def gather_upto(folders: list[str], step: int) -> list[dict]:
    """The interim read-out of a study whose runs go on (``--upto``): one row per run,
    finished or not, whose ``evals.csv`` has an evaluation at ``step``
    (:func:`rt.deep.records.at_step`): that evaluation (``"at"``: the policy of that step
    over ``eval_episodes`` episodes, the interim headline), its best periodic evaluation up
    to ``step`` (``"best"``: return, length, distance and step; optimistic, the max over
    evaluations), the step its evaluations have reached, and its record as read at
    ``step`` (for the figure: evaluations up to ``step``). ``ValueError`` if a method has a
    seed twice for one source."""
    out, seen = [], set()
    for rec, read in zip(found := collect(folders), records.at_step(found, step), strict=True):
        if not read.finished:
            continue
        method = _method_once(rec, seen)
        last, best = read.final["last"], read.final["best"]
        out.append({"method": method, "seed": rec.seed, "source": rec.source, "env": rec.env,
                    "reached": int(rec.steps.max()), "finished": rec.finished,
                    "episodes": int(last["episodes"]), "at": _columns(last),
                    "best": {**_columns(best), "step": best["step"]},
                    "precision": rec.precision, "record": read})
    out.sort(key=lambda r: (method_key(r["method"]), r["source"], r["seed"]))
    return out


def interim_tables(rows: list[dict], step: int, travel: float, horizons: dict[str, int]
                   ) -> list[str]:
    """The per-method and per-run tables (markdown) of :func:`gather_upto`'s rows."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups[r["method"]].append(r)
    k = _k(step)
    head = [f"| method | n | evaluation at {k}: return | length | distance (m) | stays up | "
            f"travels >= {travel:g} m | best evaluation up to {k} (optimistic): return | "
            "distance (m) |", "|---|---|---|---|---|---|---|---|---|"]
    for m in sorted(groups, key=method_key):
        g = groups[m]
        ups = [up_and_travels(r["at"]["episode_length"], r["at"]["forward_distance"],
                              horizons[r["env"]], travel) for r in g]
        up, moves = sum(u for u, _ in ups), sum(t for _, t in ups)
        head.append(
            f"| {m} | {len(g)} | {_spread([r['at']['return_mean'] for r in g])} | "
            f"{_spread([r['at']['episode_length'] for r in g], 0)} | "
            f"{_spread([r['at']['forward_distance'] for r in g], 2)} | {up}/{len(g)} | "
            f"{moves}/{len(g)} | {_spread([r['best']['return_mean'] for r in g])} | "
            f"{_spread([r['best']['forward_distance'] for r in g], 2)} |")
    runs_ = [f"| method | seed | reached | evaluation at {k}: return, length, distance "
             f"(episodes) | best evaluation up to {k} (optimistic): return, length, "
             "distance (step) |", "|---|---|---|---|---|"]
    for r in rows:
        a, b = r["at"], r["best"]
        seed = f"{r['seed']} (r~ of {r['source']})" if r["source"] else str(r["seed"])
        runs_.append(
            f"| {r['method']} | {seed} | {_k(r['reached'])}"
            f"{' (finished)' if r['finished'] else ''} | {_f(a['return_mean'])}, "
            f"{_f(a['episode_length'], 0)}, {_f(a['forward_distance'], 2)} m "
            f"({r['episodes']}) | {_f(b['return_mean'])}, {_f(b['episode_length'], 0)}, "
            f"{_f(b['forward_distance'], 2)} m ({_k(b['step'])}) |")
    return ["\n".join(head), "\n".join(runs_)]


#: The figure's panels: (evals.csv column, y label).
PANELS = (("return_mean", "evaluation return\n(standing still: 999, dotted)"),
          ("episode_length", "episode length"), ("forward_distance", "forward distance (m)"))


def figure(rows: list[dict], reps: int = 2_000):
    """Return, episode length and forward distance of the periodic evaluations against the
    step: per method the IQM over its seeds and its 95% bootstrap CI
    (:func:`rt.deep.figures.plot_learning_curves`)."""
    fig = plot_learning_curves([r["record"] for r in rows], reps, 0, metrics=PANELS)
    fig.axes[0].axhline(999.0, color="k", ls=":", lw=1)
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", help="study folders or folders holding run folders")
    p.add_argument("--at", type=int, default=100_000,
                   help="env step of the periodic evaluation read for every run")
    p.add_argument("--travel", type=float, default=2.0,
                   help="forward distance (m) a last policy must cover to count as travelling")
    p.add_argument("--upto", type=int, default=0,
                   help="an interim read-out at this env step instead: every run, finished "
                        "or not, that has an evaluation there, read at that evaluation and "
                        "its best evaluation up to it (for a study whose runs go on)")
    p.add_argument("--out", default="", help="also write hopper_study.md / .png here")
    args = p.parse_args(argv)
    if args.at < 0 or args.upto < 0 or not (math.isfinite(args.travel) and args.travel > 0):
        p.error(f"--at and --upto must be >= 0 and --travel > 0, got --at {args.at} --upto "
                f"{args.upto} --travel {args.travel}")
    if args.upto:
        return interim(args)
    rows = gather(args.folders, args.at)
    if not rows:
        print(f"no finished runs in {args.folders}", file=sys.stderr)
        return 1
    horizons = {env: horizon(env) for env in {r["env"] for r in rows}}
    command = "python studies/hopper_study.py " + " ".join(
        [*args.folders, *([] if args.at == 100_000 else ["--at", str(args.at)]),
         *([] if args.travel == 2.0 else ["--travel", str(args.travel)]),
         *(["--out", args.out] if args.out else [])])
    publish([per_method(rows, args.at, args.travel, horizons), per_run(rows, args.at)],
            command=command, warnings=mixed_precision(rows), out=args.out, stem="hopper_study",
            figure=lambda: figure(rows))
    return 0


def interim(args: argparse.Namespace) -> int:
    """``--upto``: the tables and the figure of :func:`gather_upto`."""
    rows = gather_upto(args.folders, args.upto)
    if not rows:
        print(f"no run in {args.folders} has an evaluation at step {args.upto}",
              file=sys.stderr)
        return 1
    horizons = {env: horizon(env) for env in {r["env"] for r in rows}}
    command = "python studies/hopper_study.py " + " ".join(
        [*args.folders, "--upto", str(args.upto),
         *([] if args.travel == 2.0 else ["--travel", str(args.travel)]),
         *(["--out", args.out] if args.out else [])])
    publish(interim_tables(rows, args.upto, args.travel, horizons), command=command,
            warnings=mixed_precision(rows), out=args.out, stem="hopper_study",
            figure=lambda: figure(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
