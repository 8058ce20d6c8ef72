"""``rt deep report``: the paper's table and figure of a study (Tessler & Mannor, Sec. 5.2).

``rt deep report RUNS|STUDY... --out DIR`` (or ``--runs RUNS...``) reads run folders, folders
of run folders (``runs/sweep``) or study folders (``study.json`` of ``rt deep sweep``), and
``--scores FILE.csv...`` scores files (one row per run with its recorded final numbers:
``env, method, gamma, seed, last`` and optionally ``best, length, distance, steps,
best_length, best_distance``; see :func:`rt.deep.records.read_scores`), alone or besides the
folders, and writes to ``DIR`` (:func:`rt.deep.report.write_report`):

* ``report.md``: the final-score table per (env, method, gamma) over seeds of the last
  policy, the headline (mean +- std, the IQM with its 95% bootstrap CI, max, episode length
  and distance of its 100-episode re-evaluation), the same of the best checkpoint (the
  paper's metric; optimistic: the max over evaluations), the probability of improvement of
  each method over ``--baseline`` per gamma, the unfinished runs, the figures; and the final
  scores in the paper's appendix layout (per env: one row per method, one column per gamma,
  decreasing; mean +- std, then max);
* ``report.csv`` (the final-score tables at full precision), ``poi.csv`` (probabilities of
  improvement), ``paper_table.csv`` (the paper's layout at full precision), ``report.tex``
  (all of them as booktabs tabulars);
* ``return_vs_gamma.<format>`` (only where an env has at least 2 gammas),
  ``learning_curves.<format>`` (IQM curves; only if some run has evaluations: runs of a
  scores file have none) and ``performance_profiles.<format>``.

``--at-step S``: an interim report of runs that go on (:func:`rt.deep.records.at_step`):
every run with a periodic evaluation at step S, finished or not, is scored by it (the
policy of step S over ``eval_episodes`` episodes stands for the last policy) and by its best
evaluation up to S (for the best checkpoint; optimistic, not re-evaluated); the curves stop
at S, and runs without an evaluation at S are listed, not scored.

Statistics: see :mod:`rt.deep.stats` (IQM, probability of improvement and performance
profiles as in rliable, Agarwal et al. 2021; percentile bootstrap CIs over seeds with
``scipy.stats.bootstrap``). Unfinished runs (no ``final.json``) are listed and left out of the
final-score statistics; their evaluations so far enter the learning curves. Every file names
the command that regenerates it.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field

from rt.deep import records, report, runs
from rt.deep.figures import FORMATS


@dataclass
class Config:
    runs: tuple[str, ...] = field(default=(), metadata={
        "help": "run folders, folders of run folders, or study folders (study.json); may also "
                "be given first without --runs"})
    scores: tuple[str, ...] = field(default=(), metadata={
        "help": "scores files: CSV, one row per run, columns env, method, gamma, seed, last "
                "(the last policy's re-evaluation mean, the headline) and optionally best (the "
                "best checkpoint's), length, distance, steps, best_length, best_distance; '#' "
                "lines are comments"})
    out: str = field(default="", metadata={"help": "folder to write the report to"})
    format: str = field(default="png", metadata={"help": "figure format", "choices": FORMATS})
    bootstrap: int = field(default=50_000, metadata={
        "help": "bootstrap resamples of the CIs (rliable's suggestion: 50,000)"})
    curve_bootstrap: int = field(default=2_000, metadata={
        "help": "bootstrap resamples of the learning-curve bands (one CI per step)"})
    seed: int = field(default=0, metadata={"help": "seed of the bootstrap"})
    baseline: str = field(default="", metadata={
        "help": "method the others are compared to ('' = td3 if present, else every pair; "
                "'all' = every pair)"})
    reference: str = field(default="", metadata={
        "help": "METHOD@GAMMA, e.g. td3@0.9999: that cell is a reference line across the "
                "return-vs-gamma figure (what the long horizon earns), not a point of it"})
    at_step: int = field(default=0, metadata={
        "help": "an interim report at this env step (0: off): every run, finished or not, "
                "scored by its periodic evaluation there (the last policy) and its best "
                "evaluation up to it (optimistic); runs without one are left out"})


def expand_argv(argv: list[str]) -> list[str]:
    """``rt deep report A B --out D`` -> ``rt deep report --runs A B --out D``: folders typed
    right after the command are the ``--runs``."""
    head, rest = argv[:2], argv[2:]
    k = 0
    while k < len(rest) and not rest[k].startswith("-"):
        k += 1
    return head + (["--runs", *rest[:k]] if k else []) + rest[k:]


def command_line(cfg: Config) -> str:
    """The ``rt deep report`` command that regenerates the report of ``cfg``."""
    argv = ["rt", "deep", "report", *cfg.runs]
    if cfg.scores:
        argv += ["--scores", *cfg.scores]
    argv += ["--out", cfg.out, "--format", cfg.format,
            "--bootstrap", str(cfg.bootstrap), "--curve-bootstrap", str(cfg.curve_bootstrap),
            "--seed", str(cfg.seed)]
    if cfg.baseline:
        argv += ["--baseline", cfg.baseline]
    if cfg.reference:
        argv += ["--reference", cfg.reference]
    if cfg.at_step:
        argv += ["--at-step", str(cfg.at_step)]
    return shlex.join(argv)


def parse_reference(text: str) -> tuple[str, float] | None:
    """``"td3@0.9999"`` -> ``("td3", 0.9999)``; ``""`` -> None; ``ValueError`` naming
    ``reference`` for anything else."""
    if not text:
        return None
    method, at, gamma = text.rpartition("@")
    try:
        g = float(gamma)
    except ValueError:
        g = float("nan")
    if not at or not method or not 0 <= g <= 1:
        raise ValueError(f"reference={text!r}, expected METHOD@GAMMA with GAMMA in [0, 1], "
                         "e.g. td3@0.9999")
    return method, g


def _check(cfg: Config) -> None:
    if not cfg.runs and not cfg.scores:
        raise ValueError("runs and scores are empty: pass run or study folders or --scores "
                         "FILE.csv, e.g. rt deep report runs/sweep --out results/report")
    if not cfg.out:
        raise ValueError("out is empty: pass --out DIR, the folder to write the report to")
    if cfg.format not in FORMATS:
        raise ValueError(f"format={cfg.format!r}, expected one of {', '.join(FORMATS)}")
    for name in ("bootstrap", "curve_bootstrap"):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 100:
            raise ValueError(f"{name}={v!r}, expected an integer >= 100")
    if isinstance(cfg.seed, bool) or not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise ValueError(f"seed={cfg.seed!r}, expected an integer >= 0")
    parse_reference(cfg.reference)
    if isinstance(cfg.at_step, bool) or not isinstance(cfg.at_step, int) or cfg.at_step < 0:
        raise ValueError(f"at_step={cfg.at_step!r}, expected an integer >= 0 (0: off)")


def run(cfg: Config) -> int:
    _check(cfg)
    found = records.collect(cfg.runs, cfg.scores)
    if cfg.at_step:
        found = records.at_step(found, cfg.at_step)
    finished = [r for r in found if r.finished]
    inputs = ", ".join([*cfg.runs, *cfg.scores])
    if not finished and cfg.at_step:
        raise ValueError(f"no run under {inputs} has an evaluation at step {cfg.at_step} "
                         f"(at_step): {len(found)} run(s) found")
    if not finished:
        raise ValueError(f"no finished runs (with {runs.FINAL}) under {inputs}: "
                         f"{len(found)} run(s) found, none finished")
    methods = {r.method for r in finished}
    if cfg.baseline not in ("", "all") and cfg.baseline not in methods:
        raise ValueError(f"baseline={cfg.baseline!r} has no finished runs; methods: "
                         f"{', '.join(sorted(methods))}")
    reference = parse_reference(cfg.reference)
    if reference and not any((r.method, r.gamma) == reference for r in finished):
        raise ValueError(f"reference={cfg.reference!r} has no finished runs; cells: "
                         + ", ".join(sorted({f"{r.method}@{r.gamma:g}" for r in finished})))
    settings = report.Settings(bootstrap=cfg.bootstrap, curve_bootstrap=cfg.curve_bootstrap,
                               seed=cfg.seed, baseline=cfg.baseline, format=cfg.format,
                               command=command_line(cfg), inputs=inputs, scores=cfg.scores,
                               reference=reference, at_step=cfg.at_step)
    _, text = report.write_report(found, cfg.out, settings)
    print(text)
    return 0
