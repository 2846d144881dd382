"""The layers of the README's Layout hold in the source: who may import whom, and no cycles.

    flowform (pure core) <- flowform_protocol <- flowform_rerun, flowform_services <- flowform_cli

Read from the source with ``ast`` (nothing is imported); the folder of each import package
comes from pyproject.toml's package-dir, the one place it is written.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: package -> packages of this project it may import (besides itself).
ALLOWED = {
    "flowform": set(),
    "flowform_protocol": {"flowform"},
    "flowform_rerun": {"flowform", "flowform_protocol"},
    "flowform_services": {"flowform", "flowform_protocol", "flowform_rerun"},
    "flowform_cli": {"flowform", "flowform_protocol", "flowform_rerun", "flowform_services"},
}


def _modules() -> dict[str, Path]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = config.get("package-dir", {})
    out = {}
    for package in config["packages"]:
        folder = ROOT / folders.get(package, package.replace(".", "/"))
        for path in sorted(folder.glob("*.py")):
            name = package if path.name == "__init__.py" else f"{package}.{path.stem}"
            out[name] = path
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules that ``name`` imports (module-level or inside functions)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            targets = [module] + [f"{module}.{a.name}" for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def test_every_package_is_known_to_the_layer_rules():
    assert {name.split(".")[0] for name in _modules()} == set(ALLOWED)


def test_no_package_imports_a_layer_above_it():
    modules = _modules()
    bad = []
    for name, path in modules.items():
        layer = name.split(".")[0]
        for dep in sorted(_imports(name, path, set(modules))):
            if dep.split(".")[0] not in ALLOWED[layer] | {layer}:
                bad.append(f"{name} imports {dep}")
    assert bad == []


def test_no_import_cycles():
    modules = _modules()
    graph = {name: _imports(name, path, set(modules)) for name, path in modules.items()}
    cycles = []
    state: dict[str, int] = {}  # 1 on the current path, 2 done

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                cycles.append(" -> ".join(path[path.index(dep):] + [dep]))
            elif dep not in state:
                visit(dep, path + [dep])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert cycles == []
