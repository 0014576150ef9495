"""Imports inside m3l/ go one way: no module may reach itself through its own imports.

A cycle works only while every import in it stays where it is (inside a function, under
TYPE_CHECKING, below a definition); moving one line then breaks the package at import time. The
graph therefore counts every ``import`` and ``from`` statement of a module, at module level, in
functions and under ``if TYPE_CHECKING``, read with ``ast`` so that nothing is executed.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "m3l"


def module_names() -> dict[str, Path]:
    """Dotted name -> file of every module of the package (a package is its __init__.py)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _known(name: str, modules: dict[str, Path]) -> str | None:
    """The module ``name`` lands in: itself, or its longest prefix that is a module of ours."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph() -> dict[str, set[str]]:
    modules = module_names()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = name.split(".")
                    anchor = anchor[: len(anchor) - node.level + (1 if is_package else 0)]
                    base = ".".join([*anchor, *([base] if base else [])])
                # ``from m3l import aggregate`` imports the submodule; ``from m3l.x import f`` m3l.x.
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                           for alias in node.names]
            for target in targets:
                hit = _known(target, modules)
                if hit is not None and hit != name:
                    graph[name].add(hit)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a -> ... -> a) through every strongly connected component larger than one."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def visit(node: str) -> None:  # Tarjan; the package has tens of modules, recursion is fine
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = set()
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.add(top)
                if top == node:
                    break
            if len(component) > 1:
                components.append(component)

    for node in sorted(graph):
        if node not in index:
            visit(node)

    cycles = []
    for component in components:
        start = min(component)
        # breadth-first inside the component: the shortest way from start back to start
        previous: dict[str, str] = {}
        frontier, seen, end = [start], {start}, None
        while frontier and end is None:
            nxt_frontier = []
            for node in frontier:
                for nxt in sorted(graph[node] & component):
                    if nxt == start:
                        end = node
                        break
                    if nxt not in seen:
                        seen.add(nxt)
                        previous[nxt] = node
                        nxt_frontier.append(nxt)
                if end is not None:
                    break
            frontier = nxt_frontier
        path = [start]
        node = end
        while node != start:
            path.insert(1, node)
            node = previous[node]
        cycles.append([*path, start])
    return cycles


def test_the_graph_sees_the_package() -> None:
    graph = import_graph()
    assert "m3l.spec.schema" in graph and "m3l.envs.insertion" in graph
    assert "m3l.spec.schema" in graph["m3l.spec.load"]


def test_cycle_finder_reports_a_cycle() -> None:
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_in_the_package() -> None:
    cycles = find_cycles(import_graph())
    assert not cycles, ("import cycles in m3l/ (one per group of modules that reach each other; "
                        "the schema belongs in m3l.spec.schema, which imports no stage):\n"
                        + "\n".join(" -> ".join(c) for c in cycles))


# The pipeline, lowest layer first. A module may import its own layer and the ones below it, never
# one above: the schema never needs the trainer, the trainer never the report. Commands (the
# top-level modules a user runs with ``python -m m3l.<command>``) sit above every stage.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("m3l", "m3l.atomic", "m3l.files", "m3l.catalog", "m3l.methods", "m3l.plugins")),
    ("components", ("m3l.envs", "m3l.models", "m3l.algo")),
    ("spec", ("m3l.spec",)),
    ("runs", ("m3l.runs",)),
    ("evaluation", ("m3l.evaluation",)),
    ("tables", ("m3l.tables",)),
    ("figures", ("m3l.figures",)),
    ("commands", ("m3l.run", "m3l.evaluate", "m3l.report", "m3l.calibrate", "m3l.checkpoint",
                  "m3l.demo")),
]


def layer_of(module: str) -> int:
    """Index in LAYERS of the longest prefix that names ``module``'s place."""
    best, best_len = None, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            matches = module == prefix or (prefix != "m3l" and module.startswith(prefix + "."))
            if matches and len(prefix) > best_len:
                best, best_len = i, len(prefix)
    if best is None:
        raise AssertionError(f"{module} has no layer: add it (or its package) to LAYERS in {__file__}")
    return best


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    return sorted(f"{a} ({LAYERS[layer_of(a)][0]}) imports {b} ({LAYERS[layer_of(b)][0]})"
                  for a, targets in graph.items() for b in targets if layer_of(b) > layer_of(a))


def test_every_module_has_a_layer() -> None:
    for module in import_graph():
        layer_of(module)


def test_layer_check_catches_an_upward_import() -> None:
    assert upward_imports({"m3l.spec.schema": {"m3l.runs.train"}, "m3l.runs.train": set()}) == [
        "m3l.spec.schema (spec) imports m3l.runs.train (runs)"]
    assert upward_imports({"m3l.runs.train": {"m3l.spec.schema"}, "m3l.spec.schema": set()}) == []


def test_imports_go_down_the_pipeline() -> None:
    """Counts imports inside functions too: a lazy import up the pipeline is still a layer broken."""
    bad = upward_imports(import_graph())
    assert not bad, "imports up the pipeline (lower layers never import higher ones):\n" + "\n".join(bad)
