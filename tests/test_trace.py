"""The bench trace: rows read back as recorded, however they were batched into the array."""

from __future__ import annotations

import numpy as np
import pytest

import rig.trace as trace_module
from controller_fw.firmware import Firmware
from dbc import load_machine
from rig.trace import FLUSH_ROWS, Trace
from transports.lockstep import LockstepBus

CAPACITY = 2 * FLUSH_ROWS + 37
"""Rows of the traces here: two whole batches and part of a third."""


def _recorded(firmware: Firmware, rows: int, read_at: int) -> tuple[Trace, list[float]]:
    """A trace of ``rows`` cycles (the cutting axis's position k/2 mm in cycle k), and its
    position column as read after cycle ``read_at``."""
    loop = firmware.cutting
    assert loop is not None
    trace = Trace(CAPACITY, firmware.machine)
    trace.sample_plant([])
    read: list[float] = []
    for k in range(rows):
        loop.position_mm = k * 0.5
        trace.record(k * 1e-3, firmware)
        if k == read_at:
            read = list(trace.column("position_mm"))
    return trace, read


@pytest.mark.parametrize("batch_rows", [1, 7])
def test_rows_read_back_as_recorded_whatever_the_batches(
        monkeypatch: pytest.MonkeyPatch, channel: str, batch_rows: int) -> None:
    bus = LockstepBus(channel=channel)
    try:
        firmware = Firmware(bus, bus.clock, load_machine())
        batched, read = _recorded(firmware, CAPACITY + 5, read_at=FLUSH_ROWS + 3)
        monkeypatch.setattr(trace_module, "FLUSH_ROWS", batch_rows)
        reference, _ = _recorded(firmware, CAPACITY + 5, read_at=0)
    finally:
        bus.shutdown()
    assert batched.rows == reference.rows == CAPACITY  # the rows past its capacity left out
    np.testing.assert_array_equal(batched.data, reference.data)
    assert read == [k * 0.5 for k in range(FLUSH_ROWS + 4)]
    assert list(batched.column("position_mm")) == [k * 0.5 for k in range(CAPACITY)]
    assert list(batched.column("t_s")) == [k * 1e-3 for k in range(CAPACITY)]
    assert not batched.column("lift_position_mm").any()  # no plant sampled: zeros
