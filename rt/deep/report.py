"""The report of a study: records -> statistics -> tables -> figures -> files.

The orchestration behind ``rt deep report`` (:mod:`rt.deep.commands.report`) and the study
scripts' outputs; each stage has its own module:

* :mod:`rt.deep.records` reads the run folders, study folders and scores files;
* :mod:`rt.deep.stats` computes the statistics over seeds (IQM, bootstrap CIs, probability
  of improvement, performance profiles, IQM curves; rliable's, Agarwal et al. 2021);
* :mod:`rt.deep.tables` formats the tables (Markdown, CSV, LaTeX, the paper's layout);
* :mod:`rt.deep.figures` draws the figures.

:func:`write_report` writes the files of ``rt deep report`` (``report.md``, ``report.csv``,
``poi.csv``, ``paper_table.csv``, ``report.tex`` and the figures) and returns what the
command prints; :func:`publish` prints a study script's Markdown and writes it with its
figure.

The headline of every table and figure is the last policy's final score (``final.json``
``last``); the best checkpoint's is secondary and labelled optimistic
(:data:`rt.deep.tables.BEST_LABEL`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rt.deep import atomic, figures, stats, tables
from rt.deep.records import RunRecord, mixed_precision

__all__ = ["Settings", "write_report", "publish"]


@dataclass(frozen=True)
class Settings:
    """What a report is computed with and how it is written.

    Attributes
    ----------
    bootstrap : resamples of the final scores' CIs.
    curve_bootstrap : resamples of the bands of the learning curves and performance profiles
        (one CI per step or threshold).
    seed : seed of every bootstrap.
    baseline : the method the others are compared to (``""``: td3 if present; ``"all"``).
    format : figure format (:data:`rt.deep.figures.FORMATS`).
    command : the command that regenerates the report (first line of every file).
    inputs : the inputs as the report names them.
    scores : the scores files among them.
    reference : ``(method, gamma)`` drawn as a line in the return-vs-gamma figure
        (:func:`rt.deep.figures.plot_return_vs_gamma`), or None.
    at_step : the env step of an interim report (:func:`rt.deep.records.at_step`: the
        records were read there), 0 for the runs' final scores.
    """

    bootstrap: int = 50_000
    curve_bootstrap: int = 2_000
    seed: int = 0
    baseline: str = ""
    format: str = "png"
    command: str = ""
    inputs: str = ""
    scores: tuple[str, ...] = ()
    reference: tuple[str, float] | None = None
    at_step: int = 0


def _notes(cells: Sequence[stats.Cell], s: Settings) -> dict[str, str]:
    """The paragraphs under the tables."""
    few = sum(1 for c in cells if 0 < c.n < 5)
    ci = (f"95% CIs: percentile bootstrap over seeds (`scipy.stats.bootstrap`, {s.bootstrap} "
          f"resamples, seed {s.seed}; rliable's stratified bootstrap with one task per cell; "
          "Agarwal et al. 2021)")
    if s.at_step:
        what = (f"Score of a seed: the mean return of its periodic evaluation at step "
                f"{s.at_step}, the policy of that step (an interim report, see above): not "
                "one chosen by its evaluations")
        where = "of that evaluation"
        n = (f"seeds with an evaluation at step {s.at_step}; unfinished: the cell's runs "
             "without one")
    else:
        what = ("Final score of a seed: its **last policy**'s mean return over the final "
                "re-evaluation's fresh episodes (`final.json` last.mean, or a scores file's "
                "`last`), the headline: as rliable recommends, the policy training ended with, "
                "not one chosen by its evaluations")
        where = ("of the last policy's re-evaluation (blank where final.json or the scores "
                 "file lacks them)")
        n = ("finished seeds; unfinished: the cell's runs without a final score (no "
             "final.json yet, not started, or trained with final_episodes=0)")
    return {
        "last": (
            f"{what}. Over seeds: mean ± std (ddof={stats.DDOF}), max; "
            f"IQM = 25% trimmed mean (`rliable.metrics.aggregate_iqm`); {ci}. Length and "
            f"distance: mean episode length and forward distance {where}. n: {n}, "
            "**excluded from these statistics**."
            + (f" Few seeds: {few} of the {len([c for c in cells if c.n])} cells have fewer "
               "than 5; over so few seeds the bootstrap CIs are not reliable (over 2 seeds the "
               "95% CI of the mean or IQM is the range of the two values)." if few else "")),
        "best": (
            (f"The {tables.BEST_LABEL}, here: the periodic evaluation with the highest "
             f"return up to step {s.at_step}, not re-evaluated (more optimistic than a "
             "re-evaluated best checkpoint: the max over the noisy evaluations, scored by "
             "the evaluation that chose it). Same statistics as above.")
            if s.at_step else
            (f"The {tables.BEST_LABEL}: the checkpoint of the periodic evaluation with the "
             "highest return, re-evaluated over the same number of fresh episodes "
             "(`final.json` best.mean, or a scores file's `best`; blank where a scores file "
             "lacks it), the paper's metric. It is optimistic: the checkpoint is chosen as the "
             "max over the noisy evaluations. Same statistics as above.")),
        "paper": (
            "The per-cell tables' mean ± std (ddof=1) and max over finished seeds, laid out as "
            "the paper's appendix tables: per env one row per method, one column per γ "
            "(decreasing, as in the paper); the last policy first, then the best checkpoint "
            "(optimistic; the paper's tables report this one); `paper_table.csv` has them at "
            "full precision."),
        "poi": (
            "P(X > Y): probability that a seed of X scores above a seed of Y, on the last "
            "policies' scores (`rliable.metrics.probability_of_improvement`: Mann-Whitney U / "
            "(n_X n_Y)); 95% CI: percentile bootstrap resampling each method's seeds "
            f"independently (`scipy.stats.bootstrap`, {s.bootstrap} resamples, seed "
            f"{s.seed})."),
    }


#: The figures of a report (each written as ``<name>.<Settings.format>``).
FIGURES = ("return_vs_gamma", "learning_curves", "performance_profiles")


def write_report(records: Sequence[RunRecord], out: str | Path, s: Settings
                 ) -> tuple[list[Path], str]:
    """Compute and write the report of ``records`` into ``out``.

    Files: ``report.md`` (the tables, notes and figures), ``report.csv``, ``poi.csv``,
    ``paper_table.csv``, ``report.tex`` (:mod:`rt.deep.tables`) and the figures
    ``return_vs_gamma.<format>`` (only where an env has at least 2 gammas),
    ``learning_curves.<format>`` (only if some run has evaluations: runs of a scores file
    have none) and ``performance_profiles.<format>`` (:mod:`rt.deep.figures`). Every file
    names :attr:`Settings.command`.

    Returns
    -------
    (written, text)
        The files written, and the text the command prints (the tables, the runs left out,
        the warnings of :func:`rt.deep.records.mixed_precision`).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    command = s.command
    cells = stats.cell_table(records, s.bootstrap, s.seed)
    pois = stats.poi_table(cells, s.baseline, s.bootstrap, s.seed)
    main_md, best_md, poi_md = tables.markdown_tables(cells, pois)
    paper_md = tables.paper_markdown(cells)
    with_curves = any(len(r.evals) for r in records)
    name = {k: f"{k}.{s.format}" for k in FIGURES}
    color = figures.colors({r.method for r in records})  # one colour per method, every figure
    gamma_fig = figures.plot_return_vs_gamma(cells, color, s.reference)
    md = _tables_md(records, cells, s, main_md, best_md, paper_md,
                    poi_md if pois else "(no pairs of methods)")
    md += _figures_md(records, cells, s, name, gamma_fig is not None, with_curves)
    written = []
    for fname, text in (("report.md", "\n".join(md)),
                        ("report.csv", tables.csv_text(cells, command)),
                        ("poi.csv", tables.poi_csv_text(pois, command)),
                        ("paper_table.csv", tables.paper_csv_text(cells, command)),
                        ("report.tex", tables.latex_text(cells, pois, command))):
        written.append(atomic.write_text_atomic(out / fname, text))
    draws: list[tuple[str, Callable[[], Any]]] = []
    if gamma_fig is not None:
        draws.append((name["return_vs_gamma"], lambda: gamma_fig))
    if with_curves:
        draws.append((name["learning_curves"], lambda: figures.plot_learning_curves(
            records, s.curve_bootstrap, s.seed, color=color)))
    draws.append((name["performance_profiles"], lambda: figures.plot_performance_profiles(
        cells, s.curve_bootstrap, s.seed, color)))
    for fname, draw in draws:
        written.append(figures.save(draw(), out / fname, command, s.format))
    shown = [main_md, "", f"{tables.BEST_LABEL}:", best_md, "",
             poi_md if pois else "(no pairs of methods for a probability of improvement)", "",
             paper_md]
    shown += _left_out(records, name, gamma_fig is not None, with_curves)
    shown += ["", *(f"wrote {p}" for p in written)]
    return written, "\n".join(shown)


def _scores_note(from_scores: Sequence[RunRecord], s: Settings) -> str:
    """The sentence of ``report.md``'s inputs line on the runs read from scores files."""
    if not from_scores:
        return ""
    steps = sorted({r.final["steps"] for r in from_scores if "steps" in r.final})
    return (f" {len(from_scores)} of the runs come from scores files ({', '.join(s.scores)}): "
            "their final numbers as recorded there (last, and best, length, distance where "
            "given), **no learning curves** (a scores file has no evaluations)"
            + (f"; environment steps per run: {', '.join(map(str, steps))}" if steps else "")
            + ".")


def _at_step_note(step: int, finished: Sequence[RunRecord]) -> str:
    """The paragraph of an interim report (``--at-step``) on what its scores are."""
    episodes = sorted({int(r.final["last"]["episodes"]) for r in finished
                       if "episodes" in r.final["last"]})
    return (f"**An interim report, read at env step {step}** (`--at-step`, "
            "`rt.deep.records.at_step`): \"finished\" here means that a run has a periodic "
            f"evaluation at step {step} ({len(finished)} runs), whether or not its training "
            f"has ended. Its **last policy** below is the policy of step {step}, scored by "
            "that evaluation (its `eval_episodes` deterministic episodes: "
            f"{', '.join(map(str, episodes)) or 'unknown'}), not by the "
            "final re-evaluation (`final.json`); its **best checkpoint** is its best periodic "
            f"evaluation up to step {step}, more optimistic still (the max over evaluations, "
            "not re-evaluated on fresh episodes). The learning curves stop at step "
            f"{step}. The runs without an evaluation at step {step} are listed as "
            f"\"no evaluation at {step}\".")


def _tables_md(records: Sequence[RunRecord], cells: Sequence[stats.Cell], s: Settings,
               main_md: str, best_md: str, paper_md: str, poi_md: str) -> list[str]:
    """``report.md`` up to its figures: the inputs, the tables with their notes and the
    unfinished runs."""
    notes = _notes(cells, s)
    finished = [r for r in records if r.finished]
    unfinished = [r for r in records if not r.finished]
    md = [f"<!-- regenerate with: {s.command} -->",
          f"# Reward tweaking: scores at step {s.at_step} (interim)" if s.at_step else
          "# Reward tweaking: final scores", "",
          f"Inputs: {s.inputs}: {len(records)} runs, {len(finished)} finished, "
          f"{len(unfinished)} unfinished, not started or without a final score (excluded from "
          "the final-score statistics)." + _scores_note([r for r in records if r.line], s), "",
          *([_at_step_note(s.at_step, finished), ""] if s.at_step else []),
          "## The last policy (the headline)", "", main_md, "", notes["last"], "",
          f"## The {tables.BEST_LABEL}", "", best_md, "", notes["best"], "",
          "## The paper's layout", "", paper_md, "", notes["paper"], "",
          "## Probability of improvement (last policies)", "", poi_md, "", notes["poi"], ""]
    if unfinished:
        md += ["## Unfinished runs (not in the statistics above)", "",
               tables.md_table(("run", "status", "env", "method", "γ", "seed", "last eval step"),
                               ([str(r.path), r.status, r.env, r.method, f"{r.gamma:g}",
                                 str(r.seed), str(int(r.steps.max())) if r.steps.size else ""]
                                for r in unfinished)), ""]
    return md


def _figures_md(records: Sequence[RunRecord], cells: Sequence[stats.Cell], s: Settings,
                name: dict[str, str], gamma_fig: bool, with_curves: bool) -> list[str]:
    """``report.md``'s figures section: each figure (``name``: their file names) with its
    caption, or why it was not written."""
    command, from_scores = s.command, any(r.line for r in records)
    md = ["## Figures", ""]
    if gamma_fig:
        md += [f"![return vs gamma]({name['return_vs_gamma']})", "",
               f"*{name['return_vs_gamma']}*: the last policy's final score against γ, one "
               "panel per env with at least 2 γ (or 1 and the reference cell), one colour "
               "per method: mean over finished seeds (solid) and its 95% "
               "percentile-bootstrap CI (band), the mean of the "
               "best checkpoint (dashed; optimistic); x axis 1-γ on a log scale (labelled "
               "with γ; γ = 1 drawn just right of the largest γ below 1), top axis "
               f"T_eff = 1/(1-γ)"
               + (f"; {s.reference[0]} at γ = {s.reference[1]:g} is the reference line "
                  "(dash-dot; band: its 95% CI), not a point of the γ axis"
                  if s.reference else "")
               + f". Regenerate with `{command}`.", ""]
    else:
        md += [f"No return-vs-γ figure ({name['return_vs_gamma']} not written): every env "
               "has one γ.", ""]
    if with_curves:
        md += [f"![learning curves]({name['learning_curves']})", "",
               f"*{name['learning_curves']}*: evaluation return against env steps per (env, "
               "γ): the IQM over seeds at each evaluation step (unfinished runs included) and "
               f"its 95% percentile-bootstrap CI ({s.curve_bootstrap} resamples; rliable's "
               "sample-efficiency curve). Steps: the union of the seeds' evaluation steps "
               "that at least half of the seeds reach; at each, the IQM over the seeds that "
               "reached it (each linearly interpolated between its own evaluations, never "
               "extrapolated), so n drops where unfinished runs stop (\"up to n seeds\")."
               + (" Runs from scores files are not in it (no evaluations)."
                  if from_scores else "")
               + f" Regenerate with `{command}`.", ""]
    else:
        md += [f"No learning curves ({name['learning_curves']} not written): no input run "
               "has evaluations (runs from scores files carry their final numbers only).", ""]
    norm = sorted({c.env for c in cells if c.n and figures.normalization(c.env)})
    md += [f"![performance profiles]({name['performance_profiles']})", "",
           f"*{name['performance_profiles']}*: performance profiles of the last policies, one "
           "panel per (env, γ): the fraction of a method's runs whose final score is above "
           f"each threshold τ, with its 95% percentile-bootstrap CI over runs "
           f"({s.curve_bootstrap} resamples; rliable's score distributions, Agarwal et al. "
           "2021). "
           + (f"Scores of {', '.join(norm)} are normalized between puddle-staying (0) and the "
              "optimum (1), the envs' exact totals (`rt.deep.envs.PUDDLE_TOTALS`); "
              if norm else "")
           + ("other envs' are raw returns. " if len(norm) < len({c.env for c in cells if c.n})
              else "")
           + f"Regenerate with `{command}`.", ""]
    return md


def _left_out(records: Sequence[RunRecord], name: dict[str, str], gamma_fig: bool,
              with_curves: bool) -> list[str]:
    """The lines of the printed text after the tables: what the report could not show (runs
    of scores files, a missing figure, runs without a final score) and the warnings of
    :func:`rt.deep.records.mixed_precision`."""
    from_scores = [r for r in records if r.line]
    unfinished = [r for r in records if not r.finished]
    shown = []
    if from_scores:
        shown.append(f"\n{len(from_scores)} run(s) from scores files: final numbers only, no "
                     "learning curves"
                     + ("" if with_curves else f" ({name['learning_curves']} not written)"))
    if not gamma_fig:
        shown.append(f"\nno {name['return_vs_gamma']}: every env has one gamma")
    if unfinished:
        # each with its status: a run trained with final_episodes=0 ("no final score") is
        # finished, not unfinished
        shown.append(f"\n{len(unfinished)} run(s) without a final score excluded from the "
                     "final scores: " + ", ".join(f"{r.path.name} ({r.status})"
                                                 for r in unfinished))
    shown += [f"\nwarning: {line}" for line in mixed_precision(records)]
    return shown


def publish(parts: Sequence[str], *, command: str, warnings: Sequence[str] = (),
            out: str | Path = "", stem: str = "", figure: Callable[[], Any] | None = None
            ) -> str:
    """Print a study script's Markdown and, with ``out``, write it and its figure.

    The text is ``<!-- regenerate with: <command> -->``, a ``> warning: <line>`` per
    warning and the ``parts``, separated by blank lines. With ``out``: ``out/<stem>.md``
    (the text) and ``out/<stem>.png`` (``figure()``, :func:`rt.deep.figures.save` with the
    command in its metadata), and a line on stderr naming them. Returns the text.
    """
    text = "\n\n".join([f"<!-- regenerate with: {command} -->",
                        *(f"> warning: {line}" for line in warnings), *parts]) + "\n"
    print(text)
    if out:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        md, png = out / f"{stem}.md", out / f"{stem}.png"
        md.write_text(text)
        if figure is not None:
            figures.save(figure(), png, command, dpi=110)
        print(f"wrote {md}" + (f" and {png}" if figure is not None else ""), file=sys.stderr)
    return text
