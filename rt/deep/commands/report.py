"""``rt deep report``: the paper's table and figure of a study (Tessler & Mannor, Sec. 5.2).

``rt deep report RUNS|STUDY... --out DIR`` (or ``--runs RUNS...``) reads run folders, folders
of run folders (``runs/sweep``) or study folders (``study.json`` of ``rt deep sweep``), and
``--scores FILE.csv...`` scores files (one row per run with its recorded final numbers:
``env, method, gamma, seed, best`` and optionally ``last, length, distance, steps,
last_length, last_distance``; see
:func:`rt.deep.report.read_scores`), alone or besides the folders, and writes to ``DIR``:

* ``report.md``: the final-score table per (env, method, gamma) over seeds (the paper's mean
  +- std and max of the best checkpoint's 100-episode re-evaluation, the IQM with its 95%
  bootstrap CI, the last policy's mean, episode length and distance), the probability of
  improvement of each method over ``--baseline`` per gamma, the unfinished runs, the figures;
  and the final scores in the paper's appendix layout (per env: one row per method, one
  column per gamma, decreasing; mean +- std, then max);
* ``report.csv`` (the final-score table at full precision), ``poi.csv`` (probabilities of
  improvement), ``paper_table.csv`` (the paper's layout at full precision), ``report.tex``
  (all three as booktabs tabulars);
* ``return_vs_gamma.<format>`` and ``learning_curves.<format>`` (the latter only if some run
  has evaluations: runs of a scores file have none).

Statistics: see :mod:`rt.deep.report` (IQM and probability of improvement as in rliable,
Agarwal et al. 2021; percentile bootstrap CIs over seeds with ``scipy.stats.bootstrap``).
Unfinished runs (no ``final.json``) are listed and left out of the final-score statistics;
their evaluations so far enter the learning curves. Every file names the command that
regenerates it.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from pathlib import Path

from rt.deep import report, runs

FORMATS = ("png", "pdf", "svg")


@dataclass
class Config:
    runs: tuple[str, ...] = field(default=(), metadata={
        "help": "run folders, folders of run folders, or study folders (study.json); may also "
                "be given first without --runs"})
    scores: tuple[str, ...] = field(default=(), metadata={
        "help": "scores files: CSV, one row per run, columns env, method, gamma, seed, best "
                "(the best checkpoint's re-evaluation mean) and optionally last, length, "
                "distance, steps, last_length, last_distance; '#' lines are comments"})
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
    return shlex.join(argv)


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


def run(cfg: Config) -> int:
    _check(cfg)
    records = report.collect(cfg.runs, cfg.scores)
    finished = [r for r in records if r.finished]
    inputs = ", ".join([*cfg.runs, *cfg.scores])
    if not finished:
        raise ValueError(f"no finished runs (with {runs.FINAL}) under {inputs}: "
                         f"{len(records)} run(s) found, none finished")
    methods = {r.method for r in finished}
    if cfg.baseline not in ("", "all") and cfg.baseline not in methods:
        raise ValueError(f"baseline={cfg.baseline!r} has no finished runs; methods: "
                         f"{', '.join(sorted(methods))}")
    command = command_line(cfg)
    cells = report.cell_table(records, cfg.bootstrap, cfg.seed)
    pois = report.poi_table(cells, cfg.baseline, cfg.bootstrap, cfg.seed)
    main_md, poi_md = report.markdown_tables(cells, pois)
    paper_md = report.paper_markdown(cells)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    unfinished = [r for r in records if not r.finished]
    curves_name = f"learning_curves.{cfg.format}"
    gamma_name = f"return_vs_gamma.{cfg.format}"
    from_scores = [r for r in records if r.line]
    with_curves = [r for r in records if r.steps.size]
    scores_note = ""
    if from_scores:
        steps = sorted({r.final["steps"] for r in from_scores if "steps" in r.final})
        scores_note = (
            f" {len(from_scores)} of the runs come from scores files ({', '.join(cfg.scores)}): "
            "their final numbers as recorded there (best, and last, length, distance where "
            "given), **no learning curves** (a scores file has no evaluations)"
            + (f"; environment steps per run: {', '.join(map(str, steps))}" if steps else "")
            + ".")
    few = sum(1 for c in cells if 0 < c.n < 5)
    stats_note = (
        f"Final score of a seed: its best checkpoint's mean return over the final "
        f"re-evaluation's fresh episodes (`final.json` best.mean, or a scores file's `best`). "
        f"Over seeds: mean ± std "
        f"(ddof={report.DDOF}), max; IQM = 25% trimmed mean (`rliable.metrics.aggregate_iqm`); "
        f"95% CIs: percentile bootstrap over seeds (`scipy.stats.bootstrap`, "
        f"{cfg.bootstrap} resamples, seed {cfg.seed}; rliable's stratified bootstrap with one "
        f"task per cell; Agarwal et al. 2021). Length and distance: mean episode length and "
        f"forward distance of the best checkpoint's re-evaluation (blank where final.json "
        f"or the scores file lacks them). n: finished seeds; unfinished: the cell's runs "
        f"without a final score (no final.json yet, not started, or trained with "
        f"final_episodes=0), **excluded from these statistics**."
        + (f" Few seeds: {few} of the {len([c for c in cells if c.n])} cells have fewer than "
           "5; over so few seeds the bootstrap CIs are not reliable (over 2 seeds the 95% CI "
           "of the mean or IQM is the range of the two values)." if few else ""))
    poi_note = (
        "P(X > Y): probability that a seed of X scores above a seed of Y "
        "(`rliable.metrics.probability_of_improvement`: Mann-Whitney U / (n_X n_Y)); 95% CI: "
        "percentile bootstrap resampling each method's seeds independently "
        f"(`scipy.stats.bootstrap`, {cfg.bootstrap} resamples, seed {cfg.seed}).")
    paper_note = (
        "The per-cell table's mean ± std (ddof=1) and max over finished seeds, laid out as "
        "the paper's appendix tables: per env one row per method, one column per γ "
        "(decreasing, as in the paper); `paper_table.csv` has them at full precision.")
    md = [f"<!-- regenerate with: {command} -->", "# Reward tweaking: final scores", "",
          f"Inputs: {inputs}: {len(records)} runs, {len(finished)} finished, "
          f"{len(unfinished)} unfinished, not started or without a final score (excluded from "
          "the final-score statistics)." + scores_note, "", main_md, "", stats_note, "",
          "## The paper's layout", "", paper_md, "", paper_note, "",
          "## Probability of improvement", "", poi_md if pois else "(no pairs of methods)", "",
          poi_note, ""]
    if unfinished:
        md += ["## Unfinished runs (not in the statistics above)", "",
               report.md_table(("run", "status", "env", "method", "γ", "seed", "last eval step"),
                          ([str(r.path), r.status, r.env, r.method, f"{r.gamma:g}",
                            str(r.seed), str(int(r.steps.max())) if r.steps.size else ""]
                           for r in unfinished)), ""]
    md += ["## Figures", "",
           f"![return vs gamma]({gamma_name})", "",
           f"*{gamma_name}*: final score against γ, one panel per env, one colour per method: "
           "mean over finished seeds (solid), 95% percentile-bootstrap CI of the mean (band), "
           "max over seeds (dashed); x axis 1-γ on a log scale (labelled with γ; γ = 1 drawn "
           "just right of the largest γ below 1), top axis T_eff = 1/(1-γ). "
           f"Regenerate with `{command}`.", ""]
    if with_curves:
        md += [f"![learning curves]({curves_name})", "",
               f"*{curves_name}*: evaluation return against env steps per (env, γ), mean over "
               "seeds (unfinished runs included) and the 95% percentile-bootstrap CI of the "
               f"mean ({cfg.curve_bootstrap} resamples). Steps: the union of the seeds' "
               "evaluation steps that at least half of the seeds reach; at each, the mean over "
               "the seeds that reached it (each linearly interpolated between its own "
               "evaluations, never extrapolated), so n drops where unfinished runs stop."
               + (" Runs from scores files are not in it (no evaluations)."
                  if from_scores else "")
               + f" Regenerate with `{command}`.", ""]
    else:
        md += [f"No learning curves ({curves_name} not written): no input run has "
               "evaluations (runs from scores files carry their final numbers only).", ""]
    written = []
    for name, text in (("report.md", "\n".join(md)),
                       ("report.csv", report.csv_text(cells, command)),
                       ("poi.csv", report.poi_csv_text(pois, command)),
                       ("paper_table.csv", report.paper_csv_text(cells, command)),
                       ("report.tex", report.latex_text(cells, pois, command))):
        written.append(runs.write_text_atomic(out / name, text))
    import matplotlib.pyplot as plt

    figures = [(gamma_name, lambda: report.plot_return_vs_gamma(cells))]
    if with_curves:
        figures.append((curves_name, lambda: report.plot_learning_curves(
            records, cfg.curve_bootstrap, cfg.seed)))
    for name, draw in figures:
        fig = draw()
        fig.savefig(out / name, format=cfg.format, dpi=120,
                    metadata=_figure_metadata(cfg.format, command))
        plt.close(fig)
        written.append(out / name)
    print(main_md)
    print()
    print(poi_md if pois else "(no pairs of methods for a probability of improvement)")
    print()
    print(paper_md)
    if from_scores:
        print(f"\n{len(from_scores)} run(s) from scores files: final numbers only, no learning "
              "curves" + ("" if with_curves else f" ({curves_name} not written)"))
    if unfinished:
        # each with its status: a run trained with final_episodes=0 ("no final score") is
        # finished, not unfinished
        print(f"\n{len(unfinished)} run(s) without a final score excluded from the final "
              "scores: " + ", ".join(f"{r.path.name} ({r.status})" for r in unfinished))
    for line in report.mixed_precision(records):
        print(f"\nwarning: {line}")
    print()
    for p in written:
        print(f"wrote {p}")
    return 0


def _figure_metadata(fmt: str, command: str) -> dict[str, str]:
    """The regenerating command inside the figure file too (PNG text chunk, PDF / SVG)."""
    key = {"png": "Description", "pdf": "Subject", "svg": "Description"}[fmt]
    return {key: f"regenerate with: {command}"}
