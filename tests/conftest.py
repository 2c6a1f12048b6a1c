"""Shared fixtures."""

from __future__ import annotations

import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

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
