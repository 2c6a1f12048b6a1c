"""The structure of the house, read from the source's imports (type-only imports included)."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("benchmarks", "bus_observer", "controller_fw", "dbc", "drive_emulator", "hil_tests",
            "rig", "tools", "transports")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(path): path for package in PACKAGES
            for path in sorted((ROOT / package).rglob("*.py"))}


MODULES = _modules()


def _known(name: str) -> str | None:
    """The project module ``name`` is in (a name imported from a module counts as it)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imported(module: str, path: Path) -> Iterator[str]:
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            # a submodule imported from its package is an edge to it alone (the package's
            # __init__ runs for any submodule), any other name an edge to the module it is in
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base
                       for alias in node.names]
        else:
            continue
        for target in targets:
            known = _known(target)
            if known is not None and known != module:
                yield known


GRAPH = {module: set(_imported(module, path)) for module, path in MODULES.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_graph_sees_the_imports_it_pins() -> None:
    """The reading itself: a known runtime import and a known type-only import are edges."""
    assert "drive_emulator.drive" in GRAPH["drive_emulator.attach"]
    assert "drive_emulator.dio" in GRAPH["drive_emulator.homing"]  # under TYPE_CHECKING


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle_in_a_package(package: str) -> None:
    inside = {module: {target for target in targets if target.split(".")[0] == package}
              for module, targets in GRAPH.items() if module.split(".")[0] == package}
    assert _cycles(inside) == []


def test_only_the_assembly_imports_the_drive() -> None:
    """The drive's parts (motion, homing, supervision, NMT slave, live objects, the fault
    injector) see the drive through the protocols they declare, never the ServoDrive class."""
    importers = sorted(module for module, targets in GRAPH.items()
                       if "drive_emulator.drive" in targets
                       and module.startswith("drive_emulator."))
    assert importers == ["drive_emulator.attach"]


def test_the_firmware_never_imports_the_emulator() -> None:
    crossing = sorted((module, target) for module, targets in GRAPH.items()
                      if module.startswith("controller_fw") for target in targets
                      if target.split(".")[0] in ("drive_emulator", "tools", "hil_tests"))
    assert crossing == []


def _crossing(importers: tuple[str, ...], forbidden: tuple[str, ...]) -> list[tuple[str, str]]:
    """The edges from a module of the packages ``importers`` into the packages ``forbidden``."""
    return sorted((module, target) for module, targets in GRAPH.items()
                  if module.split(".")[0] in importers for target in targets
                  if target.split(".")[0] in forbidden)


def test_the_rig_stands_below_the_command_line() -> None:
    """``rig`` builds and runs the machine; the command line is above it, never below."""
    assert _crossing(("rig",), ("tools", "hil_tests", "benchmarks")) == []


def test_the_hil_suite_and_the_benchmarks_get_their_machine_from_the_rig() -> None:
    assert _crossing(("hil_tests", "benchmarks"), ("tools",)) == []


def test_the_packages_below_the_rig_never_import_it() -> None:
    below = ("bus_observer", "controller_fw", "dbc", "drive_emulator", "transports")
    assert _crossing(below, ("rig", "tools", "hil_tests", "benchmarks")) == []
