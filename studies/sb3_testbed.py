"""SB3's TD3 with and without the reward-tweaking plug-in on the testbed (issue 29, item 1).

Cells, 10 seeds each, on ``rt/ContinuousPuddle-v0`` (mode ``finite``: the observation ends
with the remaining time) at gamma 0.5:

* ``sb3-td3``: Stable-Baselines3's ``TD3``;
* ``sb3-rt``: the same with :func:`rt.deep.sb3.tweaked` (r~ replaces r in the critic from
  step ``tweak_warmup`` on; ranking steps every ``tweak_every`` steps).

Both use the testbed's settings (``studies/testbed.toml``, read here): 20k env steps,
learning from step 2000 (SB3's ``learning_starts``; uniform random actions before, as
rt's ``start_steps``), actor and critics 64-64 (``policy_kwargs.net_arch``), batch 128,
``train_freq=1``, one gradient step per env step; and rt's TD3 defaults
(:class:`rt.deep.config.TD3Config`) where SB3's differ: learning rate 3e-4 (SB3: 1e-3),
exploration noise N(0, 0.1) (SB3's TD3 has none by default), the finite horizon (the time
limit ends the return: ``handle_timeout_termination=False``; SB3 bootstraps at timeouts),
buffer of ``total_steps`` transitions; tau 0.005, policy delay 2, target noise 0.2 clipped
at 0.5 are SB3's defaults too. The tweaker: 64-64, 64 segments of <= 50 steps, 1024 pairs,
warm-up 4000, the rest :class:`rt.deep.tweaker.TweakerConfig`'s defaults (the paper's,
as rt's cell ``rt``: every 4 steps, lr 3e-4, every 10th episode held out).

Each run's final evaluation -- 5 deterministic episodes of the last policy, the true return
-- goes to ``studies/results/sb3-testbed/<cell>-s<seed>/final.json`` (rt's layout:
``{"last": {"mean", "std", "min", "max", "episodes", "length"}}``), written last;
``config.json`` (settings, versions) is written first and ``timing.json`` (seconds) with
it. A run whose ``final.json`` exists is skipped, so the command resumes; an interrupted run
starts again from scratch (one run is minutes).

The table (Markdown, stdout) has per cell: the IQM of the last-policy return over seeds
with its 95% percentile bootstrap CI (:func:`rt.deep.stats.iqm_ci`, rliable's stratified
bootstrap for one task), the number of seeds whose last policy returns more than -10
(on this env a return above -50 is only possible by reaching the goal, ``rt.deep.envs``:
puddle-staying totals -50, any 100-step episode at most -50; above -10 means the goal within
about ten steps: optimum -4.5, the bottom path -7), the seeds that reach the goal at all
(mean episode length below T = 100: only the goal ends an episode), and the minutes per
run; beside rt's own trainer's cells ``td3`` and ``rt`` (gamma 0.5, same env, read-only
from ``studies/results/testbed``), and the probability of improvement of each tweaked cell
over its baseline (:func:`rt.deep.stats.probability_of_improvement`).

Run (resumes; ``--budget-minutes`` stops starting runs after that long, so each command
stays short), then print the table only::

    nice -n 5 python studies/sb3_testbed.py --budget-minutes 9
    python studies/sb3_testbed.py --table-only
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "rt/ContinuousPuddle-v0"
GAMMA = 0.5
CELLS = ("sb3-td3", "sb3-rt")
#: rt's own cells (methods of studies/testbed.toml) shown beside them
RT_CELLS = ("td3", "rt")
OUT = ROOT / "studies" / "results" / "sb3-testbed"
TESTBED = ROOT / "studies" / "results" / "testbed"
TESTBED_TOML = ROOT / "studies" / "testbed.toml"
#: a last-policy return above this reached the goal within about ten steps
GOAL_RETURN = -10.0


def testbed_settings(path: Path = TESTBED_TOML) -> dict:
    """The ``[train]`` table of ``studies/testbed.toml`` (the testbed's run settings)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    return tomllib.loads(path.read_text())["train"]


def sb3_kwargs(seed: int, s: dict) -> dict:
    """SB3 TD3's keyword arguments for the testbed's settings ``s`` (module docstring)."""
    from stable_baselines3.common.noise import NormalActionNoise

    from rt.deep.config import TD3Config

    td3 = TD3Config()
    return {
        "learning_rate": td3.lr, "buffer_size": int(s["total_steps"]),
        "learning_starts": int(s["start_steps"]), "batch_size": int(s["batch_size"]),
        "tau": td3.tau, "gamma": GAMMA, "train_freq": 1, "gradient_steps": 1,
        "action_noise": NormalActionNoise(np.zeros(2), td3.expl_noise * np.ones(2)),
        "replay_buffer_kwargs": {"handle_timeout_termination": False},
        "policy_delay": td3.policy_delay, "target_policy_noise": td3.policy_noise,
        "target_noise_clip": td3.noise_clip,
        "policy_kwargs": {"net_arch": list(s["hidden"])},
        "seed": int(seed), "device": "cpu", "verbose": 0,
    }


def tweak_config(s: dict):
    """The tweaker's options: the testbed's ``tweak_*`` settings, the rest the defaults."""
    from rt.deep.config import TweakerConfig

    fields = {f.name for f in dataclasses.fields(TweakerConfig)}
    opts = {k[len("tweak_"):]: v for k, v in s.items()
            if k.startswith("tweak_") and k[len("tweak_"):] in fields}
    if "hidden" in opts:
        opts["hidden"] = tuple(opts["hidden"])
    return TweakerConfig(**opts)


def make_model(cell: str, seed: int, s: dict):
    from stable_baselines3 import TD3

    from rt.deep.envs import make_env
    from rt.deep.sb3 import tweaked

    env = make_env(ENV_ID, "finite")
    if cell == "sb3-td3":
        return TD3("MlpPolicy", env, **sb3_kwargs(seed, s))
    if cell == "sb3-rt":
        return tweaked(TD3, "MlpPolicy", env, tweak=tweak_config(s), **sb3_kwargs(seed, s))
    raise ValueError(f"cell={cell!r}, expected one of {CELLS}")


def evaluate_last(model, seed: int, episodes: int) -> dict:
    """True return of the deterministic last policy over ``episodes`` fresh episodes."""
    from rt.deep.envs import make_env
    from rt.deep.evaluate import eval_seeds

    env = make_env(ENV_ID, "finite")
    returns, lengths = [], []
    for s in eval_seeds(seed, episodes, final=True):
        obs, _ = env.reset(seed=int(s))
        total, n, done = 0.0, 0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, terminated, truncated, _ = env.step(action)
            total, n = total + float(r), n + 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(n)
    ret = np.asarray(returns)
    return {"mean": float(ret.mean()), "std": float(ret.std()), "min": float(ret.min()),
            "max": float(ret.max()), "episodes": len(returns),
            "length": float(np.mean(lengths))}


def _versions() -> dict:
    import gymnasium
    import stable_baselines3
    import torch

    return {"python": platform.python_version(), "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__, "numpy": np.__version__,
            "gymnasium": gymnasium.__version__}


def run_one(cell: str, seed: int, out: Path, s: dict) -> float:
    """Train and evaluate one run into ``out/<cell>-s<seed>``; returns its seconds."""
    from rt.deep.run_files import write_json

    d = run_dir(cell, seed, out)
    d.mkdir(parents=True, exist_ok=True)
    kw = sb3_kwargs(seed, s)
    kw["action_noise"] = repr(kw["action_noise"])
    config = {"cell": cell, "seed": seed, "env": ENV_ID, "mode": "finite", "gamma": GAMMA,
              "total_steps": int(s["total_steps"]), "final_episodes": int(s["final_episodes"]),
              "algo": "TD3", "sb3_kwargs": kw,
              "tweak": dataclasses.asdict(tweak_config(s)) if cell == "sb3-rt" else None,
              "versions": _versions(), "command": " ".join(sys.argv)}
    write_json(d / "config.json", config)
    t0 = time.perf_counter()
    model = make_model(cell, seed, s)
    model.learn(total_timesteps=int(s["total_steps"]))
    seconds = time.perf_counter() - t0
    final = {"last": evaluate_last(model, seed, int(s["final_episodes"]))}
    if cell == "sb3-rt":
        final["tweak_rows"] = int(model.tweak_rows)
        final["tweak_updates"] = int(model.tweak_updates)
    write_json(d / "timing.json", {"train_seconds": seconds,
                                         "steps": int(model.num_timesteps),
                                         "steps_per_second": model.num_timesteps / seconds})
    write_json(d / "final.json", final)  # last: its presence means "finished"
    return seconds


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, ValueError):
        return None


def run_dir(cell: str, seed: int, out: Path = OUT, testbed: Path = TESTBED) -> Path:
    """The folder of a run: ``out/<cell>-s<seed>``, or rt's for ``"rt td3"`` / ``"rt rt"``."""
    if cell in CELLS:
        return out / f"{cell}-s{seed}"
    method = cell.removeprefix("rt ")
    return testbed / f"{ENV_ID.split('/')[-1]}-{method}-g{GAMMA}-s{seed}"


def collect(out: Path, testbed: Path, seeds: list[int]) -> dict[str, list[dict]]:
    """Per cell, the finished runs' ``last`` results (with ``minutes`` where timed)."""
    cells: dict[str, list[dict]] = {}
    for cell in (*CELLS, *(f"rt {m}" for m in RT_CELLS)):
        rows = []
        for seed in seeds:
            d = run_dir(cell, seed, out, testbed)
            final = _read(d / "final.json")
            if final is None:
                continue
            timing = _read(d / "timing.json") or {}
            rows.append({**final["last"], "seed": seed,
                         "minutes": timing.get("train_seconds", math.nan) / 60})
        cells[cell] = rows
    return cells


def table(cells: dict[str, list[dict]], reps: int = 50_000) -> str:
    """The Markdown table of the module docstring."""
    try:
        from rt.deep.stats import iqm_ci, probability_of_improvement
    except ImportError:  # before rt.deep.report's statistics moved to rt.deep.stats
        from rt.deep.report import iqm_ci, probability_of_improvement

    lines = ["| cell | n | last return IQM [95% CI] | return > -10 | reaches goal | "
             "min / run |", "|-|-|-|-|-|-|"]
    for cell, rows in cells.items():
        ret = np.array([r["mean"] for r in rows])
        length = np.array([r["length"] for r in rows])
        minutes = np.array([r["minutes"] for r in rows])
        if not rows:
            lines.append(f"| {cell} | 0 | - | - | - | - |")
            continue
        iqm, lo, hi = iqm_ci(ret, reps=reps)
        mins = (f"{np.nanmedian(minutes):.1f}" if np.isfinite(minutes).any() else "-")
        lines.append(f"| {cell} | {len(rows)} | {iqm:.1f} [{lo:.1f}, {hi:.1f}] | "
                     f"{int((ret > GOAL_RETURN).sum())}/{len(rows)} | "
                     f"{int((length < 100).sum())}/{len(rows)} | {mins} |")
    pois = []
    for x, y in (("sb3-rt", "sb3-td3"), ("rt rt", "rt td3"), ("sb3-rt", "rt rt")):
        a = [r["mean"] for r in cells.get(x, [])]
        b = [r["mean"] for r in cells.get(y, [])]
        if a and b:
            p, lo, hi = probability_of_improvement(a, b, reps=reps)
            pois.append(f"P({x} > {y}) = {p:.2f} [{lo:.2f}, {hi:.2f}]")
    return "\n".join(lines) + ("\n\n" + "; ".join(pois) if pois else "")


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9", help="seeds, e.g. 0-9 or 0,3,5-7")
    ap.add_argument("--cells", default=",".join(CELLS), help="comma-separated cells")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--testbed", type=Path, default=TESTBED,
                    help="rt's testbed results (read-only)")
    ap.add_argument("--budget-minutes", type=float, default=math.inf,
                    help="start no run after this many minutes (the command then resumes)")
    ap.add_argument("--max-runs", type=int, default=-1, help="stop after this many runs")
    ap.add_argument("--total-steps", type=int, default=0,
                    help="override the testbed's total_steps (smoke tests; use another --out)")
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--reps", type=int, default=50_000, help="bootstrap resamples")
    args = ap.parse_args(argv)
    seeds, cells = _seeds(args.seeds), args.cells.split(",")
    for c in cells:
        if c not in CELLS:
            ap.error(f"--cells: {c!r} is not one of {CELLS}")
    if not args.table_only:
        import torch

        torch.set_num_threads(1)
        s = testbed_settings()
        if args.total_steps:
            s["total_steps"] = args.total_steps
        t0, done, longest = time.perf_counter(), 0, 0.0
        for seed in seeds:  # seeds outer: a partial study stays balanced between cells
            for cell in cells:
                if (run_dir(cell, seed, args.out) / "final.json").exists():
                    continue
                elapsed = time.perf_counter() - t0
                if elapsed + longest > 60 * args.budget_minutes or done == args.max_runs:
                    print(f"[sb3_testbed] stopping after {done} runs ({elapsed / 60:.1f} min); "
                          "run again to continue", file=sys.stderr)
                    print(table(collect(args.out, args.testbed, seeds), args.reps))
                    return 0
                seconds = run_one(cell, seed, args.out, s)
                longest, done = max(longest, seconds), done + 1
                print(f"[sb3_testbed] {cell}-s{seed}: {seconds / 60:.1f} min, last return "
                      f"{_read(run_dir(cell, seed, args.out) / 'final.json')['last']['mean']}",
                      file=sys.stderr, flush=True)
    print(table(collect(args.out, args.testbed, seeds), args.reps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
