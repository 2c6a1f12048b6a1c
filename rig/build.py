"""Which build is running: pure Python or the optional compiled one (setup.py, mypyc).

The compiled build puts an extension module beside each compiled source file; Python imports
the extension first. A source edited after the build would then not run, so
:func:`stale_modules` names every extension older than its source.
"""

from __future__ import annotations

import importlib.machinery
from pathlib import Path
from types import ModuleType

import controller_fw.firmware
import drive_emulator.drive
import rig.lockstep

HOT_MODULES: tuple[ModuleType, ...] = (drive_emulator.drive, controller_fw.firmware, rig.lockstep)
"""Modules the compiled build always compiles (pyproject.toml ``[tool.broach]``)."""
REBUILD_HINT = ("rebuild with BROACH_COMPILE=1 pip install --no-build-isolation -e '.[dev]', "
                "or remove the extensions with: python -m rig.build --clean")


def is_compiled(module: ModuleType) -> bool:
    """``module`` was imported from an extension module, not from its source."""
    origin = module.__file__ or ""
    return any(origin.endswith(suffix) for suffix in importlib.machinery.EXTENSION_SUFFIXES)


def build_kind() -> str:
    """``compiled`` when the hot path runs compiled, ``pure`` when it runs as Python source."""
    compiled = [is_compiled(module) for module in HOT_MODULES]
    if all(compiled):
        return "compiled"
    if not any(compiled):
        return "pure"
    return "mixed"


def extensions(root: Path) -> list[Path]:
    """The compiled build's extension modules in ``root`` (the project's checkout: its
    packages, and the group's shared library beside them)."""
    packages = [path for path in root.iterdir() if (path / "__init__.py").is_file()]
    found: set[Path] = set()
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        found.update(root.glob(f"*{suffix}"))
        for package in packages:
            found.update(package.rglob(f"*{suffix}"))
    return sorted(found)


def stale_modules(root: Path) -> list[Path]:
    """Sources under ``root`` changed after the extension module built from them."""
    stale: list[Path] = []
    for extension in extensions(root):
        source = extension.with_name(extension.name.split(".", 1)[0] + ".py")
        if source.is_file() and source.stat().st_mtime > extension.stat().st_mtime:
            stale.append(source)
    return stale


def main() -> None:
    """``python -m rig.build``: say which build runs; ``--clean`` removes the extensions."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--clean", action="store_true",
                        help="remove the compiled build's extension modules (back to pure)")
    args = parser.parse_args()
    root = Path(__file__).resolve().parents[1]
    if args.clean:
        for path in extensions(root):
            path.unlink()
            print(f"removed {path.relative_to(root)}")
        return
    print(f"build: {build_kind()}")
    for source in stale_modules(root):
        print(f"stale: {source.relative_to(root)} changed after its extension was built")


if __name__ == "__main__":
    main()
