"""Package layering: every arrow points one way (ARCHITECTURE.md).

The import graph is read from the sources with ``ast`` (every import, also
the ones inside functions), so a new upward or cyclic import fails here.

    calib_cli    -> campaign, firmware_sim, codegen, calib   (the CLI wires them together)
    bench        -> campaign, firmware_sim, codegen, calib   (the library, never the CLI's internals)
    campaign     -> firmware_sim, codegen, calib
    firmware_sim -> codegen, calib                 (figures, the EPK/ABI version)
    codegen      -> calib                          (the map dataset)
    calib        -> nothing of ours                (numerics and configuration)

Inside ``firmware_sim`` the sub-packages are layered the same way:

    evaluation   -> closed_loop, ecu, vehicle   (checks and goals judge runs)
    outputs      -> closed_loop, vehicle        (what a run writes)
    identification -> vehicle                   (the plant fitted to measured traces)
    closed_loop  -> ecu, peers, vehicle         (a loop driving the vehicle; metrics)
    peers        -> ecu                         (the implicit MPC, an ECU loop too)
    ecu, vehicle -> none of the others

Below the packages, no module imports itself through others (a test over
the module graph): what two modules share lives in a third.

codegen reads the loop's C sources as package data of ``firmware_sim.ecu.c``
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


#: What each sub-package of firmware_sim may import of the others.
SUB_ALLOWED = {
    "vehicle": set(),
    "ecu": set(),
    "peers": {"ecu"},
    "closed_loop": {"ecu", "peers", "vehicle"},
    "evaluation": {"closed_loop", "ecu", "vehicle"},
    "outputs": {"closed_loop", "vehicle"},
    "identification": {"vehicle"},
    "sil": {"closed_loop", "ecu", "outputs"},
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


def _sub_arrows() -> dict[str, dict[str, list[str]]]:
    """Sub-package of firmware_sim -> the other sub-packages it imports -> the modules that do."""
    out = {sub: {} for sub in SUB_ALLOWED}
    for mod, deps in module_graph().items():
        parts = mod.split(".")
        if parts[0] != "firmware_sim" or len(parts) < 2:  # a sub-package's __init__ counts as the sub-package
            continue
        for dep in deps:
            d = dep.split(".")
            if d[0] == "firmware_sim" and len(d) >= 2 and d[1] != parts[1]:
                out[parts[1]].setdefault(d[1], []).append(mod)
    return out


def test_firmware_sim_is_sub_packages_only():
    """Every module of firmware_sim lives in one of the sub-packages (a new one's place is chosen, not defaulted)."""
    top = sorted(p.name for p in (REPO / "firmware_sim").glob("*.py") if p.name != "__init__.py")
    assert top == []
    subs = sorted(p.name for p in (REPO / "firmware_sim").iterdir() if (p / "__init__.py").is_file())
    assert subs == sorted(SUB_ALLOWED)


@pytest.mark.parametrize("sub", sorted(SUB_ALLOWED))
def test_firmware_sim_sub_packages_point_one_way(sub):
    bad = {dep: mods for dep, mods in _sub_arrows()[sub].items() if dep not in SUB_ALLOWED[sub]}
    assert not bad, f"firmware_sim.{sub} must not import {sorted(bad)}: {bad}"


def test_firmware_sim_sub_package_arrows_form_no_cycle():
    assert _cycles({k: set(v) for k, v in SUB_ALLOWED.items()}) == []
    assert "ecu" in _sub_arrows()["closed_loop"]  # the checker sees the arrows


def test_the_checker_sees_imports():
    """The parser finds a function-level import (the CLI imports firmware_sim lazily)."""
    assert "firmware_sim" in package_graph()["calib_cli"]
    assert "calib" in package_graph()["codegen"]


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_deps(name: str, is_package: bool, source: str, known) -> set[str]:
    """The modules of ``known`` that the module ``name`` (a package's
    ``__init__`` when ``is_package``) imports in ``source``; relative imports
    resolved as Python does."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                # The anchor is the package itself for an __init__, else the module's package.
                parts = name.split(".") if is_package else name.split(".")[:-1]
                base = parts[: len(parts) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            found.add(mod)
            found.update(f"{mod}.{alias.name}" for alias in node.names)
    deps = set()
    for dep in found:
        while dep and dep not in known:
            dep = dep.rpartition(".")[0]
        if dep and dep != name:
            deps.add(dep)
    return deps


def module_graph() -> dict[str, set[str]]:
    """Module of ours -> the modules of ours it imports (also inside functions;
    ``from pkg import name`` counts as the module ``pkg.name`` where there is one)."""
    paths = {_module_name(p): p for pkg in PACKAGES for p in sorted((REPO / pkg).rglob("*.py"))}
    return {name: _module_deps(name, path.name == "__init__.py", path.read_text(encoding="utf-8"), paths)
            for name, path in paths.items()}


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


def test_relative_imports_resolve_as_python_does():
    known = {"a", "a.b", "a.b.c", "a.b.x", "a.y", "a.y.z"}
    assert _module_deps("a.b.c", False, "from . import x", known) == {"a.b", "a.b.x"}
    assert _module_deps("a.b", True, "from . import x", known) == {"a.b.x"}
    assert _module_deps("a.b.c", False, "from ..y import z", known) == {"a.y", "a.y.z"}
    assert _module_deps("a.b.c", False, "def f():\n    import a.y.z", known) == {"a.y.z"}


def test_the_cycle_check_finds_a_cycle():
    """The check sees a circle of two modules (as calib_cli's verify_cmd and
    dcm_verify once were, and calib.config and calib.sensor_config)."""
    assert _cycles({"a.x": {"a.y"}, "a.y": {"a.x"}, "b": set()}) == [["a.x", "a.y"]]
    graph = module_graph()
    assert "calib_cli.verify_common" in graph["calib_cli.dcm_verify"]
    assert "calib.validation_errors" in graph["calib.sensor_config"]
