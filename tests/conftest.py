"""Shared fixtures."""

from __future__ import annotations

import uuid

import pytest


@pytest.fixture
def channel() -> str:
    """A lockstep channel name no other test uses."""
    return f"test-{uuid.uuid4().hex}"
