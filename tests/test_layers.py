"""ladpipe's import graph, read from the source: no module imports one that imports it back (directly or around
a loop), and no lower layer imports a higher one.

What counts as an import: every ``import`` and ``from ... import`` in a module, at module level and inside
functions (a lazy import runs as surely as an eager one, only later), under ``if TYPE_CHECKING:`` too (a
type-only import back is still a circle a reader and mypy must follow) and in a package's ``__getattr__``;
``importlib.import_module`` of a name, or of a name built on a package's prefix (any module of that package).
``from a.b import c`` imports the module ``a.b.c`` where there is one, else ``a.b``; importing ``a.b.c`` also runs
the package ``a.b`` (its ``__init__``), counted too unless the importer lies inside ``a.b`` (its own package is
already running by then). Only ladpipe's own modules are nodes.

A known exception is one import statement named in :data:`ALLOWED` with the reason it is there and what removes
it; an entry that no longer matches an import fails, so each is deleted once it is fixed.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "ladpipe"

#: The layers, lowest first, by the name under ``ladpipe`` (``ladpipe`` alone: the package's own ``__init__``).
#: A module may import its own package and any lower layer; the names grouped in one layer are independent
#: of each other. The runtime sits on the standard-library foundation (errors, files, YAML) and numpy, and
#: everything the pipeline does stands on it, so training and the chair share one feature transform.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors",),
    ("ladpipe", "yamlfile", "io", "blas", "topics", "arrays"),
    ("runtime",),
    ("protocol", "sessions", "params"),
    ("sim", "ingest"),
    ("sync", "replay"),
    ("dataset", "trials"),
    ("learn", "interop"),
    ("artifacts",),
    ("report",),
    ("cli",),
    ("console",),
    ("__main__",),
)

#: Import statements (importer, module it names) exempt from both rules for now, each with why and what
#: removes it.
ALLOWED: Mapping[tuple[str, str], str] = {
}

Graph = Mapping[str, Iterable[str]]


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _statements(module: str, path: Path, modules: Mapping[str, Path]) -> list[str]:
    """The ladpipe modules ``module``'s import statements name, one entry per name imported."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    named: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            named += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            named += [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        elif isinstance(node, ast.Call) and ast.unparse(node.func) == "importlib.import_module" and node.args:
            arg = node.args[0]
            head = arg.values[0] if isinstance(arg, ast.JoinedStr) and arg.values else arg
            if isinstance(head, ast.Constant) and isinstance(head.value, str):  # a name, or a package's prefix
                named += [m for m in modules if m == head.value or (arg is not head and m.startswith(head.value))]
    return [n for n in dict.fromkeys(named) if n in modules]


def _runs(importer: str, target: str) -> set[str]:
    """The modules importing ``target`` from ``importer`` runs: ``target`` and its packages that do not hold
    ``importer``."""
    parts = target.split(".")
    packages = {".".join(parts[:i]) for i in range(1, len(parts))}
    return {p for p in packages if not (importer == p or importer.startswith(p + "."))} | ({target} - {importer})


def import_graph(allowed: Iterable[tuple[str, str]] = ()) -> dict[str, set[str]]:
    """Module -> the ladpipe modules it imports (see the module docstring), leaving out the ``allowed``
    statements."""
    modules = _modules()
    skip = set(allowed)
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        edges: set[str] = set()
        for target in _statements(module, path, modules):
            if (module, target) not in skip:
                edges |= _runs(module, target)
        graph[module] = edges
    return graph


def cycles(graph: Graph) -> list[list[str]]:
    """Every loop of ``graph``: its strongly connected components of more than one module (Tarjan), and any
    module that imports itself; each sorted, the list sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph.get(v, ()):
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def _layer(module: str) -> tuple[int, str]:
    """(layer number, name under ``ladpipe``) of a module."""
    parts = module.split(".")
    name = parts[1] if len(parts) > 1 else "ladpipe"
    for number, names in enumerate(LAYERS):
        if name in names:
            return number, name
    raise AssertionError(f"{module}: ladpipe.{name} is in no layer: add it to LAYERS in {Path(__file__).name}")


def arrows_up(graph: Graph) -> list[str]:
    """Each import of a module in a higher layer, or in another package of the same layer."""
    bad = []
    for module in sorted(graph):
        here, own = _layer(module)
        for target in sorted(graph[module]):
            there, name = _layer(target)
            if there > here or (there == here and name != own):
                bad.append(f"{module} ({LAYERS[here]}) imports {target} ({LAYERS[there]})")
    return bad


def test_no_module_imports_one_that_imports_it_back() -> None:
    found = cycles(import_graph(ALLOWED))
    assert not found, "import loops (break each, or name it in ALLOWED with a reason): " + "; ".join(
        " <-> ".join(c) for c in found
    )


def test_no_lower_layer_imports_a_higher_one() -> None:
    bad = arrows_up(import_graph(ALLOWED))
    assert not bad, "arrows up (move the code down, or name the import in ALLOWED with a reason):\n" + "\n".join(bad)


def test_every_allowance_is_still_needed() -> None:
    modules = _modules()
    stale = [f"{a} -> {b}" for a, b in ALLOWED if a not in modules or b not in _statements(a, modules[a], modules)]
    assert not stale, f"ALLOWED names imports that are gone (delete them): {stale}"


def test_the_detectors_find_a_loop_and_an_arrow_up() -> None:
    loop = {"ladpipe.a": {"ladpipe.b"}, "ladpipe.b": {"ladpipe.c"}, "ladpipe.c": {"ladpipe.a"}, "ladpipe.d": set()}
    assert cycles(loop) == [["ladpipe.a", "ladpipe.b", "ladpipe.c"]]
    assert cycles({"ladpipe.a": {"ladpipe.a"}}) == [["ladpipe.a"]]
    assert cycles({"ladpipe.a": {"ladpipe.b"}, "ladpipe.b": set()}) == []
    assert arrows_up({"ladpipe.runtime.x": {"ladpipe.sync.y"}}) == [
        "ladpipe.runtime.x (('runtime',)) imports ladpipe.sync.y (('sync', 'replay'))"
    ]
    assert arrows_up({"ladpipe.sim.x": {"ladpipe.ingest.y"}}), "two packages of one layer are independent"
    assert arrows_up({"ladpipe.sync.x": {"ladpipe.runtime.y", "ladpipe.sync.z"}}) == []
    graph = import_graph(ALLOWED)
    graph["ladpipe.io"] = {*graph["ladpipe.io"], "ladpipe.report.build"}  # report.build imports io back
    assert any({"ladpipe.io", "ladpipe.report.build"} <= set(loop) for loop in cycles(graph))
    assert any(line.startswith("ladpipe.io (") for line in arrows_up(graph))


def test_the_graph_reads_every_kind_of_import() -> None:
    graph = import_graph()
    assert "ladpipe.dataset.layout" in graph["ladpipe.report.timing"]  # inside a function
    assert "ladpipe.ingest.session" in graph["ladpipe.ingest"]  # in the package's __getattr__
    assert "ladpipe.learn.tuning" in graph["ladpipe.learn"]  # importlib.import_module(f"ladpipe.learn.{...}")
    assert "ladpipe.runtime.observation" in graph["ladpipe.replay.record"]  # under if TYPE_CHECKING
    assert "ladpipe.sync" in graph["ladpipe.dataset.build"]  # importing ladpipe.sync.plan runs ladpipe.sync
    assert "ladpipe.sync" not in graph["ladpipe.sync.stage"]  # its own package is already running
