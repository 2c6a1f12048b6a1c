"""What every test run starts with: the build it runs on (pure Python or the compiled hot
path, :mod:`rig.build`), and a refusal to test a compiled build older than its sources."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.build import REBUILD_HINT, build_kind, stale_modules

ROOT = Path(__file__).resolve().parent


def pytest_report_header(config: pytest.Config) -> str:
    """The build under test, in the header of the run."""
    return f"broach build: {build_kind()}"


def pytest_sessionstart(session: pytest.Session) -> None:
    """Stop before the first test when a compiled module would hide an edited source."""
    stale = stale_modules(ROOT)
    if stale:
        names = ", ".join(str(path.relative_to(ROOT)) for path in stale)
        pytest.exit(f"the compiled build is older than {names}: {REBUILD_HINT}", returncode=4)
