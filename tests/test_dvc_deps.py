"""Every ``dvc.yaml`` stage lists the ladpipe code it runs, so ``dvc repro`` cannot reuse a stale result.

The code a stage runs is derived, not listed by hand: from the ``ladpipe <command>`` in the stage's ``cmd``, the
CLI function of that command, the ladpipe modules it imports, and everything those import in turn (lazy imports
inside functions included; ``if TYPE_CHECKING:`` blocks excluded; importing ``a.b.c`` runs ``a`` and ``a.b``
too; a package that imports its submodules by computed name counts as importing all of them). Each reached file
must lie in one of the stage's ``deps``, and a stage that loads protocols must depend on ``pipelines``.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest
import yaml

from tests.helpers.paths import REPO

PKG = REPO / "ladpipe"


def _module_file(name: str) -> Path | None:
    """The file of module ``name`` (``ladpipe.x.y``): ``x/y.py`` or ``x/y/__init__.py``; None if not ladpipe's."""
    parts = name.split(".")
    if parts[0] != "ladpipe":
        return None
    base = REPO.joinpath(*parts)
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _inside(node: ast.AST, parents: dict[ast.AST, ast.AST], test: object) -> bool:
    while node in parents:
        node = parents[node]
        if test(node):  # type: ignore[operator]
            return True
    return False


def _type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _module_getattr(node: ast.AST) -> bool:
    return isinstance(node, ast.FunctionDef) and node.name == "__getattr__"


def _imported(tree: ast.AST, module: str, is_pkg: bool) -> tuple[set[str], set[str], set[str]]:
    """What ``tree`` imports (anywhere but under ``if TYPE_CHECKING:``): modules run on import or call, modules
    run only by the package's ``__getattr__`` (a lazily loaded name), and packages a name is taken from."""
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    package = module if is_pkg else module.rpartition(".")[0]
    eager: set[str] = set()
    lazy: set[str] = set()
    names_from: set[str] = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.Import | ast.ImportFrom | ast.Call) or _inside(node, parents, _type_checking):
            continue
        out = lazy if _inside(node, parents, _module_getattr) else eager
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            out.add(base)
            for alias in node.names:
                if _module_file(f"{base}.{alias.name}") is not None:
                    out.add(f"{base}.{alias.name}")
                else:
                    names_from.add(base)
        elif (
            ast.unparse(node.func) == "importlib.import_module"
            and node.args
            and isinstance(node.args[0], ast.JoinedStr)
            and isinstance(head := node.args[0].values[0], ast.Constant)
        ):
            prefix = str(head.value)  # "ladpipe.learn.": any module of that package
            folder = REPO.joinpath(*prefix.rstrip(".").split("."))
            out.update(_name(p) for p in folder.rglob("*.py"))
    keep = {m for m in eager | lazy | names_from if _module_file(m) is not None}
    return eager & keep, lazy & keep, names_from & keep


def _files(names: set[str]) -> set[Path]:
    """The files importing ``names`` runs: importing a.b.c runs a/__init__ and a/b/__init__ first."""
    files: set[Path] = set()
    for name in names:
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            f = _module_file(".".join(parts[:i]))
            if f is not None:
                files.add(f)
    return files


@cache
def _imports(path: Path) -> tuple[frozenset[Path], frozenset[Path], frozenset[Path]]:
    """(files run when ``path`` runs, files its ``__getattr__`` loads, packages ``path`` takes names from)."""
    eager, lazy, names_from = _imported(
        ast.parse(path.read_text(encoding="utf-8")), _name(path), path.name == "__init__.py"
    )
    packages = {f for f in _files(names_from) if f.name == "__init__.py" and _name(f) in names_from}
    return frozenset(_files(eager)), frozenset(_files(lazy)), frozenset(packages)


def reached(start: set[Path], names_from: set[Path] = frozenset()) -> set[Path]:  # type: ignore[assignment]
    """Every ladpipe file that importing ``start`` runs (and the lazy names taken from ``names_from``)."""
    seen: set[Path] = set()
    todo = list(start) + [f for p in names_from for f in _imports(p)[1]]
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            eager, _, packages = _imports(f)
            todo.extend(eager)
            todo.extend(lazy for p in packages for lazy in _imports(p)[1])
    return seen


def command_modules(command: str) -> set[Path]:
    """The ladpipe files ``ladpipe <command>`` runs: what its CLI function imports, and on (the CLI module
    itself not counted: it holds no logic)."""
    cli = PKG / "cli.py"
    tree = ast.parse(cli.read_text(encoding="utf-8"))
    funcs = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.replace("_", "-") == command]
    assert funcs, f"no CLI command {command!r} in ladpipe/cli.py"
    eager, _, names_from = _imported(funcs[0], "ladpipe.cli", False)
    return reached(_files(eager), {f for f in _files(names_from) if _name(f) in names_from})


def _stages() -> dict[str, dict[str, object]]:
    doc = yaml.safe_load((REPO / "dvc.yaml").read_text(encoding="utf-8"))
    return {name: stage for name, stage in doc["stages"].items() if "ladpipe " in str(stage.get("cmd", ""))}


def _covered(path: Path, deps: list[str]) -> bool:
    rel = path.relative_to(REPO)
    return any(rel == Path(d) or Path(d) in rel.parents for d in deps)


def test_the_walk_follows_lazy_imports_and_skips_type_checking() -> None:
    files = command_modules("ingest")
    for rel in ("ingest/api.py", "ingest/session.py", "ingest/mcapfile.py", "ingest/parquet.py", "errors.py",
                "sessions.py", "__init__.py"):
        assert PKG / rel in files, rel
    assert PKG / "sim" / "engine.py" not in files
    sweep = command_modules("sweep")
    assert PKG / "learn" / "sweep.py" in sweep and PKG / "runtime" / "features.py" in sweep


@pytest.mark.parametrize("stage", sorted(_stages()))
def test_stage_deps_cover_the_code_it_runs(stage: str) -> None:
    spec = _stages()[stage]
    command = str(spec["cmd"]).split("ladpipe ", 1)[1].split()[0]
    deps = [str(d) for d in spec.get("deps", [])]  # type: ignore[attr-defined]
    files = command_modules(command)
    missing = sorted(str(f.relative_to(REPO)) for f in files if not _covered(f, deps))
    assert not missing, f"dvc.yaml stage {stage!r} runs code its deps do not list: {missing}"
    if PKG / "protocol.py" in files:
        assert "pipelines" in deps, f"stage {stage!r} loads protocols but does not depend on pipelines/"
