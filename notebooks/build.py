"""Execute the notebooks and store their outputs: ``make notebooks`` (or
``.venv/bin/python notebooks/build.py [NAME ...]``).

Each jupytext source ``notebooks/NAME.py`` (py:percent) is read, executed top to bottom with
nbclient on a kernel of this interpreter (its cwd a fresh temporary folder: the notebooks
find their files through the ``rt`` package, not the cwd), and written to ``NAME.ipynb`` with
its outputs and figures (inline PNG). The stored notebook therefore holds exactly the cells
of the source, each executed once, in order. Volatile metadata (timings, the interpreter's
version) is not stored, so a rerun without changes rewrites the same text as long as the
numbers and the figures are the same.

``tests/test_notebooks.py`` imports :func:`execute` and :func:`kernel` from here: it runs the
notebooks the same way (from a cwd outside the repository) and checks that the stored
outputs are those of the current source.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import jupytext
import nbformat
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent
#: Seconds a notebook may take (the test's wall-clock limit; nbclient's limit per cell).
NOTEBOOK_SECONDS = 60
#: Matplotlib's backend in the kernel: inline figures (PNG outputs), not a window.
INLINE = "module://matplotlib_inline.backend_inline"
KERNEL = "rt-notebooks"


def sources() -> list[Path]:
    """The jupytext sources: the ``*.py`` files of this folder with a jupytext header."""
    return sorted(p for p in NOTEBOOKS.glob("*.py")
                  if p.read_text().startswith("# ---\n# jupyter:\n#   jupytext:"))


@contextlib.contextmanager
def kernel(backend: str = INLINE) -> Iterator[str]:
    """A temporary kernelspec named :data:`KERNEL` for *this* interpreter, found through
    ``JUPYTER_PATH`` while the context lasts; matplotlib's backend ``backend``."""
    old = os.environ.get("JUPYTER_PATH")
    with tempfile.TemporaryDirectory(prefix="rt-kernel-") as root:
        spec = Path(root) / "kernels" / KERNEL
        spec.mkdir(parents=True)
        (spec / "kernel.json").write_text(json.dumps({
            "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": "rt notebooks", "language": "python",
            "env": {"MPLBACKEND": backend},
        }))
        os.environ["JUPYTER_PATH"] = root if not old else os.pathsep.join([root, old])
        try:
            yield KERNEL
        finally:
            if old is None:
                os.environ.pop("JUPYTER_PATH", None)
            else:
                os.environ["JUPYTER_PATH"] = old


def execute(py: Path, kernel_name: str, cwd: Path | None = None,
            timeout: float = NOTEBOOK_SECONDS) -> tuple[nbformat.NotebookNode, float]:
    """The notebook of source ``py``, executed top to bottom in ``cwd`` (default: a fresh
    temporary folder), and the seconds it took. Raises ``CellExecutionError`` on the first
    failing cell."""
    nb = jupytext.read(py)
    with contextlib.ExitStack() as stack:
        if cwd is None:
            cwd = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="rt-nb-")))
        client = NotebookClient(nb, kernel_name=kernel_name, timeout=timeout,
                                record_timing=False,
                                resources={"metadata": {"path": str(cwd)}})
        t0 = time.perf_counter()
        client.execute()
        elapsed = time.perf_counter() - t0
    return nb, elapsed


def store(nb: nbformat.NotebookNode, py: Path, out: Path | None = None) -> Path:
    """Write ``nb`` (executed) to ``out`` (default: the ``.ipynb`` beside ``py``), without
    volatile metadata: the kernelspec of the source's header, not the temporary one, no
    language_info, and cell ids that follow from the cells (their position and source), not
    random ones."""
    nb.metadata.pop("language_info", None)
    nb.metadata["kernelspec"] = jupytext.read(py).metadata.get("kernelspec", {})
    for i, cell in enumerate(nb.cells):
        cell.metadata.pop("execution", None)
        cell["id"] = hashlib.sha256(f"{i}\n{cell.source}".encode()).hexdigest()[:8]
    out = py.with_suffix(".ipynb") if out is None else out
    jupytext.write(nb, out, fmt="ipynb")
    return out


def main(argv: list[str] | None = None) -> int:
    names = set(sys.argv[1:] if argv is None else argv)
    todo = [p for p in sources() if not names or p.stem in names]
    if names - {p.stem for p in todo}:
        print(f"unknown notebooks: {sorted(names - {p.stem for p in todo})}", file=sys.stderr)
        return 2
    with kernel() as name:
        for py in todo:
            nb, elapsed = execute(py, name, timeout=5 * NOTEBOOK_SECONDS)  # a slow machine
            out = store(nb, py)
            print(f"{out.relative_to(NOTEBOOKS.parent)}: {len(nb.cells)} cells, "
                  f"{elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
