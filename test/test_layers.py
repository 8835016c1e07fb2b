"""The layers of docs/architecture.md, checked from the source.

The import graph is built from every ``import`` statement of ``gravsnake_control`` and
``gravsnake_sim`` (``ast``, imports inside functions included), one node a module. An edge goes to
the module an import names: ``from gravsnake_control.laws import move`` is an edge to
``gravsnake_control.laws.move``; ``from gravsnake_control.laws import LAWS`` one to the package
``gravsnake_control.laws`` (its ``__init__``). The tests fail, naming the modules, on a circle and
on an import from a lower layer into a higher one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("gravsnake_control", "gravsnake_sim")

# A module's layer and the layers it may import. The base modules (units, errors) serve all.
BELOW = {
    "base": set(),
    "robot": {"base"},
    "geometry": {"base", "robot"},
    "laws": {"base", "robot"},
    "core": {"base", "robot", "geometry", "laws"},
    "hardware": {"base", "robot"},
    "sim": {"base", "robot", "geometry", "laws", "core", "hardware"},
    "ros": {"base", "robot", "geometry", "laws", "core", "hardware"},
    "sim_node": {"base", "robot", "geometry", "laws", "core", "hardware", "sim", "ros"},
    "app": {"base", "robot", "geometry", "laws", "core", "ros", "sim"},   # sim: gravsnake campaign
}


def layer_of(module: str) -> str:
    parts = module.split(".")
    if parts[0] == "gravsnake_sim":
        return "sim_node" if parts[-1] in ("sim_node", "canopen_node") else "sim"
    if len(parts) == 1 or parts[1] in ("units", "errors"):
        return "base"
    return parts[1]


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph(root: Path, packages=PACKAGES) -> dict[str, dict[str, int]]:
    """Every module of ``packages`` under ``root`` -> {imported module of ours: line}."""
    files = {module_name(p, root): p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}
    graph: dict[str, dict[str, int]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        edges: dict[str, int] = {}
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".")
                    base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                    pkg = ".".join(base + ([node.module] if node.module else []))
                else:
                    pkg = node.module or ""
                for a in node.names:
                    sub = f"{pkg}.{a.name}"
                    targets.append(sub if sub in files else pkg)
            for t in targets:
                if t.split(".")[0] in packages and t != mod:
                    if t not in files:
                        raise AssertionError(f"{path}:{node.lineno} imports {t}, which is not a module of ours")
                    edges.setdefault(t, node.lineno)
        graph[mod] = edges
    return graph


def circle_groups(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected groups of two or more modules (each reaches every other), sorted."""
    index, low, stack, on, groups = {}, {}, [], set(), []

    def visit(v):                      # Tarjan's algorithm, recursive (the graph has ~70 nodes)
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(groups)


def circles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """For each group of :func:`circle_groups`, a shortest circle through its first module (a list
    of modules, the first repeated last)."""
    found = []
    for group in circle_groups(graph):
        start, members = group[0], set(group)
        paths, seen = [[start]], {start}
        while paths:
            path = paths.pop(0)
            nxt = [w for w in graph[path[-1]] if w in members]
            if start in nxt:
                found.append(path + [start])
                break
            for w in sorted(nxt):
                if w not in seen:
                    seen.add(w)
                    paths.append(path + [w])
    return found


def upward(graph: dict[str, dict[str, int]]) -> list[str]:
    bad = []
    for mod, edges in sorted(graph.items()):
        for target, line in sorted(edges.items()):
            a, b = layer_of(mod), layer_of(target)
            if a != b and b not in BELOW[a]:
                bad.append(f"{mod} ({a}, line {line}) imports {target} ({b})")
    return bad


def test_no_import_circle():
    graph = import_graph(ROOT)
    found = circles(graph)
    groups = circle_groups(graph)
    assert not found, "import circles:\n" + "\n".join(
        f"{' -> '.join(c)}  (modules in circles with it: {', '.join(g)})" for c, g in zip(found, groups))


def test_no_import_from_a_higher_layer():
    bad = upward(import_graph(ROOT))
    assert not bad, "imports against the layers (docs/architecture.md):\n" + "\n".join(bad)


def test_every_module_has_a_known_layer():
    for mod in import_graph(ROOT):
        assert layer_of(mod) in BELOW, f"{mod}: no layer (add its folder to BELOW and docs/architecture.md)"


# ROS's Python packages (every *_msgs package counts too)
ROS_PACKAGES = {"rclpy", "rosidl_runtime_py", "rcl_interfaces", "builtin_interfaces", "unique_identifier_msgs",
                "gravsnake_interfaces", "launch", "launch_ros"}   # (ament_index_python finds files: allowed)


def test_no_rclpy_below_the_ros_layer():
    """The core and everything under it never import rclpy (nor do the plants and the runner)."""
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            mod = module_name(path, ROOT)
            if layer_of(mod) in ("ros", "app", "sim_node"):
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                assert not any(n.split(".")[0] in ROS_PACKAGES or n.split(".")[0].endswith("_msgs")
                               for n in names), f"{mod}:{node.lineno} imports {names} below the ros layer"


@pytest.fixture
def tree(tmp_path):
    def write(files: dict[str, str]) -> Path:
        for name, text in files.items():
            p = tmp_path / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text)
        return tmp_path
    return write


def test_the_checks_find_a_circle_through_an_import_inside_a_function(tree):
    root = tree({
        "gravsnake_control/__init__.py": "",
        "gravsnake_control/laws/__init__.py": "from gravsnake_control.laws import fast\nLAWS = {}\n",
        "gravsnake_control/laws/move.py": "def f():\n    from gravsnake_control.laws.fast import g\n",
        "gravsnake_control/laws/fast.py": "from gravsnake_control.laws import move\n",
        "gravsnake_control/laws/precise.py": "from gravsnake_control.laws import LAWS\n",
        "gravsnake_sim/__init__.py": "",
    })
    found = circles(import_graph(root))
    assert sorted(map(tuple, found)) == [
        ("gravsnake_control.laws.fast", "gravsnake_control.laws.move", "gravsnake_control.laws.fast")]
    # the registry imported from a module it does not import itself is no circle
    assert "gravsnake_control.laws" in import_graph(root)["gravsnake_control.laws.precise"]


def test_the_checks_find_an_upward_import(tree):
    root = tree({
        "gravsnake_control/__init__.py": "",
        "gravsnake_control/laws/__init__.py": "",
        "gravsnake_control/laws/precise.py": "def simulate():\n    from gravsnake_sim.closed_loop import run\n",
        "gravsnake_control/core/__init__.py": "",
        "gravsnake_control/core/controller.py": "",
        "gravsnake_control/robot/__init__.py": "",
        "gravsnake_control/robot/model.py": "from gravsnake_control.core import controller\n",
        "gravsnake_sim/__init__.py": "",
        "gravsnake_sim/closed_loop.py": "from gravsnake_control.core.controller import Controller\n",
    })
    assert upward(import_graph(root)) == [
        "gravsnake_control.laws.precise (laws, line 2) imports gravsnake_sim.closed_loop (sim)",
        "gravsnake_control.robot.model (robot, line 1) imports gravsnake_control.core.controller (core)",
    ]
    assert not circles(import_graph(root))


# ------------------------------------------------------------------ classes one person can hold
LONGEST_CLASS = 500      # lines, from the class statement to its last line
MOST_FIELDS = 40         # of a dataclass, inherited ones included


def test_no_class_longer_than_500_lines():
    long = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > LONGEST_CLASS:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: "
                                f"{node.end_lineno - node.lineno + 1} lines")
    assert not long, f"classes over {LONGEST_CLASS} lines:\n" + "\n".join(long)


def test_no_dataclass_with_more_than_40_fields():
    import dataclasses
    import importlib

    big = []
    for mod in sorted(import_graph(ROOT)):
        for name, obj in vars(importlib.import_module(mod)).items():
            if (isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == mod
                    and len(dataclasses.fields(obj)) > MOST_FIELDS):
                big.append(f"{mod}.{name}: {len(dataclasses.fields(obj))} fields")
    assert not big, f"dataclasses over {MOST_FIELDS} fields:\n" + "\n".join(big)
