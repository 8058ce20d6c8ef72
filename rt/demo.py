"""``rt demo``: the main job — every tabular result of the paper, the figures, and the testbed.

Runs a fixed list of ``rt`` commands, prints their output, and writes it to
``<out>/report.md`` with each section headed by the exact command that regenerates it.
Figures go to ``<out>/figures/``; the continuous-testbed runs to ``<out>/runs/``.
"""

from __future__ import annotations

import contextlib
import io
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

#: The testbed study's file (its settings' one home), in a checkout of the repository.
TESTBED_STUDY = Path(__file__).resolve().parents[1] / "studies" / "testbed.toml"


@dataclass
class Config:
    out: str = field(default="results", metadata={"help": "folder for report.md and figures"})
    deep: bool = field(
        default=True, metadata={"help": "also run the continuous puddle testbed (needs torch)"}
    )


class _Tee(io.TextIOBase):
    """Write to several text streams at once (the terminal and the report buffer)."""

    def __init__(self, *streams: io.TextIOBase) -> None:
        self.streams = streams

    def write(self, s: str) -> int:
        for st in self.streams:
            st.write(s)
        return len(s)

    def flush(self) -> None:
        for st in self.streams:
            st.flush()


def sections(cfg: Config) -> list[tuple[str, list[str]]]:
    """(title, argv) of each section of the report, in order."""
    out = Path(cfg.out)
    items = [
        ("The paper's 4-state MDP: v_1 of the gamma-optimal policy",
         ["tabular", "solve", "--world", "four-state", "--gamma", "0", "0.2", "0.3", "0.4", "1"]),
        ("The critical discount of the 4-state MDP (exact)",
         ["tabular", "critical", "--world", "four-state"]),
        ("Puddle world (Sec. 5.1): v_1 of the gamma-optimal policy",
         ["tabular", "solve", "--world", "puddle", "--gamma", "0", "0.3", "0.5", "0.7", "0.72",
          "0.9", "1"]),
        ("The critical discount of puddle world (exact)",
         ["tabular", "critical", "--world", "puddle"]),
        ("The authors' puddle geometry, for comparison",
         ["tabular", "critical", "--world", "puddle-authors"]),
        ("The paper's theorems and propositions, checked on its examples",
         ["tabular", "theory"]),
        ("Does a stationary r~(s) exist? (exact LP over the model; B_min = smallest box)",
         ["tabular", "existence", "--world", "puddle"]),
        ("Algorithm 1 with a learned stationary r~(s) (the paper's Remark) in puddle world "
         "(no early stop: the learner does not know v*)",
         ["tabular", "tweak", "--world", "puddle", "--gamma", "0.3", "0.5", "0.7",
          "--n-seeds", "2", "--n-iterations", "15", "--max-cuts", "3"]),
        ("The old result, for comparison: theorem2's r~ = u / gamma^t (the planner maximizes "
         "the undiscounted sum of u; max |r~| ~ gamma^-T)",
         ["tabular", "tweak", "--world", "puddle", "--gamma", "0.3", "--param", "theorem2",
          "--n-iterations", "15", "--max-cuts", "3"]),
        ("Algorithm 1 in the chain MDP (N = 12, T = 16, step +1, goal +3), where no stationary "
         "r~ exists: stationary and time-dependent r~",
         ["tabular", "tweak", "--world", "chain", "--world-param", "N=12", "T=16",
          "step_reward=1", "goal_reward=3", "--gamma", "0.5", "--n-seeds", "2",
          "--n-iterations", "15", "--max-cuts", "3"]),
        ("Figures", ["tabular", "figures", "--out", str(out / "figures")]),
    ]
    if cfg.deep and TESTBED_STUDY.is_file():
        items.append((
            "Continuous puddle testbed, gamma = 0.5 < gamma_crit: TD3 with and without reward "
            "tweaking, seeds 0, 1, 2: three cells of the testbed study (studies/testbed.toml, "
            "whose 10-seed study with its controls and the two variants of the testbed is in "
            "docs/results.md), swept into this folder",
            ["deep", "sweep", "--study", str(TESTBED_STUDY), "--grid", "env=rt/ContinuousPuddle-v0",
             "gamma=0.5", "method=td3,rt", "--seeds", "0-2", "--out", str(out / "runs")],
        ))
    elif cfg.deep:
        print(f"[demo] skipping the testbed: its study file {TESTBED_STUDY} is not here (it "
              "comes with a checkout of the repository)")
    return items


def run(cfg: Config) -> int:
    """Run every section; returns the number of sections that failed."""
    from rt.cli import COMMANDS, main

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    report = io.StringIO()
    report.write("# rt demo report\n\nRegenerate everything with `make demo` (or `rt demo`).\n")
    failed = []
    for title, argv in sections(cfg):
        group, name = argv[0], argv[1]
        if name not in COMMANDS.get(group, {}):
            print(f"[demo] skipping '{title}': command 'rt {group} {name}' is not available")
            continue
        cmd = "rt " + " ".join(argv)
        header = f"\n## {title}\n\nCommand: `{cmd}`\n\n```\n"
        sys.stdout.write(header)
        report.write(header)
        buf = io.StringIO()
        t0 = time.perf_counter()
        tee = _Tee(sys.stdout, buf)
        try:
            with contextlib.redirect_stdout(tee):
                rc = main(argv)
        except Exception as exc:  # a failing section is reported, the others still run
            rc = 1
            buf.write(f"ERROR: {type(exc).__name__}: {exc}\n")
            print(f"ERROR: {type(exc).__name__}: {exc}")
        dt = time.perf_counter() - t0
        report.write(buf.getvalue())
        footer = f"```\n({dt:.1f} s, exit {rc})\n"
        sys.stdout.write(footer)
        report.write(footer)
        if rc:
            failed.append(cmd)
    path = out / "report.md"
    path.write_text(report.getvalue())
    print(f"\n[demo] report written to {path}")
    if failed:
        print("[demo] failed sections: " + "; ".join(failed))
    return len(failed)
