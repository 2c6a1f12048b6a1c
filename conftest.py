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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """On the compiled build, skip the tests that patch a compiled class's method (its
    instances take no new attributes) or hand a compiled function a stand-in for a compiled
    class (it checks the type); CI holds that build to the pure one by the CAN log. The
    marker's argument, when given, says which; without one the test patches a method."""
    kind = build_kind()
    if kind == "pure":
        return
    for item in items:
        marker = item.get_closest_marker("pure_build")
        if marker is not None:
            what = marker.args[0] if marker.args else "patches a method"
            item.add_marker(pytest.mark.skip(
                reason=f"{what}, which the {kind} build's classes do not allow (pure build only)"))


def pytest_sessionstart(session: pytest.Session) -> None:
    """Stop before the first test when a compiled module would hide an edited source."""
    stale = stale_modules(ROOT)
    if stale:
        names = ", ".join(str(path.relative_to(ROOT)) for path in stale)
        pytest.exit(f"the compiled build is older than {names}: {REBUILD_HINT}", returncode=4)
