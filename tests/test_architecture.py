"""The package's shape: layers import only downwards, and no module imports itself back
through a cycle, lazy imports inside functions included (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from auvftc.paths import PACKAGE_DIR

#: lower number = lower layer; a module may import its own layer's package and lower ones
LAYERS = {
    "auvftc": 0, "auvftc.errors": 0, "auvftc.paths": 0, "auvftc.config": 0,
    "auvftc.settings": 0,
    "auvftc.model": 1,
    "auvftc.qp": 2,
    "auvftc.observers": 3, "auvftc.controllers": 3,
    "auvftc.fmi": 4,
    "auvftc.standalone": 5,
    "auvftc.experiments": 6,
    "auvftc.bench": 7,
    "auvftc.cli": 8,
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE_DIR.rglob("*.py"):
        parts = ["auvftc", *path.relative_to(PACKAGE_DIR).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Every auvftc module ``name`` imports anywhere in its body (resolved, absolute)."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            # ``from pkg import submodule`` imports the submodule too
            found.update(f"{target}.{a.name}" for a in node.names
                         if f"{target}.{a.name}" in MODULES)
    return {m for m in found if m in MODULES and m != name}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> tuple[str, int]:
    best = max((k for k in LAYERS if module == k or module.startswith(k + ".")), key=len)
    return best, LAYERS[best]


def test_every_module_has_a_layer():
    assert all(_layer(m) for m in MODULES)
    assert len(MODULES) > 40          # the walk found the package, not an empty folder


def test_no_import_cycles():
    """Depth-first search over the whole graph; reports the first cycle found."""
    state: dict[str, int] = {}        # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(GRAPH[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                cycle = visit(n)
                if cycle:
                    return cycle
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(GRAPH):
        if m not in state:
            cycle = visit(m)
            assert cycle is None, " -> ".join(cycle)


def test_the_cycle_detector_sees_a_cycle(monkeypatch):
    """The detector itself can fail: a fake back edge model -> experiments is a cycle."""
    monkeypatch.setitem(GRAPH, "auvftc.model.dynamics",
                        GRAPH["auvftc.model.dynamics"] | {"auvftc.experiments.metrics"})
    with pytest.raises(AssertionError, match="auvftc.model.dynamics"):
        test_no_import_cycles()


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_layers(module):
    pkg, layer = _layer(module)
    for target in GRAPH[module]:
        tpkg, tlayer = _layer(target)
        assert tlayer < layer or tpkg == pkg or tlayer == layer == 0, (
            f"{module} (layer {pkg}) imports {target} (layer {tpkg}): a layer may only "
            "import lower layers (docs/architecture.md)")
