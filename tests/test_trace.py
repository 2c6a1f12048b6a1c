"""The bench trace: rows read back as recorded, however they were batched into the array."""

from __future__ import annotations

import numpy as np
import pytest

import rig.trace as trace_module
from controller_fw.control import make_controller
from controller_fw.control.base import Setpoint
from controller_fw.firmware import Firmware
from dbc import load_machine
from rig.lockstep import BenchOptions, LockstepBench
from rig.trace import FLUSH_ROWS, Trace
from transports.lockstep import LockstepBus

CAPACITY = 2 * FLUSH_ROWS + 37
"""Rows of the traces here: two whole batches and part of a third."""
BOOT_CYCLES = 3000
"""Lockstep cycles of the machine cycle after which its axes have homed and move."""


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


def test_plant_samples_land_in_the_loop_and_axis_columns_in_millimetres() -> None:
    """Each axis's columns are its drive's plant at SYNC (metres times 1e3, as one float
    product gives them); the loop's ram columns are the cutting axis's."""
    bench = LockstepBench(BenchOptions(seed=1, machine_cycle=True))
    try:
        for _ in range(BOOT_CYCLES):
            bench.step()
        firmware, machine = bench.firmware, bench.machine
        trace = Trace(4, machine)
        trace.sample_plant(bench.drives)
        samples = {axis.name: drive.model.trace_samples()
                   for axis, drive in zip(machine.axes, bench.drives, strict=True)}
        trace.record(0.001, firmware)
    finally:
        bench.close()
    row = {name: float(trace.column(name)[0]) for name in trace.columns}
    references = firmware.sequencer.references
    for axis in machine.axes:
        x, v, torque, _, _ = samples[axis.name]
        assert row[f"{axis.name}_position_mm"] == x * 1e3
        assert row[f"{axis.name}_velocity_mm_s"] == v * 1e3
        assert row[f"{axis.name}_motor_torque_nm"] == torque
        assert row[f"{axis.name}_ref_position_mm"] == references[axis.name].position_m * 1e3
    cutting = next(axis.name for axis in machine.axes if axis.cutting)
    x, v, torque, force, speed = samples[cutting]
    assert len({x, v, torque, speed}) == 4  # the plant moved: a swapped column would show
    assert (row["ram_position_mm"], row["ram_velocity_mm_s"]) == (x * 1e3, v * 1e3)
    assert (row["motor_torque_nm"], row["cutting_force_n"], row["motor_speed_rad_s"]) == (
        torque, force, speed)
    assert row["t_s"] == 0.001


@pytest.mark.parametrize("name", ["asmpid", "asmpid-paper", "pid", "cascade"])
def test_the_law_columns_are_its_internals(channel: str, name: str) -> None:
    """s, K̂P, K̂I and K̂D of an ASMPID law as its internals give them (read from the law
    itself), zeros for a law without them."""
    bus = LockstepBus(channel=channel)
    try:
        firmware = Firmware(bus, bus.clock, load_machine(), controller=make_controller(name))
        loop = firmware.cutting
        assert loop is not None and loop.controller is not None
        loop.controller.update(Setpoint(0.3, 2.0, 0.0), 0.1, 0.5, 1e-3)  # s and the gains move
        trace = Trace(2, firmware.machine)
        trace.sample_plant([])
        trace.record(0.0, firmware)
        internals = loop.controller.internals()
    finally:
        bus.shutdown()
    for key in ("s_mm_s", "kp", "ki", "kd"):
        assert trace.column(key)[0] == internals.get(key, 0.0)
    if name.startswith("asmpid"):
        assert trace.column("kp")[0] != 0.0  # the law's K̂P, not the default
