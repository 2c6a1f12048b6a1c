"""Which build runs, and the compiled build's extensions that an edited source made stale."""

from __future__ import annotations

import importlib.machinery
import os
from pathlib import Path

import drive_emulator.drive
from rig.build import build_kind, extensions, is_compiled, stale_modules

SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]


def _checkout(root: Path) -> tuple[Path, Path, Path]:
    """A checkout with one compiled module, the group's library, and a venv's extension."""
    package = root / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    source = package / "hot.py"
    source.write_text("X = 1\n")
    extension = package / f"hot{SUFFIX}"
    extension.write_bytes(b"")
    library = root / f"0123abcd__mypyc{SUFFIX}"
    library.write_bytes(b"")
    venv = root / ".venv" / "lib"
    venv.mkdir(parents=True)
    (venv / f"numpy_core{SUFFIX}").write_bytes(b"")
    return source, extension, library


def test_the_extensions_are_the_packages_and_the_group_library_only(tmp_path: Path) -> None:
    _, extension, library = _checkout(tmp_path)
    assert extensions(tmp_path) == sorted([extension, library])


def test_a_source_edited_after_the_build_is_stale(tmp_path: Path) -> None:
    source, extension, _ = _checkout(tmp_path)
    built_s = source.stat().st_mtime + 10
    os.utime(extension, (built_s, built_s))
    assert stale_modules(tmp_path) == []
    os.utime(source, (built_s + 1, built_s + 1))
    assert stale_modules(tmp_path) == [source]


def test_the_build_kind_follows_the_hot_modules() -> None:
    kind = build_kind()
    assert kind in ("pure", "compiled")
    assert (kind == "compiled") is is_compiled(drive_emulator.drive)
