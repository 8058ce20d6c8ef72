"""The notebooks: each jupytext ``.py`` (py:percent, the source) and its paired ``.ipynb``
hold the same cells; the ``.ipynb`` is stored executed (``make notebooks``), every code cell
once, in order, without errors, figures included; and every notebook executes top to bottom
(each asserts its own numbers) from a cwd outside the repository, printing what the stored
outputs show (numbers aside: those may move with solver versions)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import jupytext
import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
_spec = importlib.util.spec_from_file_location("rt_notebooks_build", NOTEBOOKS / "build.py")
build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(build)
PAIRS = build.sources()
#: Wall-clock limit per notebook (the task budget: under a minute each).
NOTEBOOK_SECONDS = build.NOTEBOOK_SECONDS
REGENERATE = "run `make notebooks` (notebooks/README.md)"


def test_notebooks_exist():
    names = {p.stem for p in PAIRS}
    assert {"puddle_world", "chain_mdp", "theory_checks"} <= names
    assert "build" not in names  # the script that executes them is no notebook
    for p in PAIRS:
        assert p.with_suffix(".ipynb").exists(), f"{p.name} has no paired .ipynb: {REGENERATE}"


def _cells(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


def _stored(py: Path):
    return nbformat.read(py.with_suffix(".ipynb"), as_version=4)


@pytest.mark.parametrize("py", PAIRS, ids=[p.stem for p in PAIRS])
def test_pair_in_sync(py: Path):
    assert _cells(jupytext.read(py)) == _cells(_stored(py)), (
        f"{py.name} and {py.stem}.ipynb differ: {REGENERATE}")


@pytest.mark.parametrize("py", PAIRS, ids=[p.stem for p in PAIRS])
def test_stored_outputs_are_one_top_to_bottom_run(py: Path):
    nb = _stored(py)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1)), (
        f"{py.stem}.ipynb is not one run of every code cell in order: {REGENERATE}")
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any(o.output_type == "stream" for o in outputs)
    assert any("image/png" in o.get("data", {}) for o in outputs), f"{py.stem}: no figure"
    assert not any("execution" in c.metadata for c in code)  # no timings stored


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?")


def _texts(nb) -> list[str]:
    """Per code cell: its printed text and text results, numbers masked."""
    out = []
    for c in nb.cells:
        if c.cell_type != "code":
            continue
        parts = [o.text if o.output_type == "stream" else o.get("data", {}).get("text/plain", "")
                 for o in c.outputs if o.output_type in ("stream", "execute_result")]
        out.append(_NUMBER.sub("#", "".join(parts)))
    return out


@pytest.fixture(scope="module")
def kernel_name():
    """A kernelspec for *this* interpreter (the venv's), figures drawn by Agg (not stored)."""
    with build.kernel(backend="Agg") as name:
        yield name


@pytest.mark.slow
@pytest.mark.parametrize("py", PAIRS, ids=[p.stem for p in PAIRS])
def test_notebook_runs_from_another_cwd(py: Path, kernel_name: str, tmp_path: Path):
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    nb, elapsed = build.execute(py, kernel_name, cwd=cwd, timeout=NOTEBOOK_SECONDS)
    assert elapsed < NOTEBOOK_SECONDS, f"{py.stem} took {elapsed:.1f} s"
    n_code = sum(c.cell_type == "code" for c in nb.cells)
    assert n_code >= 3
    assert sum("assert" in c.source for c in nb.cells if c.cell_type == "code") >= 2
    assert _texts(nb) == _texts(_stored(py)), (
        f"{py.stem}.ipynb's stored outputs are not what its source prints now: {REGENERATE}")
    assert not any(cwd.iterdir()), f"{py.stem} wrote into its cwd"
    # what `make notebooks` stores: the same text twice (cell ids from the cells)
    a, b = build.store(nb, py, tmp_path / "a.ipynb"), build.store(nb, py, tmp_path / "b.ipynb")
    assert a.read_text() == b.read_text()
    assert _cells(nbformat.read(a, as_version=4)) == _cells(jupytext.read(py))
