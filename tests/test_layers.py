"""The package's layers: every import goes down (or stays inside its subpackage), so there is no import circle.

CONTRIBUTING.md draws the same layers; a new subpackage gets a line in ``LAYERS``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import torchrl_htse

ROOT = Path(torchrl_htse.__file__).parent

#: Each subpackage (or top-level module) of torchrl_htse and its layer: it may import lower layers only.
LAYERS: dict[str, int] = {
    "_keys": 0,
    "_cores": 0,
    "_provenance": 0,
    "_validation": 0,
    "modules": 1,
    "dpp": 1,
    "objectives": 2,
    "envs": 3,
    "metrics": 3,
    "plotting": 4,
    "archive": 4,
    "video": 5,
    "tasks": 6,
    "collectors": 7,
    "population": 7,
    "data": 7,
    "experiment": 8,
    "htse": 9,
    "baselines": 9,
    "zoo": 10,
    "show": 11,
    "study": 10,
    "comparison": 11,
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The torchrl_htse modules ``path`` imports, anywhere in it (in functions and under TYPE_CHECKING too)."""
    module = _module_name(path)
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.add(name)
            found.update(f"{name}.{alias.name}" for alias in node.names)
    return {name for name in found if name.startswith("torchrl_htse.")}


def _unit(module: str) -> str | None:
    """The first component under torchrl_htse (``tasks`` for ``torchrl_htse.tasks._gym``)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _edges() -> list[tuple[str, str]]:
    edges = []
    for path in sorted(ROOT.rglob("*.py")):
        source = _module_name(path)
        for target in _imports(path):
            edges.append((source, target))
    return edges


def test_every_subpackage_has_a_layer():
    units = {_unit(_module_name(p)) for p in ROOT.rglob("*.py")} - {None}
    assert units <= set(LAYERS), (
        f"give these a layer in LAYERS (and CONTRIBUTING.md): {sorted(units - set(LAYERS))}"
    )


def test_imports_go_down():
    upward = []
    for source, target in _edges():
        a, b = _unit(source), _unit(target)
        if a is None or b is None or a == b:  # the package's own __init__; inside one subpackage
            continue
        if not LAYERS[b] < LAYERS[a]:
            upward.append(f"{source} (layer {LAYERS[a]}) imports {target} (layer {LAYERS[b]})")
    assert not upward, "imports that go up or sideways:\n" + "\n".join(upward)


def test_no_import_circle_inside_a_subpackage():
    graph: dict[str, set[str]] = {}
    for source, target in _edges():
        if _unit(source) == _unit(target) and source != target:
            graph.setdefault(source, set()).add(target)
            graph.setdefault(target, set())
    # a subpackage's __init__ imports its modules; a module importing its own __init__ would close a circle
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                raise AssertionError("import circle: " + " -> ".join([*path[path.index(nxt) :], nxt]))
            if nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])


def test_test_files_have_unique_basenames():
    """pytest imports test files by basename (no __init__.py): two of one name break the collection."""
    tests = Path(__file__).parent
    names: dict[str, list[str]] = {}
    for path in tests.rglob("test_*.py"):
        names.setdefault(path.name, []).append(str(path.relative_to(tests)))
    assert {n: p for n, p in names.items() if len(p) > 1} == {}
