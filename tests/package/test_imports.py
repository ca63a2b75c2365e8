"""normsim's modules import each other without cycles (function-level imports included:
a cycle hidden inside a function is still two modules that cannot be understood apart)."""
from __future__ import annotations

import ast
from pathlib import Path

from paths import ROOT

PACKAGE = ROOT / "normsim"

# Cycles accepted for now, each with the reason beside it (today: none).
KNOWN_CYCLES: set[frozenset[str]] = set()  # none: a new cycle fails this test


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute module an ``from X import ...`` names (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def known(name: str, modules: set[str]) -> str | None:
    """``name`` or its longest prefix that is a normsim module (``normsim.x.y.attr`` -> ``normsim.x.y``)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {module_name(p) for p in paths}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for path in paths:
        module = module_name(path)
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = resolve(node, module, path.name == "__init__.py")
                # ``from normsim.x import y`` imports normsim.x, and normsim.x.y if that is a module
                targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
            for target in targets:
                if target.startswith("normsim"):
                    found = known(target, modules)
                    if found and found != module:
                        graph[module].add(found)
    # importing normsim.a.b runs normsim.a's __init__ first; that edge is Python's, not a cycle of ours
    return {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's components with more than one module: each one is an import cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(component)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return components


def test_no_import_cycles() -> None:
    cycles = [sorted(c) for c in strongly_connected(import_graph()) if frozenset(c) not in KNOWN_CYCLES]
    assert not cycles, f"import cycles in normsim: {cycles}"


def test_the_checker_sees_a_cycle_inside_a_function() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert strongly_connected(graph) == [{"a", "b", "c"}]
    # a function-level import is an edge: cli imports the training module only inside its commands
    assert "normsim.training" in import_graph()["normsim.cli"]


# The learners' contract is the ground floor: a learner author reads it without the simulator.
LEARNERS_MAY_IMPORT = ("normsim.core", "normsim.planning", "normsim.errors", "normsim.learners")


def test_learners_import_only_the_ground_floor() -> None:
    graph = import_graph()
    outside = {(module, target) for module, targets in graph.items() if module.startswith("normsim.learners")
               for target in targets if target != "normsim" and not target.startswith(LEARNERS_MAY_IMPORT)}
    assert not outside, f"learners importing past core/planning/errors: {sorted(outside)}"
    core = {(module, target) for module, targets in graph.items() if module.startswith("normsim.core")
            for target in targets if not target.startswith("normsim.core")}
    assert not core, f"normsim.core must import nothing of normsim: {sorted(core)}"


def test_the_learner_interface_loads_no_simulator() -> None:
    import subprocess
    import sys

    probe = ("import sys, normsim.learners.base; "
             "print(sorted(m for m in sys.modules if m.startswith(('normsim.worlds', 'pettingzoo', 'normsim.ontology'))))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                          cwd=PACKAGE.parent, env={**__import__("os").environ, "PYTHONPATH": str(PACKAGE.parent)})
    assert done.stdout.strip() == "[]", done.stdout
