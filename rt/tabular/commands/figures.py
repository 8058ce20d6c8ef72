"""``rt tabular figures``: write every tabular figure of the paper as PNG, PDF or SVG
(``--format``; see :mod:`rt.tabular.figures` for the list) and print the files written."""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Config:
    out: str = field(default="results", metadata={"help": "folder for the figure files"})
    format: str = field(default="png", metadata={"help": "file format of the figures",
                                                  "choices": ("png", "pdf", "svg")})

    def __post_init__(self) -> None:
        if self.format not in ("png", "pdf", "svg"):
            raise ValueError(f"format = {self.format!r}, expected 'png', 'pdf' or 'svg'")


def run(cfg: Config) -> int:
    """Write the figures under ``cfg.out``; returns 0."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display needed

    from rt.tabular.figures import write_figures

    t0 = time.perf_counter()
    print(f"writing tabular figures to {cfg.out}/")
    paths = write_figures(cfg.out, fmt=cfg.format)
    print(f"{len(paths)} figures in {time.perf_counter() - t0:.1f} s:")
    for p in paths:
        print(f"  {p}")
    return 0
