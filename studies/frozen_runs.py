"""Fresh agents on the frozen r~ of a study's finished reward-tweaking runs (issue "Use what a
run learned"; ``rt deep train --reward-from RUN --reward-from-which WHICH``).

For every finished run of ``--method`` (a preset of :mod:`rt.deep.presets`, ``rt`` by
default) in the study folder (optionally only those of ``--env`` / ``--gamma``), trains
a fresh TD3 agent with the source run's own settings (env, gamma, networks, budget, taken
from its ``config.json``) but no tweaker: from its first update the critic is paid the
source's frozen r~ as the source used it (bound, standardization, combine). The agent's
seed is the source's, or each of ``--agent-seeds``; the budget the source's, or
``--total-steps``. Folders:
``<out>/[<env>-]frozen-<which>-g<gamma>-r<source seed>-s<agent seed>[-steps<N>]``; a
finished one is skipped, a stopped one resumed, one that another process is training is
skipped. Commands of ``docs/results.md``::

    python studies/frozen_runs.py studies/results/testbed --env rt/ContinuousPuddle-v0 \\
        --gamma 0.5 --out studies/results/testbed-frozen
    python studies/frozen_runs.py studies/results/hopper-g0.97 --seeds 0 --agent-seeds 0 1 \\
        --total-steps 100000 --final-episodes 20 --out studies/results/hopper-g0.97-frozen
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rt.config import flatten
from rt.deep import runs
from rt.deep.presets import method_of
from rt.deep.train import TrainConfig, train


def plan(study: Path, method: str, env: str, gamma: float | None, seeds: list[int] | None,
         agent_seeds: list[int] | None, which: str, out: Path,
         total_steps: int | None = None, final_episodes: int | None = None
         ) -> list[TrainConfig]:
    """The frozen-r~ configs, one per (finished source run, agent seed), in folder order."""
    todo = []
    for src in sorted(p for p in study.iterdir() if (p / runs.FINAL).exists()):
        cfg = TrainConfig.from_saved(runs.read_config(src))
        if method_of(flatten(cfg)) != method or (env and cfg.env != env) or \
                (gamma is not None and cfg.gamma != gamma) or \
                (seeds is not None and cfg.seed not in seeds):
            continue
        prefix = "" if "Hopper" in cfg.env else cfg.env.split("/")[-1] + "-"
        for agent in agent_seeds if agent_seeds is not None else [cfg.seed]:
            name = f"{prefix}frozen-{which}-g{cfg.gamma:g}-r{cfg.seed}-s{agent}"
            steps = cfg.total_steps if total_steps is None else total_steps
            if steps != cfg.total_steps:
                name += f"-steps{steps}"
            todo.append(cfg.replace(tweak=False, reward_from=str(src), reward_from_which=which,
                                    seed=agent, run_dir=str(out / name), resume=False,
                                    overwrite=False, progress=False, total_steps=steps,
                                    final_episodes=cfg.run.final_episodes
                                    if final_episodes is None else final_episodes))
    return todo


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study", help="a study folder holding the source runs")
    p.add_argument("--out", required=True, help="folder of the frozen-r~ runs")
    p.add_argument("--method", default="rt", help="the source runs' method preset")
    p.add_argument("--env", default="", help="only source runs of this env")
    p.add_argument("--gamma", type=float, default=None, help="only source runs of this gamma")
    p.add_argument("--seeds", type=int, nargs="*", default=None, help="only these sources")
    p.add_argument("--agent-seeds", type=int, nargs="*", default=None,
                   help="the fresh agents' seeds (default: each source's own seed)")
    p.add_argument("--which", choices=("best", "last"), default="last",
                   help="the source's r~ of its best checkpoint or of its end")
    p.add_argument("--total-steps", type=int, default=None,
                   help="the fresh agents' budget (default: the source's; another budget "
                   "adds -steps<N> to the folder name)")
    p.add_argument("--final-episodes", type=int, default=None,
                   help="episodes of the final re-evaluation (default: the source's)")
    p.add_argument("--dry-run", action="store_true", help="print the plan only")
    args = p.parse_args(argv)
    todo = plan(Path(args.study), args.method, args.env, args.gamma, args.seeds,
                args.agent_seeds, args.which, Path(args.out), args.total_steps,
                args.final_episodes)
    if not todo:
        print(f"no finished {args.method!r} runs in {args.study} match", file=sys.stderr)
        return 1
    for cfg in todo:
        run_dir = Path(cfg.run.run_dir)
        if (run_dir / runs.FINAL).exists():
            print(f"done   {run_dir}", flush=True)
            continue
        resume = (run_dir / runs.CHECKPOINT).exists()
        print(f"{'resume' if resume else 'start '} {run_dir}  ({cfg.command(run_dir)})",
              flush=True)
        if args.dry_run:
            continue
        try:
            train(cfg.replace(resume=resume, overwrite=not resume and run_dir.exists()))
        except runs.RunFolderError as e:  # another process holds its lock
            print(f"skip   {run_dir}: {e}", flush=True)
            continue
        if (run_dir / runs.FINAL).exists():
            final = runs.read_final(run_dir / runs.FINAL)
            print(f"done   {run_dir}: last {final['last']['mean']:.1f}, best "
                  f"{final['best']['mean']:.1f}", flush=True)
        else:
            return 130  # stopped by a signal: its checkpoint is written; run again
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
