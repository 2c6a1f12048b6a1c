"""Shared fixtures."""

from __future__ import annotations

import tempfile
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from tools.tuning.objective import RunMetrics, RunTask
from transports.unixcan import ENV_DIRECTORY


@pytest.fixture
def channel() -> str:
    """A lockstep channel name no other test uses."""
    return f"test-{uuid.uuid4().hex}"


@pytest.fixture
def unixcan_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A private, short ``UNIXCAN_DIR`` (socket paths must fit sockaddr_un), for children too."""
    directory = Path(tempfile.mkdtemp(prefix="uc-", dir="/tmp"))
    monkeypatch.setenv(ENV_DIRECTORY, str(directory))
    yield directory
    for path in sorted(directory.rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    directory.rmdir()


@pytest.fixture
def no_reruns(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stubbed study neither reruns its worst case nor draws its trace."""

    def first_run(tasks: Sequence[RunTask], runs: Sequence[RunMetrics]) -> Any:
        return tasks[0].scenario, None, runs[0]

    monkeypatch.setattr("tools.tuning.study.worst_case", first_run)
    monkeypatch.setattr("tools.tuning.study_plots.plot_worst_traces",
                        lambda path, worst: path)
