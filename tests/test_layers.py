"""The shape of the package, read from every module's imports (ARCHITECTURE.md):

- layers, innermost first: protocol -> the shared core (panovine/) -> the drivers (host, sim, policy and
  the firmware's Python side) -> the app ring; a module imports only its own layer and layers inside it;
- the drivers never import each other: what they share lives in the core, what combines them in the ring;
- nothing imports the ring except the ring itself and the `python -m panovine` entry point;
- no module loads another by name (importlib.import_module, __import__; importlib.metadata reads package
  versions and is fine), and no two modules import each other, even
  through a chain or inside a function.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# pyproject.toml's package map (read by hand: tomllib needs Python 3.11, the package supports 3.10)
_PACKAGE_MAP = re.search(r"^package-dir = \{(.*)\}$", (ROOT / "pyproject.toml").read_text(), re.M).group(1)
PACKAGE_DIRS = dict(re.findall(r'"([\w.]+)" = "([\w/]+)"', _PACKAGE_MAP))
DRIVERS = ("panovine.host", "panovine.sim", "panovine.policy", "panovine.firmware")
RANK = {"panovine.protocol": 0, "panovine": 1, **{d: 2 for d in DRIVERS}, "panovine.app": 3}
ENTRY_POINTS = {"panovine.__main__"}


def modules() -> dict[str, Path]:
    """Every module of the distribution: dotted name -> file."""
    found = {}
    for package, folder in PACKAGE_DIRS.items():
        for path in sorted((ROOT / folder).glob("*.py")):
            found[package if path.stem == "__init__" else f"{package}.{path.stem}"] = path
    return found


MODULES = modules()


def package_of(module: str) -> str:
    """The layer package a module belongs to (the longest package-dir prefix)."""
    return max((p for p in PACKAGE_DIRS if module == p or module.startswith(p + ".")), key=len)


def imports(module: str, path: Path) -> list[tuple[str, int]]:
    """(imported module, line) for every import in the file, at any depth, resolved to modules of ours."""
    tree = ast.parse(path.read_text(), str(path))
    is_package = path.stem == "__init__"
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")
                anchor = parts if is_package else parts[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            # `from package import module` imports the module; `from module import name` the module.
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in MODULES:
                name = name.rpartition(".")[0]
            if name and name != module:
                found.append((name, node.lineno))
    return found


GRAPH = {module: imports(module, path) for module, path in MODULES.items()}


def test_every_top_level_folder_is_a_package_of_the_distribution():
    assert set(PACKAGE_DIRS) == set(RANK), "a package without a layer rank (or a rank without a package)"
    assert "panovine.app" in PACKAGE_DIRS and PACKAGE_DIRS["panovine.app"] == "app"
    assert len(MODULES) > 50  # the parser found the tree


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_inward(module):
    mine = package_of(module)
    wrong = []
    for target, line in GRAPH[module]:
        theirs = package_of(target)
        if theirs == mine:
            continue
        if theirs == "panovine.app" and module not in ENTRY_POINTS:
            wrong.append(f"line {line}: {target} (nothing imports the app ring)")
        elif RANK[theirs] > RANK[mine] and module not in ENTRY_POINTS:
            wrong.append(f"line {line}: {target} (an outer layer)")
        elif RANK[theirs] == RANK[mine]:
            wrong.append(f"line {line}: {target} (drivers do not import each other)")
    assert not wrong, f"{module} ({MODULES[module].relative_to(ROOT)}) imports " + "; ".join(wrong)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_is_loaded_by_name(module):
    tree = ast.parse(MODULES[module].read_text())
    loaders = [node.lineno for node in ast.walk(tree)
               if (isinstance(node, ast.Import) and any(a.name == "importlib" for a in node.names))
               or (isinstance(node, ast.ImportFrom) and node.module == "importlib")
               or (isinstance(node, ast.Name) and node.id == "__import__")]
    assert not loaders, f"{module} loads modules by name at line(s) {loaders}"


def test_no_import_cycles():
    """Tarjan's strongly connected components over the module graph: every component is one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target, _ in GRAPH[node]:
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
            if len(component) > 1:
                cycles.append(sorted(component))

    for module in MODULES:
        if module not in index:
            visit(module)
    assert not cycles, f"modules that import each other: {cycles}"


def test_the_checker_sees_a_violation():
    """The reader resolves absolute, relative and in-function imports, so the rules above can fail."""
    fake = ROOT / "build" / "layer_check_probe.py"
    fake.parent.mkdir(exist_ok=True)
    fake.write_text("from panovine.app import loop\nfrom . import robot\n\ndef f():\n    import panovine.host.spool\n")
    try:
        found = dict(imports("panovine.sim.probe", fake))
    finally:
        fake.unlink()
    assert found == {"panovine.app.loop": 1, "panovine.sim.robot": 2, "panovine.host.spool": 5}
    assert package_of("panovine.app.loop") == "panovine.app" and package_of("panovine.host.spool") in DRIVERS
