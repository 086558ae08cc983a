"""Package layering: every arrow points one way (ARCHITECTURE.md).

The import graph is read from the sources with ``ast`` (every import, also
the ones inside functions), so a new upward or cyclic import fails here.

    calib_cli    -> firmware_sim, codegen, calib   (the CLI wires them together)
    firmware_sim -> codegen, calib                 (figures, the EPK/ABI version)
    codegen      -> calib                          (the map dataset)
    calib        -> nothing of ours                (numerics and configuration)

codegen reads the loop's C sources as package data of ``firmware_sim.c``
(``importlib.resources``), which is no import of its code.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("calib", "calib_cli", "campaign", "codegen", "firmware_sim")
#: What each package may import (besides itself).
ALLOWED = {
    "calib": set(),
    "codegen": {"calib"},
    "firmware_sim": {"calib", "codegen"},
    "campaign": {"calib", "codegen", "firmware_sim"},
    "calib_cli": {"calib", "campaign", "codegen", "firmware_sim"},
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
