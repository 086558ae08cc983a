"""Package layering: every arrow points one way (ARCHITECTURE.md).

The import graph is read from the sources with ``ast`` (every import, also
the ones inside functions), so a new upward or cyclic import fails here.

    calib_cli    -> campaign, firmware_sim, codegen, calib   (the CLI wires them together)
    bench        -> campaign, firmware_sim, codegen, calib   (the library, never the CLI's internals)
    campaign     -> firmware_sim, codegen, calib
    firmware_sim -> codegen, calib                 (figures, the EPK/ABI version)
    codegen      -> calib                          (the map dataset)
    calib        -> nothing of ours                (numerics and configuration)

Below the packages, no module imports itself through others (a test over
the module graph): what two modules share lives in a third.

codegen reads the loop's C sources as package data of ``firmware_sim.c``
(``importlib.resources``), which is no import of its code.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "calib", "calib_cli", "campaign", "codegen", "firmware_sim")
#: What each package may import (besides itself).
ALLOWED = {
    "calib": set(),
    "codegen": {"calib"},
    "firmware_sim": {"calib", "codegen"},
    "campaign": {"calib", "codegen", "firmware_sim"},
    "calib_cli": {"calib", "campaign", "codegen", "firmware_sim"},
    # bench/startup.py and bench/fast_paths.py run the CLI as a user does (a
    # subprocess), which is no import of it.
    "bench": {"calib", "campaign", "codegen", "firmware_sim"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def package_graph() -> dict[str, dict[str, list[str]]]:
    """Package -> imported package of ours -> the modules that import it."""
    graph = {p: {} for p in PACKAGES}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            for dep in _imports(path) & set(PACKAGES) - {pkg}:
                graph[pkg].setdefault(dep, []).append(str(path.relative_to(REPO)))
    return graph


@pytest.mark.parametrize("pkg", PACKAGES)
def test_no_upward_import(pkg):
    bad = {dep: mods for dep, mods in package_graph()[pkg].items() if dep not in ALLOWED[pkg]}
    assert not bad, f"{pkg} must not import {sorted(bad)}: {bad}"


def test_allowed_arrows_form_no_cycle():
    # Depth-first search over the allowed arrows (and so over every real one).
    state = {}

    def visit(p, path):
        assert state.get(p) != "open", f"cycle: {' -> '.join(path + [p])}"
        if state.get(p) == "done":
            return
        state[p] = "open"
        for q in ALLOWED[p]:
            visit(q, path + [p])
        state[p] = "done"

    for p in PACKAGES:
        visit(p, [])


def test_the_checker_sees_imports():
    """The parser finds a function-level import (the CLI imports firmware_sim lazily)."""
    assert "firmware_sim" in package_graph()["calib_cli"]
    assert "calib" in package_graph()["codegen"]


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_graph() -> dict[str, set[str]]:
    """Module of ours -> the modules of ours it imports (also inside functions;
    ``from pkg import name`` counts as the module ``pkg.name`` where there is one)."""
    paths = {_module_name(p): p for pkg in PACKAGES for p in sorted((REPO / pkg).rglob("*.py"))}
    graph = {}
    for name, path in paths.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                found.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".")[: -node.level] if path.name != "__init__.py" else \
                        name.split(".")[: len(name.split(".")) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module
                found.add(mod)
                found.update(f"{mod}.{alias.name}" for alias in node.names)
        deps = set()
        for dep in found:
            while dep and dep not in paths:
                dep = dep.rpartition(".")[0]
            if dep and dep != name:
                deps.add(dep)
        graph[name] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_module_import_cycle():
    assert _cycles(module_graph()) == []


def test_the_cycle_check_finds_a_cycle():
    """The check sees a circle of two modules (as calib_cli's verify_cmd and
    dcm_verify once were) and one through a package's __init__."""
    assert _cycles({"a.x": {"a.y"}, "a.y": {"a.x"}, "b": set()}) == [["a.x", "a.y"]]
    graph = module_graph()
    assert "calib_cli.verify_common" in graph["calib_cli.dcm_verify"]
    assert "calib.validation_errors" in graph["calib.sensor_config"]
