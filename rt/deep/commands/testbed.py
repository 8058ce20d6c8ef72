"""``rt deep testbed``: TD3 with a small gamma on the continuous puddle, with and without r~.

gamma = 0.5 is below the testbed's gamma_crit = 1/sqrt(2) (see :mod:`rt.deep.envs`): the
gamma-optimal policy enters the puddle and stays there (total -50); the optimal total is -4.5.
For each seed it trains plain finite-horizon TD3 and TD3 with reward tweaking, and prints the
final re-evaluation of the last policy and of the best checkpoint (the env is deterministic,
so the episodes of a deterministic policy are identical) and the wall time. Small networks
(64-64 TD3, 64-64 tweaker, 64 segments of up to 50 states): one run takes 1-3 minutes on one
core. Results for seeds 0-4 are in ``docs/results.md``.

``--env`` picks one of the three continuous puddles (:data:`rt.deep.envs.PUDDLE_IDS`): the
base (the goal ends the episode), ``rt/ContinuousPuddleAbsorbing-v0`` (every episode has
length T, so length says nothing) and ``rt/ContinuousPuddleTrap-v0`` (a terminal trap: short
episodes are the best and the worst). The base's run folders are ``<out>/g<gamma>-<tweak|
no-tweak>-s<seed>`` as before; a variant's carry its name as a prefix (``<out>/trap-g0.5-
tweak-s0``). After the per-seed table, one summary line per agent over the seeds: the mean,
min and max of the best checkpoint's final return and the seeds whose best policy beats
puddle-staying (return > -50: only an episode that reaches the goal can, since every other
episode pays <= -0.5 for each of its 100 steps or ends in the trap at <= -60), then the same
of the last policy (the best checkpoint can be an early evaluation that the agent later
unlearns, ``docs/results.md``). The same numbers go to
``<out>/summary-<base|absorbing|trap>-g<gamma>.json``.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from rt.deep.envs import (
    PUDDLE_ABSORBING_ID,
    PUDDLE_ID,
    PUDDLE_IDS,
    PUDDLE_TOTALS,
    PUDDLE_TRAP_ID,
)

#: The testbed settings shared by every run (see the module docstring).
SETTINGS = dict(total_steps=20_000, start_steps=2000, eval_every=2000, eval_episodes=1,
                final_episodes=5, hidden=(64, 64), batch_size=128, tweak_hidden=(64, 64),
                tweak_segments=64, tweak_max_len=50, tweak_pairs=1024, tweak_warmup=4000,
                checkpoint_every=100_000)

#: Run-folder prefix per env id ("" keeps the base's folder names of earlier versions).
ENV_PREFIX: dict[str, str] = {PUDDLE_ID: "", PUDDLE_ABSORBING_ID: "absorbing",
                              PUDDLE_TRAP_ID: "trap"}
AGENTS: tuple[tuple[bool, str], ...] = ((False, "TD3"), (True, "TD3 + tweaking"))


@dataclass
class Config:
    seeds: tuple[int, ...] = field(default=(0,), metadata={"help": "seeds to run"})
    gamma: float = field(default=0.5, metadata={"help": "discount of the agent"})
    total_steps: int = field(default=20_000, metadata={"help": "environment steps per run"})
    out: str = field(default="runs/puddle-testbed", metadata={"help": "folder for the run folders"})
    progress: bool = field(default=False, metadata={"help": "show a progress bar per run"})
    env: str = field(default=PUDDLE_ID, metadata={
        "help": "which continuous puddle: the base, the absorbing goal or the terminal trap",
        "choices": PUDDLE_IDS})


def check_env_id(env: str) -> str:
    """Return ``env`` if it is one of :data:`rt.deep.envs.PUDDLE_IDS`, else ``ValueError``."""
    if env not in PUDDLE_IDS:
        raise ValueError(f"env={env!r}, expected one of {PUDDLE_IDS}")
    return env


def header(env: str, gamma: float) -> str:
    """The first line: the env, gamma and its documented totals (:data:`PUDDLE_TOTALS`)."""
    totals = PUDDLE_TOTALS[check_env_id(env)]
    name = {PUDDLE_ID: "continuous puddle", PUDDLE_ABSORBING_ID: "continuous puddle "
            "(absorbing goal)", PUDDLE_TRAP_ID: "continuous puddle (terminal trap)"}[env]
    extra = f", trap at once {totals['trap']:g}" if "trap" in totals else ""
    return (f"{name}, gamma = {gamma}: optimal total {totals['optimal']:g}, puddle-staying "
            f"{totals['puddle']:g}{extra}")


def summarize(returns: dict[str, dict[str, list[float]]], env: str = PUDDLE_ID
              ) -> dict[str, dict[str, dict[str, float]]]:
    """Per agent and per policy (``"best"``, ``"last"``): statistics over the seeds.

    Parameters
    ----------
    returns : agent label -> ``{"best": [...], "last": [...]}``, the final mean return of the
        best checkpoint / of the last policy, one per seed.
    env : the env id (its puddle-staying total is the goal threshold).

    Returns
    -------
    ``{label: {"best": stats, "last": stats}}`` with ``stats``: ``seeds``, ``mean``, ``min``,
    ``max``, ``goal_seeds`` and ``goal_fraction``, the number / fraction of seeds whose return
    exceeds puddle-staying's (-50), which only a goal-reaching episode can (module
    docstring). ``ValueError`` for an agent without returns.
    """
    puddle = PUDDLE_TOTALS[check_env_id(env)]["puddle"]
    out: dict[str, dict[str, dict[str, float]]] = {}
    for label, per_kind in returns.items():
        out[label] = {}
        for kind in ("best", "last"):
            values = list(per_kind.get(kind, []))
            if len(values) == 0:
                raise ValueError(f"returns[{label!r}][{kind!r}]={values}, expected one return "
                                 "per seed")
            goal = sum(v > puddle for v in values)
            out[label][kind] = {"seeds": len(values), "mean": sum(values) / len(values),
                                "min": min(values), "max": max(values), "goal_seeds": goal,
                                "goal_fraction": goal / len(values)}
    return out


def summary_lines(summary: dict[str, dict[str, dict[str, float]]]) -> list[str]:
    """One line per agent of :func:`summarize`'s dict: mean [min, max] and the seeds that
    reach the goal, of the best checkpoint, then of the last policy."""
    def part(s: dict[str, float]) -> str:
        return (f"{s['mean']:>7.2f} [{s['min']:.2f}, {s['max']:.2f}] goal "
                f"{s['goal_seeds']}/{s['seeds']}")

    return [f"over {agent['best']['seeds']} seed(s): {label:<16} best {part(agent['best'])}"
            f" | last {part(agent['last'])}" for label, agent in summary.items()]


def run_dir_of(cfg: Config, tweak: bool, seed: int) -> Path:
    """The run folder of one (agent, seed): ``<out>/[<prefix>-]g<gamma>-<tweak>-s<seed>``."""
    from rt.deep import runs

    return Path(cfg.out) / runs.run_name(cfg.gamma, tweak, seed,
                                         prefix=ENV_PREFIX[check_env_id(cfg.env)])


def run(cfg: Config) -> int:
    """Train both agents per seed and print their totals and the summary; returns 0."""
    check_env_id(cfg.env)
    if len(cfg.seeds) == 0:
        raise ValueError(f"seeds={cfg.seeds!r}, expected at least one seed")
    import torch

    from rt.deep import runs
    from rt.deep.train import TrainConfig, finished, train

    torch.set_num_threads(1)
    print(header(cfg.env, cfg.gamma))
    print(f"{'seed':>4} {'agent':<16} {'last':>8} {'best':>8} {'wall (s)':>9}")
    returns: dict[str, dict[str, list[float]]] = {label: {"best": [], "last": []}
                                                  for _, label in AGENTS}
    for seed in cfg.seeds:
        for tweak, label in AGENTS:
            run_dir = run_dir_of(cfg, tweak, seed)
            t0 = time.perf_counter()
            if not finished(run_dir):  # a finished run is reported, an unfinished one redone
                shutil.rmtree(run_dir, ignore_errors=True)
                tc = TrainConfig.flat(**{**SETTINGS, "total_steps": cfg.total_steps},
                                      env=cfg.env, gamma=cfg.gamma, seed=seed, tweak=tweak,
                                      run_dir=str(run_dir), progress=cfg.progress,
                                      device="cpu")  # tiny networks: a GPU would not pay
                train(tc)
                if not finished(run_dir):  # stopped by a signal: checkpointed, say so
                    return 0
            wall = time.perf_counter() - t0
            final = runs.read_final(run_dir / runs.FINAL)
            for kind in ("best", "last"):
                returns[label][kind].append(float(final[kind]["mean"]))
            print(f"{seed:>4} {label:<16} {final['last']['mean']:>8.2f} "
                  f"{final['best']['mean']:>8.2f} {wall:>9.0f}", flush=True)
    summary = summarize(returns, cfg.env)
    for line in summary_lines(summary):
        print(line)
    prefix = ENV_PREFIX[cfg.env] or "base"
    path = Path(cfg.out) / f"summary-{prefix}-g{float(cfg.gamma)!r}.json"
    path.write_text(json.dumps({"env": cfg.env, "gamma": cfg.gamma, "seeds": list(cfg.seeds),
                                "returns": returns, "summary": summary}, indent=1) + "\n")
    return 0
