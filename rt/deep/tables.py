"""The tables of ``rt deep report``: Markdown, CSV and LaTeX of :class:`rt.deep.stats.Cell` s.

Every table leads with the last policy's final score (``final.json`` ``last``, the headline:
rliable's recommendation, Agarwal et al. 2021); the best checkpoint's comes after it, in its
own table or columns, labelled :data:`BEST_LABEL` (selecting the checkpoint by its periodic
evaluations makes it optimistic, though it is re-evaluated on fresh episodes).

* :func:`markdown_tables`: the per-cell table of the last policy, the best checkpoint's, and
  the probability of improvement; :func:`md_table` any Markdown table;
* :func:`csv_text` (``report.csv``, every number at full precision: :data:`CSV_COLUMNS`;
  ``benchmarks/faults.py`` counts its ``n``), :func:`poi_csv_text` (``poi.csv``),
  :func:`latex_text` (``report.tex``);
* :func:`paper_table` lays the cells out as the paper's appendix tables (one row per method,
  one column per gamma, decreasing): :func:`paper_markdown`, :func:`paper_csv_text`
  (``paper_table.csv``), :func:`paper_latex` (in ``report.tex``).
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from rt.deep.records import method_key
from rt.deep.stats import DDOF, Cell, Poi

__all__ = ["BEST_LABEL", "MD_COLUMNS", "BEST_COLUMNS", "CSV_COLUMNS", "md_table",
           "markdown_tables", "csv_text", "poi_csv_text", "latex_text", "PaperTable",
           "paper_table", "paper_markdown", "paper_csv_text", "paper_latex"]

#: How every table and figure names the best checkpoint's score.
BEST_LABEL = "best checkpoint (optimistic: the max over evaluations)"


def _f(v: float, digits: int = 1) -> str:
    """A number for a table: blank if NaN, inf as ``inf``."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if math.isinf(v):
        return "inf"
    return f"{v:.{digits}f}"


def _pm(a: float, b: float, digits: int = 1, sep: str = " ± ") -> str:
    if math.isnan(a):
        return ""
    return _f(a, digits) + (sep + _f(b, digits) if not math.isnan(b) else "")


def _ci(lo: float, hi: float, digits: int = 1) -> str:
    return "" if math.isnan(lo) else f"[{_f(lo, digits)}, {_f(hi, digits)}]"


def _g(gamma: float) -> str:
    return f"{gamma:g}"


def _iqm(v: float, lo: float, hi: float, digits: int = 1) -> str:
    return f"{_f(v, digits)} {_ci(lo, hi, digits)}".strip()


#: The headers of the Markdown table of the last policy (the headline).
MD_COLUMNS: tuple[str, ...] = (
    "env", "method", "γ", "T_eff", "n", "unfinished", "last: mean ± std", "last: IQM [95% CI]",
    "last: max", "length", "distance")
#: The headers of the Markdown table of the best checkpoint (:data:`BEST_LABEL`).
BEST_COLUMNS: tuple[str, ...] = (
    "env", "method", "γ", "n", "best: mean ± std", "best: IQM [95% CI]", "best: max", "length",
    "distance")


def _md_row(c: Cell) -> list[str]:
    return [c.env, c.method, _g(c.gamma), _f(c.t_eff), str(c.n), str(c.n_unfinished),
            _pm(c.mean, c.std), _iqm(c.iqm, c.iqm_lo, c.iqm_hi), _f(c.max), _f(c.length),
            _f(c.distance, 2)]


def _best_row(c: Cell) -> list[str]:
    return [c.env, c.method, _g(c.gamma), str(c.n), _pm(c.best_mean, c.best_std),
            _iqm(c.best_iqm, c.best_iqm_lo, c.best_iqm_hi), _f(c.best_max), _f(c.best_length),
            _f(c.best_distance, 2)]


def md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A Markdown table of ``header`` and ``rows`` (texts)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def markdown_tables(cells: Sequence[Cell], pois: Sequence[Poi]) -> tuple[str, str, str]:
    """(last-policy table, best-checkpoint table, probability-of-improvement table) in
    Markdown; the best-checkpoint table has the cells with finished seeds only."""
    main = md_table(MD_COLUMNS, (_md_row(c) for c in cells))
    best = md_table(BEST_COLUMNS, (_best_row(c) for c in cells if c.n))
    poi = md_table(("env", "γ", "P(X > Y)", "X", "Y", "n_X", "n_Y", "95% CI"),
                   ([p.env, _g(p.gamma), _f(p.p, 3), p.x, p.y, str(p.n_x), str(p.n_y),
                     _ci(p.lo, p.hi, 3)] for p in pois))
    return main, best, poi


#: The columns of ``report.csv`` (numbers at full precision, blank = NaN) and the
#: :class:`rt.deep.stats.Cell` field of each number column.
CSV_FIELDS: dict[str, str] = {
    "last_mean": "mean", "last_std": "std", "last_max": "max", "last_min": "min",
    "last_mean_ci_low": "mean_lo", "last_mean_ci_high": "mean_hi", "last_iqm": "iqm",
    "last_iqm_ci_low": "iqm_lo", "last_iqm_ci_high": "iqm_hi", "last_length": "length",
    "last_distance": "distance", "best_mean": "best_mean", "best_std": "best_std",
    "best_max": "best_max", "best_min": "best_min", "best_iqm": "best_iqm",
    "best_iqm_ci_low": "best_iqm_lo", "best_iqm_ci_high": "best_iqm_hi",
    "best_length": "best_length", "best_distance": "best_distance"}
CSV_COLUMNS: tuple[str, ...] = ("env", "method", "gamma", "t_eff", "n", "n_unfinished", "seeds",
                                *CSV_FIELDS)


def _num(v: float) -> str:
    return "" if math.isnan(v) else repr(float(v))


def _writer(command: str) -> tuple[io.StringIO, csv.writer]:
    buf = io.StringIO()
    if command:
        buf.write(f"# regenerate with: {command}\n")
    return buf, csv.writer(buf, lineterminator="\n")


def csv_text(cells: Sequence[Cell], command: str = "") -> str:
    """``report.csv``: one row per cell (:data:`CSV_COLUMNS`); first line ``# <command>``."""
    buf, w = _writer(command)
    w.writerow(CSV_COLUMNS)
    for c in cells:
        w.writerow([c.env, c.method, repr(c.gamma), _num(c.t_eff), c.n, c.n_unfinished,
                    " ".join(map(str, c.seeds)),
                    *(_num(getattr(c, k)) for k in CSV_FIELDS.values())])
    return buf.getvalue()


def poi_csv_text(pois: Sequence[Poi], command: str = "") -> str:
    """``poi.csv``: one row per (env, gamma, X, Y); first line ``# <command>``."""
    buf, w = _writer(command)
    w.writerow(("env", "gamma", "x", "y", "n_x", "n_y", "p_x_beats_y", "ci_low", "ci_high"))
    for p in pois:
        w.writerow([p.env, repr(p.gamma), p.x, p.y, p.n_x, p.n_y, _num(p.p), _num(p.lo),
                    _num(p.hi)])
    return buf.getvalue()


def _tex(s: str) -> str:
    return re.sub(r"([&%$#_{}])", r"\\\1", s)


def _math(text: str) -> str:
    """``$text$``, or "" for no text."""
    return f"${text}$" if text else ""


def latex_text(cells: Sequence[Cell], pois: Sequence[Poi], command: str = "") -> str:
    """``report.tex``: three booktabs ``tabular`` s (the last policy's final scores, the best
    checkpoint's, the probability of improvement), one row per cell / pair, then
    :func:`paper_latex` (one tabular per env in the paper's layout); first line
    ``% <command>``."""
    lines = [f"% regenerate with: {command}"] if command else []
    pm = r" \pm "
    lines += [
        "% final scores of the last policy (the headline): re-evaluation mean over seeds "
        f"(std: ddof={DDOF});",
        "% IQM and 95% percentile-bootstrap CI over seeds (Agarwal et al. 2021)",
        r"\begin{tabular}{llrrrlrrr}", r"\toprule",
        r"Env & Method & $\gamma$ & $T_{\mathrm{eff}}$ & $n$ & Avg. & IQM [95\% CI] & Max & "
        r"Length \\", r"\midrule"]
    for c in cells:
        lines.append(" & ".join([
            _tex(c.env), _tex(c.method), _g(c.gamma), _f(c.t_eff), str(c.n),
            _math(_pm(c.mean, c.std, sep=pm)), _iqm(c.iqm, c.iqm_lo, c.iqm_hi),
            _f(c.max), _f(c.length)]) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", "",
              f"% {BEST_LABEL}: re-evaluation mean over seeds",
              r"\begin{tabular}{llrrlrr}", r"\toprule",
              r"Env & Method & $\gamma$ & $n$ & Avg. & IQM [95\% CI] & Max \\", r"\midrule"]
    for c in cells:
        if c.n:
            lines.append(" & ".join([
                _tex(c.env), _tex(c.method), _g(c.gamma), str(c.n),
                _math(_pm(c.best_mean, c.best_std, sep=pm)),
                _iqm(c.best_iqm, c.best_iqm_lo, c.best_iqm_hi), _f(c.best_max)]) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", "",
              "% probability of improvement P(X > Y) of the last policies over seeds, 95% "
              "bootstrap CI",
              r"\begin{tabular}{lrllrrl}", r"\toprule",
              r"Env & $\gamma$ & X & Y & $n_X$ & $n_Y$ & $P(X > Y)$ [95\% CI] \\", r"\midrule"]
    for p in pois:
        lines.append(" & ".join([_tex(p.env), _g(p.gamma), _tex(p.x), _tex(p.y), str(p.n_x),
                                 str(p.n_y), f"{_f(p.p, 3)} {_ci(p.lo, p.hi, 3)}".strip()])
                     + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", ""]
    if any(c.n for c in cells):
        lines += ["% the same numbers in the paper's appendix layout", paper_latex(cells)]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- paper layout
@dataclass(frozen=True)
class PaperTable:
    """One env's table in the paper's appendix layout: ``cells[(method, gamma)]`` (absent:
    no finished seed there), ``methods`` in :func:`rt.deep.records.method_key` order,
    ``gammas`` decreasing (1, 0.995, 0.99, ... as in the paper)."""

    env: str
    methods: tuple[str, ...]
    gammas: tuple[float, ...]
    cells: dict[tuple[str, float], Cell]

    @property
    def seeds(self) -> set[int]:
        """The distinct numbers of finished seeds of the table's cells."""
        return {c.n for c in self.cells.values()}


def paper_table(cells: Sequence[Cell]) -> list[PaperTable]:
    """The cells with finished seeds, one :class:`PaperTable` per env (sorted by env)."""
    done = [c for c in cells if c.n]
    out = []
    for env in sorted({c.env for c in done}):
        here = [c for c in done if c.env == env]
        out.append(PaperTable(
            env, tuple(sorted({c.method for c in here}, key=method_key)),
            tuple(sorted({c.gamma for c in here}, reverse=True)),
            {(c.method, c.gamma): c for c in here}))
    return out


#: The paper layout's blocks: (statistic, name), the last policy's first.
_PAPER_BLOCKS: tuple[tuple[str, str], ...] = (
    ("mean", "last policy: mean ± std"), ("max", "last policy: max"),
    ("best_mean", "best checkpoint (optimistic): mean ± std"),
    ("best_max", "best checkpoint (optimistic): max"))


def _paper_cell(t: PaperTable, m: str, g: float, stat: str, pm: str = " ± ",
                math_mode: bool = False) -> str:
    """``mean ± std`` or ``max`` of one cell ("" if absent) of the last policy (``stat``
    ``"mean"``, ``"max"``) or the best checkpoint (``"best_mean"``, ``"best_max"``),
    followed by `` (n=<seeds>)`` when the table's cells differ in their numbers of seeds."""
    c = t.cells.get((m, g))
    if c is None:
        return ""
    if stat in ("mean", "best_mean"):
        std = c.std if stat == "mean" else c.best_std
        text = _pm(getattr(c, stat), std, sep=pm)
        if math_mode:
            text = _math(text)
    else:
        text = _f(getattr(c, stat))
    return text + (f" (n={c.n})" if len(t.seeds) > 1 and text else "")


def _paper_caption(t: PaperTable, which: str) -> str:
    n = t.seeds
    seeds = f"{next(iter(n))} seeds per cell" if len(n) == 1 else "n: seeds of the cell"
    return f"{t.env}, final score of the {which} over seeds ({seeds})"


def paper_markdown(cells: Sequence[Cell]) -> str:
    """The paper's appendix tables in Markdown: per env, tables of the last policy's mean ±
    std (``ddof=1``) and max over seeds, then the same of the best checkpoint
    (:data:`BEST_LABEL`), one row per method, one column per gamma (decreasing); the
    numbers of :func:`markdown_tables`' per-cell tables."""
    parts = []
    for t in paper_table(cells):
        head = [f"γ = {_g(g)}" for g in t.gammas]
        for stat, name in _PAPER_BLOCKS:
            which = "last policy" if stat in ("mean", "max") else BEST_LABEL
            parts += [f"**{_paper_caption(t, which)}: {name.split(': ')[-1]}**", "",
                      md_table([f"{t.env}: {name}", *head],
                               ([m, *(_paper_cell(t, m, g, stat) for g in t.gammas)]
                                for m in t.methods)), ""]
    return "\n".join(parts).rstrip("\n")


#: The statistics of ``paper_table.csv`` and the :class:`rt.deep.stats.Cell` field of each.
PAPER_CSV_STATISTICS: dict[str, str] = {
    "mean": "mean", "std": "std", "max": "max", "n": "n", "best_mean": "best_mean",
    "best_std": "best_std", "best_max": "best_max"}


def paper_csv_text(cells: Sequence[Cell], command: str = "") -> str:
    """``paper_table.csv``: the paper's layout at full precision. Columns ``env, method,
    statistic`` (the last policy's ``mean``, ``std``, ``max``, ``n``, then the best
    checkpoint's ``best_mean``, ``best_std``, ``best_max``) and one per gamma of any env,
    decreasing (header: the gamma); blank where the cell has no finished seed. First line
    ``# <command>``."""
    tables = paper_table(cells)
    gammas = sorted({g for t in tables for g in t.gammas}, reverse=True)
    buf, w = _writer(command)
    w.writerow(["env", "method", "statistic", *(repr(g) for g in gammas)])
    for t in tables:
        for stat, name in PAPER_CSV_STATISTICS.items():
            for m in t.methods:
                row = []
                for g in gammas:
                    c = t.cells.get((m, g))
                    row.append("" if c is None else str(c.n) if stat == "n"
                               else _num(getattr(c, name)))
                w.writerow([t.env, m, stat, *row])
    return buf.getvalue()


def paper_latex(cells: Sequence[Cell]) -> str:
    """The paper's appendix tables as booktabs tabulars, one per env: blocks of the last
    policy's :math:`\\mathrm{mean} \\pm \\mathrm{std}` rows and max rows, then the same of
    the best checkpoint, one row per method, one column per gamma (decreasing)."""
    lines = []
    pm = r" \pm "
    names = {"mean": "last avg.", "max": "last max", "best_mean": "best avg.",
             "best_max": "best max"}
    for t in paper_table(cells):
        lines += [f"% {_paper_caption(t, 'last policy')}: mean $\\pm$ std (ddof={DDOF}), max; "
                  f"then the {BEST_LABEL}",
                  r"\begin{tabular}{l" + "r" * len(t.gammas) + "}", r"\toprule",
                  f"{_tex(t.env)} & " + " & ".join(f"$\\gamma = {_g(g)}$" for g in t.gammas)
                  + r" \\", r"\midrule"]
        for k, (stat, _) in enumerate(_PAPER_BLOCKS):
            if k:
                lines.append(r"\midrule")
            for m in t.methods:
                lines.append(" & ".join([f"{_tex(m)} {names[stat]}", *(
                    _paper_cell(t, m, g, stat, pm, math_mode=True) for g in t.gammas)])
                    + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}", ""]
    return "\n".join(lines)
