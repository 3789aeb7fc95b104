"""The package graph is one-way (README, "Package layout"; docs/architecture.md): every import in app/,
function-level ones included, goes from a package to one below it, and no modules import each other in a
circle."""

from __future__ import annotations

import ast
from pathlib import Path

APP = Path(__file__).resolve().parents[1] / "app"

#: Lowest first. A package imports only packages in earlier layers; packages of one layer not each other.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("app", "app.core"),
    ("app.ros2",),
    ("app.robots",),
    ("app.operator",),
    ("app.wire",),
    ("app.recording",),
    ("app.learning",),
    ("app.servo",),
    ("app.teleop",),
    ("app.api", "app.console"),
    ("app.main",),
    ("app.embedded", "app.serve", "app.commands"),
    ("app.sources", "app.experiment"),
    ("app.cli",),
)
#: Clients of the service's sockets: what they may import besides their own package, whatever their layer.
CLIENTS: dict[str, set[str]] = {
    "app.sources": {"app", "app.core", "app.ros2", "app.robots", "app.operator", "app.wire", "app.recording"},
}
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _modules() -> dict[str, Path]:
    out = {}
    for path in APP.rglob("*.py"):
        name = ".".join(("app", *path.relative_to(APP).with_suffix("").parts))
        out[name.removesuffix(".__init__")] = path
    return out


def _package(module: str) -> str:
    return ".".join(module.split(".")[:2])


def import_edges() -> dict[str, dict[str, int]]:
    """module -> {imported app module: line}, every `import` and `from ... import` anywhere in the file."""
    modules = _modules()
    edges: dict[str, dict[str, int]] = {m: {} for m in modules}
    for module, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for name in names:
                while name and name not in modules:
                    name = name.rpartition(".")[0]
                if name and name != module and not module.startswith(name + "."):
                    edges[module].setdefault(name, node.lineno)
    return edges


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_circle_and_passes_a_chain():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_no_modules_import_each_other_in_a_circle():
    edges = import_edges()
    assert _cycles({m: set(ws) for m, ws in edges.items()}) == []


def test_no_packages_import_each_other_in_a_circle():
    graph: dict[str, set[str]] = {}
    for module, imported in import_edges().items():
        for other in imported:
            if _package(other) != _package(module):
                graph.setdefault(_package(module), set()).add(_package(other))
    assert _cycles(graph) == []


def test_every_package_has_a_layer():
    packages = {_package(m) for m in _modules()}
    assert packages - set(RANK) == set(), "add the new package to LAYERS here, and to the README's order"


def test_every_import_goes_down_the_documented_order():
    wrong = []
    for module, imported in import_edges().items():
        here = _package(module)
        for other, line in imported.items():
            there = _package(other)
            if there == here:
                continue
            allowed = there in CLIENTS[here] if here in CLIENTS else RANK.get(there, 99) < RANK.get(here, -1)
            if not allowed:
                wrong.append(f"{module}:{line} imports {other}")
    assert wrong == []
