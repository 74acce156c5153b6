"""The package's layout follows the data flow: read from the source's imports.

Every import is counted, at module level, inside functions and under TYPE_CHECKING alike:
an arrow that only the type checker follows is still an arrow a reader must follow.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# the installed names of the source folders (pyproject.toml's package-dir)
FOLDERS = {
    "roverd": ROOT / "roverd",
    "roverd.drivers": ROOT / "drivers",
    "roverd.tools": ROOT / "tools",
}

# who may import whom. "base" is roverd's own top-level modules (config, messages, errors,
# geodesy, ...); "app" the ones that wire the layers into programs. tools/ may import
# anything; a layer or an arrow not listed here is refused.
MAY_IMPORT = {
    "drivers": set(),
    "control": set(),
    "base": {"control", "drivers"},
    "log": {"base", "control", "drivers"},
    "loop": {"base", "control", "log", "drivers"},
    "link": {"base", "loop", "drivers"},
    "sim": {"base", "control", "log", "loop", "drivers"},
    "app": {"base", "control", "log", "loop", "link", "sim", "drivers"},
}
APP = {"roverd.daemon", "roverd.cli", "roverd.replay"}


def _module_files() -> Iterator[tuple[str, Path]]:
    for package, folder in FOLDERS.items():
        for path in sorted(folder.rglob("*.py")):
            relative = path.relative_to(folder)
            if relative.parts[0] in ("drivers", "tools") and package == "roverd":
                continue  # the links roverd/drivers and roverd/tools: their own folders
            if package == "roverd.tools" and relative.parts[0] == "dev":
                continue  # not installed: benchmarks, rigs, fuzzers
            parts = relative.with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join((package, *parts)), path


def _imports(module: str, path: Path) -> set[str]:
    names: set[str] = set()
    is_package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base if is_package else base[:-1]
                base = base[: len(base) - node.level + 1]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            names.add(prefix)
            names.update(f"{prefix}.{alias.name}" for alias in node.names)
    return names


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = dict(_module_files())
    edges: dict[str, set[str]] = {}
    for module, path in modules.items():
        edges[module] = {
            name for name in _imports(module, path) if name in modules and name != module
        }
    return edges


def _layer(module: str) -> str:
    if module in APP:
        return "app"
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or parts[1:] in (["drivers"], ["tools"]) else "base"


def _cycle(edges: dict[str, set[str]]) -> list[str]:
    """One import cycle, as the modules along it, or [] (depth-first, three colours)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str]:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return []

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return []


def test_the_graph_is_read(graph: dict[str, set[str]]) -> None:
    # a reader that found no arrows would pass every test below
    assert "roverd.loop.rover" in graph
    assert "roverd.loop.dispatch" in graph["roverd.loop.rover"]
    assert "roverd.control.adaptive" in graph["roverd.loop.rover"]
    assert len(graph) > 80


def test_no_import_cycle_among_modules(graph: dict[str, set[str]]) -> None:
    assert _cycle(graph) == []


def test_every_module_is_in_a_known_layer(graph: dict[str, set[str]]) -> None:
    assert {_layer(module) for module in graph} - {"tools"} == set(MAY_IMPORT)


def test_the_cycle_finder_finds_one() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_among_layers(graph: dict[str, set[str]]) -> None:
    layers: dict[str, set[str]] = {}
    for module, targets in graph.items():
        layers.setdefault(_layer(module), set()).update(
            _layer(t) for t in targets if _layer(t) != _layer(module)
        )
    assert _cycle(layers) == []


@pytest.mark.parametrize("layer", sorted(MAY_IMPORT))
def test_each_layer_imports_only_what_it_may(graph: dict[str, set[str]], layer: str) -> None:
    assert any(_layer(module) == layer for module in graph)  # the rule is about something
    allowed = MAY_IMPORT[layer] | {layer}
    wrong = sorted(
        f"{module} -> {target}"
        for module, targets in graph.items()
        if _layer(module) == layer
        for target in targets
        if _layer(target) not in allowed
    )
    assert wrong == []


def test_nothing_but_the_shipped_programs_imports_tools() -> None:
    """The daemon (everything outside tools/) imports nothing from tools/, by any name."""
    found = []
    for module, path in _module_files():
        if _layer(module) == "tools":
            continue
        for name in _imports(module, path):
            if name.startswith(("roverd.tools", "tools")):
                found.append(f"{module} -> {name}")
    assert found == []


def test_shipped_programs_do_not_import_the_dev_tools() -> None:
    found = [
        f"{module} -> {name}"
        for module, path in _module_files()
        for name in _imports(module, path)
        if name.startswith(("tools.dev", "roverd.tools.dev"))
    ]
    assert found == []
