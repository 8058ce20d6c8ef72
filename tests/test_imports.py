"""rt's import graph, read from the sources with ``ast`` (nothing is imported to build it).

* no cycles among the ``rt.deep`` modules (module-level imports: those that run when a module
  is imported; ``if TYPE_CHECKING:`` blocks never run and do not count);
* the tabular half (``rt.tabular``) imports nothing of the deep half, at any level;
* ``rt.deep.load`` imports neither the training loop (``rt.deep.train``) nor any module above
  it (one that imports the loop), at any level: a run folder is read without the loop;
* in a fresh interpreter, ``rt.deep.config`` (every config of ``rt deep train``) and the
  modules of the deep commands leave torch out of ``sys.modules``: ``--help`` and a config
  check never pay torch's import.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

RT = Path(__file__).resolve().parents[1] / "rt"


def module_files(root: Path = RT) -> dict[str, Path]:
    """``{dotted name: file}`` of every module of the package at ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.stmt) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def _statements(body: list[ast.stmt], module_level: bool):
    """The statements that may import: the module body and the blocks nested in it (``if``,
    ``try``, ``with``, class bodies: they run at import; of ``if TYPE_CHECKING:`` only the
    ``else``) and, unless ``module_level``, function bodies too."""
    for node in body:
        if _is_type_checking(node):
            yield from _statements(node.orelse, module_level)
            continue
        yield node
        if module_level and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.stmt):
                yield from _statements([child], module_level)
            elif isinstance(child, ast.ExceptHandler):
                yield from _statements(child.body, module_level)


def imports_of(name: str, path: Path, modules: dict[str, Path], *,
               module_level: bool) -> set[str]:
    """The rt modules that module ``name`` (file ``path``) imports. ``from pkg import sub``
    counts as an import of the module ``pkg.sub`` where that is one, else of ``pkg``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in _statements(ast.parse(path.read_text()).body, module_level):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module or ""
            subs = [f"{source}.{a.name}" for a in node.names if f"{source}.{a.name}" in modules]
            found.update(subs)
            if len(subs) < len(node.names):
                found.add(source)
    out = set()
    for target in found:  # the longest prefix that is an rt module
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target and target != name:
            out.add(target)
    return out


def import_graph(*, module_level: bool = True, root: Path = RT) -> dict[str, set[str]]:
    modules = module_files(root)
    return {name: imports_of(name, path, modules, module_level=module_level)
            for name, path in modules.items()}


def cycles(graph: dict[str, set[str]], prefix: str) -> list[list[str]]:
    """The import cycles among the modules named ``prefix...``: the strongly connected
    components of more than one module, or of one that imports itself (Tarjan)."""
    nodes = sorted(n for n in graph if n.startswith(prefix))
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if not w.startswith(prefix) or w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                out.append(sorted(comp))

    for v in nodes:
        if v not in index:
            visit(v)
    return out


def above(graph: dict[str, set[str]], module: str) -> set[str]:
    """The modules of ``graph`` that import ``module``, directly or through others."""
    out: set[str] = set()
    todo = [module]
    while todo:
        m = todo.pop()
        for name, deps in graph.items():
            if m in deps and name not in out:
                out.add(name)
                todo.append(name)
    return out


def test_the_cycle_finder_finds_a_planted_cycle():
    graph = {"rt.deep.a": {"rt.deep.b"}, "rt.deep.b": {"rt.deep.c"},
             "rt.deep.c": {"rt.deep.a", "rt.config"}, "rt.deep.d": {"rt.deep.a"},
             "rt.config": set()}
    assert cycles(graph, "rt.deep") == [["rt.deep.a", "rt.deep.b", "rt.deep.c"]]
    assert cycles({**graph, "rt.deep.c": {"rt.config"}}, "rt.deep") == []


def test_the_graph_reads_the_imports_that_run_at_import_time(tmp_path):
    pkg = tmp_path / "rt"
    (pkg / "deep").mkdir(parents=True)
    for f in ("__init__.py", "deep/__init__.py", "deep/b.py", "deep/c.py", "deep/d.py"):
        (pkg / f).write_text("")
    (pkg / "deep" / "a.py").write_text(
        "from typing import TYPE_CHECKING\nfrom rt.deep import b\nfrom . import c as cc\n"
        "if TYPE_CHECKING:\n    import rt.deep.d\n"
        "def f():\n    from rt.deep.d import x\n")
    graph = import_graph(root=pkg)
    assert graph["rt.deep.a"] == {"rt.deep.b", "rt.deep.c"}
    assert import_graph(root=pkg, module_level=False)["rt.deep.a"] == {
        "rt.deep.b", "rt.deep.c", "rt.deep.d"}


def test_no_import_cycles_among_the_deep_modules():
    assert cycles(import_graph(), "rt.deep") == []


def test_the_tabular_half_imports_nothing_of_the_deep_half():
    graph = import_graph(module_level=False)
    bad = {m: sorted(d for d in deps if d.startswith("rt.deep"))
           for m, deps in graph.items() if m.startswith("rt.tabular")}
    assert not {m: d for m, d in bad.items() if d}


def test_load_imports_neither_the_training_loop_nor_what_is_above_it():
    graph = import_graph(module_level=False)  # function-level imports too
    loop = {"rt.deep.train", *above(graph, "rt.deep.train")}
    assert {"rt.deep.multiseed", "rt.deep.commands.train"} <= loop  # the graph sees them
    assert not graph["rt.deep.load"] & loop, sorted(graph["rt.deep.load"] & loop)


@pytest.mark.parametrize("module", [
    "rt.deep.config", "rt.deep.evaluate", "rt.deep.load", "rt.deep.presets",
    "rt.deep.commands.train", "rt.deep.commands.eval", "rt.deep.commands.sweep",
    "rt.deep.commands.compare", "rt.deep.commands.report", "rt.deep.commands.migrate"])
def test_configs_and_command_modules_do_not_import_torch(module):
    """The configs are torch-free, and so is every deep command's module until it runs."""
    code = (f"import sys, {module}\n"
            "bad = sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.'))\n"
            "assert not bad, bad[:3]\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
