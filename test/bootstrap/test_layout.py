"""The layout stays: every import in trpl_ros/ points down, and no modules import each other.

An AST walk over the package (no module is imported, so a violation cannot hide behind an
import error). Layers, top to bottom: cli -> nodes -> {sim, control} -> {robot, learning};
``control`` never imports ``sim`` (it runs against a real Panda), ``learning`` imports neither
(a policy does not know MuJoCo exists), ``robot`` imports nothing of trpl_ros, and nothing
imports ``nodes`` or ``cli`` from below. Function-local (lazy) imports count: they are edges of
the design all the same. docs/architecture.md draws the loop these folders implement.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "trpl_ros"

ALLOWED = {
    "robot": {"robot"},
    "skills": {"skills"},
    "learning": {"learning"},
    "control": {"control", "robot"},
    "sim": {"sim", "control", "robot", "learning"},
    "nodes": {"nodes", "sim", "control", "robot", "learning", "skills"},
    "cli": {"cli", "nodes", "sim", "control", "robot", "learning", "skills"},
}
"""Subpackage -> the subpackages its modules may import (``trpl_ros`` itself: anyone)."""


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_modules(path: pathlib.Path) -> set[str]:
    """The trpl_ros modules ``path`` imports (``from pkg import sub`` counts as ``pkg.sub``)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            subs = [f"{source}.{alias.name}" for alias in node.names]
            found.update(sub for sub in subs if is_module(sub))
            if not all(is_module(sub) for sub in subs):
                found.add(source)
    return {m for m in found if m == "trpl_ros" or m.startswith("trpl_ros.")}


def import_graph() -> dict[str, set[str]]:
    return {module_name(p): imported_modules(p) for p in sorted(PACKAGE.rglob("*.py"))}


def layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_every_subpackage_has_a_layer():
    packages = {p.parent.name for p in PACKAGE.glob("*/__init__.py")}
    assert packages == set(ALLOWED), "add the new subpackage to ALLOWED (and docs/architecture.md)"


def test_imports_point_down():
    upward = []
    for module, targets in import_graph().items():
        if layer(module) is None:
            continue
        for target in sorted(targets):
            if layer(target) is not None and layer(target) not in ALLOWED[layer(module)]:
                upward.append(f"{module} imports {target}")
    assert not upward, "imports against the layering (move the code down, or the import up):\n" + "\n".join(upward)


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of ``graph`` with more than one module (or a self-loop)."""
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(node):  # Tarjan's algorithm
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph.get(node, ()):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1 or node in graph.get(node, ()):
                cycles.append(sorted(component))

    for module in graph:
        if module not in index:
            visit(module)
    return cycles


def test_no_circular_imports():
    cycles = import_cycles(import_graph())
    assert not cycles, f"modules that import each other (break the cycle): {cycles}"


def test_the_cycle_check_finds_cycles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert sorted(import_cycles(graph)) == [["a", "b", "c"], ["e"]]


@pytest.mark.parametrize("source, target", [
    ("from trpl_ros.sim.simulator import PandaSim", "trpl_ros.sim.simulator"),
    ("from trpl_ros.sim import tasks", "trpl_ros.sim.tasks"),
    ("from trpl_ros.robot import HOME_Q", "trpl_ros.robot"),
])
def test_the_walk_sees_imports(tmp_path, source, target, monkeypatch):
    # A guard against a walk that sees nothing (and so can never fail).
    fake = PACKAGE / "control" / "pd_gravity.py"
    monkeypatch.setattr(pathlib.Path, "read_text", lambda self, *a, **k: source)
    assert imported_modules(fake) == {target}
