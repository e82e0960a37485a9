"""The layering rules, read from the source (no bpy needed): core and its tests never import bpy; props and
schema import nothing from operators/ or ui/."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def imported_modules(path: Path) -> set[str]:
    """Absolute or package-relative names imported by ``path`` ('..operators.base' -> '..operators.base')."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = "." * node.level + (node.module or "")
            names.add(base)
            names.update(f"{base}.{alias.name}" if node.module else f"{base}{alias.name}" for alias in node.names)
    return names


@pytest.mark.parametrize("path", sorted([*(REPO / "core").glob("*.py"), *(REPO / "tests" / "core").glob("*.py")]),
                         ids=lambda p: str(p.relative_to(REPO)))
def test_core_and_its_tests_never_import_bpy(path):
    bad = {name for name in imported_modules(path) if name.split(".")[0] in ("bpy", "bpy_extras", "mathutils")}
    assert not bad, f"{path.name} imports {sorted(bad)}"


@pytest.mark.parametrize("name", ["props.py", "schema.py"])
def test_props_and_schema_import_nothing_from_operators_or_ui(name):
    bad = {n for n in imported_modules(REPO / name) if n.lstrip(".").split(".")[0] in ("operators", "ui")}
    assert not bad, f"{name} imports {sorted(bad)}"


def test_schema_does_not_import_bpy():
    assert not {n for n in imported_modules(REPO / "schema.py") if n.split(".")[0] == "bpy"}


def test_the_rule_checker_sees_imports():
    sample = REPO / "operators" / "base.py"
    assert "bpy" in imported_modules(sample) and "..schema" in imported_modules(sample)


def operator_graph(operators: Path) -> dict[str, set[str]]:
    """The import graph of the ``operators`` package: each module (a sub-package counts as one, its files
    together) -> the sibling modules it imports anywhere in its files. Function-level (lazy) imports count, so a
    cycle cannot hide behind one."""
    def node(path: Path) -> str:
        return path.relative_to(operators).parts[0].removesuffix(".py")

    files = [p for p in operators.rglob("*.py") if p != operators / "__init__.py"]
    names = {node(p) for p in files}
    graph: dict[str, set[str]] = {name: set() for name in names}
    for path in files:
        depth = len(path.relative_to(operators).parts)          # 1: operators/x.py, 2: operators/pkg/y.py
        for name in imported_modules(path):
            level = len(name) - len(name.lstrip("."))
            if level != depth:
                continue                                        # not a sibling in operators/ (core, bpy, ...)
            target = name.lstrip(".").split(".")[0]
            if target in names and target != node(path):
                graph[node(path)].add(target)
    return graph


def import_cycle(graph: dict[str, set[str]]) -> list[str]:
    """A cycle of ``graph`` (module -> modules it imports) as a path that ends where it starts; [] if none."""
    done, stack = set(), []

    def visit(node):
        if node in stack:
            return [*stack[stack.index(node):], node]
        if node in done:
            return []
        stack.append(node)
        for child in sorted(graph.get(node, ())):
            cycle = visit(child)
            if cycle:
                return cycle
        stack.pop()
        done.add(node)
        return []

    for start in sorted(graph):
        cycle = visit(start)
        if cycle:
            return cycle
    return []


def test_the_cycle_finder_finds_cycles():
    assert import_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert import_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert import_cycle({"a": {"a"}}) == ["a", "a"]


def test_the_operator_import_graph_is_acyclic_lazy_imports_included():
    graph = operator_graph(REPO / "operators")
    assert {"model", "backups", "snapshot", "model_data", "blend_data"} <= set(graph)
    assert "snapshot" in graph["backups"] and "live" not in graph["backups"]     # the graph sees what it should
    cycle = import_cycle(graph)
    assert not cycle, "operators/ import cycle: " + " -> ".join(cycle)
