"""Each package has one error root, and its ``errors.py`` draws the whole tree."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from types import ModuleType

import pytest

from controller_fw.errors import FirmwareError
from dbc.errors import ContractError
from drive_emulator.errors import EmulatorError
from rig.errors import RigError
from tools.errors import ToolError
from transports.errors import TransportError

ROOTS: dict[str, type[Exception]] = {
    "controller_fw": FirmwareError,
    "dbc": ContractError,
    "drive_emulator": EmulatorError,
    "rig": RigError,
    "tools": ToolError,
    "transports": TransportError,
}
SIGNALS = {
    "rig.session.StopRequestedError",  # a signal ends a session's wait
    "tools.tuning.tuner.BudgetExhaustedError",  # the tuner's budget is spent
    "rig.lockstep._WriteFailed",  # carries a log writer's OSError to run_bench
}
"""Exceptions that carry control flow inside a module, not errors a caller sees."""


def _modules(package: str) -> list[ModuleType]:
    root = importlib.import_module(package)
    names = [info.name for info in pkgutil.walk_packages(root.__path__, f"{package}.")]
    return [root, *(importlib.import_module(name) for name in sorted(names))]


def _exceptions(package: str) -> list[type[BaseException]]:
    """Every exception class defined in ``package`` (re-exports counted once)."""
    found: dict[str, type[BaseException]] = {}
    for module in _modules(package):
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if issubclass(cls, BaseException) and cls.__module__.split(".")[0] == package:
                found[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return list(found.values())


@pytest.mark.parametrize("package", sorted(ROOTS))
def test_every_error_of_a_package_derives_from_its_root(package: str) -> None:
    outside = [f"{cls.__module__}.{cls.__qualname__}" for cls in _exceptions(package)
               if not issubclass(cls, ROOTS[package])
               and f"{cls.__module__}.{cls.__qualname__}" not in SIGNALS]
    assert outside == [], f"{package}: errors outside {ROOTS[package].__name__}: {outside}"


@pytest.mark.parametrize("package", sorted(ROOTS))
def test_the_drawn_tree_names_every_error_of_the_package(package: str) -> None:
    tree = inspect.getdoc(importlib.import_module(f"{package}.errors")) or ""
    missing = [cls.__qualname__ for cls in _exceptions(package)
               if cls.__qualname__ not in tree]
    assert missing == [], f"{package}/errors.py's tree does not name {missing}"
