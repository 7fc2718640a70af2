"""The ingest package imports without a circle: formats picks readers, readers share model.py, and no reader or
the ROS 2 folder imports formats back (lazy imports inside functions count too)."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.helpers.paths import REPO

PKG = REPO / "ladpipe" / "ingest"


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("ladpipe.ingest."):
            names.add(node.module.split(".")[2])
        elif isinstance(node, ast.ImportFrom) and node.module == "ladpipe.ingest":
            names.update(alias.name for alias in node.names)
    return {n for n in names if (PKG / f"{n}.py").is_file()}


def test_no_import_circle_in_ingest() -> None:
    graph = {p.stem: _imports(p) for p in PKG.glob("*.py") if p.stem != "__init__"}
    done: set[str] = set()

    def visit(name: str, path: tuple[str, ...]) -> None:
        assert name not in path, f"import circle: {' -> '.join((*path, name))}"
        if name in done:
            return
        for dep in sorted(graph.get(name, ())):
            visit(dep, (*path, name))
        done.add(name)

    for name in sorted(graph):
        visit(name, ())
