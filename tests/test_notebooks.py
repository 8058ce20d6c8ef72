"""Execute every notebook top to bottom (each asserts its own numbers) and check that each
jupytext ``.py`` (py:percent) and its paired ``.ipynb`` hold the same cells."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jupytext
import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
PAIRS = sorted(NOTEBOOKS.glob("*.py"))
KERNEL = "rt-test-venv"
#: Wall-clock limit per notebook (the task budget: under a minute each).
NOTEBOOK_SECONDS = 60


def test_notebooks_exist():
    names = {p.stem for p in PAIRS}
    assert {"puddle_world", "chain_mdp", "theory_checks"} <= names
    for p in PAIRS:
        assert p.with_suffix(".ipynb").exists(), f"{p.name} has no paired .ipynb"


def _cells(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


@pytest.mark.parametrize("py", PAIRS, ids=[p.stem for p in PAIRS])
def test_pair_in_sync(py: Path):
    from_py = jupytext.read(py)
    from_ipynb = nbformat.read(py.with_suffix(".ipynb"), as_version=4)
    assert _cells(from_py) == _cells(from_ipynb), (
        f"{py.name} and {py.stem}.ipynb differ: run `jupytext --to ipynb {py}`"
    )
    assert all(not c.get("outputs") for c in from_ipynb.cells if c.cell_type == "code"), (
        f"{py.stem}.ipynb is stored with outputs (notebooks/README.md: stored without)"
    )


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory, monkeypatch_module):
    """A kernelspec for *this* interpreter (the venv's), found through JUPYTER_PATH."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "rt test kernel", "language": "python",
        "env": {"MPLBACKEND": "Agg"},
    }))
    monkeypatch_module.setenv("JUPYTER_PATH", str(root))
    return KERNEL


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as mp:
        yield mp


@pytest.mark.slow
@pytest.mark.parametrize("py", PAIRS, ids=[p.stem for p in PAIRS])
def test_notebook_runs(py: Path, kernel_env: str):
    nb = nbformat.read(py.with_suffix(".ipynb"), as_version=4)
    client = NotebookClient(nb, kernel_name=kernel_env, timeout=NOTEBOOK_SECONDS,
                            resources={"metadata": {"path": str(NOTEBOOKS)}})
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell / assert
    elapsed = time.perf_counter() - t0
    assert elapsed < NOTEBOOK_SECONDS, f"{py.stem} took {elapsed:.1f} s"
    n_code = sum(c.cell_type == "code" for c in nb.cells)
    assert n_code >= 3
    assert sum("assert" in c.source for c in nb.cells if c.cell_type == "code") >= 2
