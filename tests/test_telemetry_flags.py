"""CTRL_STATUS in a lockstep machine cycle: MachineFlags as the machine is, and CycleStep the
same codes as the trace's phase column."""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np
import pytest

from controller_fw.status import Phase
from controller_fw.telemetry import (
    FLAG_CLAMPED,
    FLAG_ENABLED,
    FLAG_FAULT,
    FLAG_HOMED,
    FLAG_WARNING,
)
from dbc.cia402 import SW_WARNING
from dbc.machine import STEP_HOMING, STEP_IDLE
from rig.lockstep import BenchOptions, LockstepBench
from rig.trace import Trace


@dataclass
class Status:
    """One CTRL_STATUS frame, decoded."""

    t_s: float
    step: int
    flags: int


class Collect(can.Listener):
    """Keeps the frames of one COB-ID."""

    def __init__(self, frame_id: int) -> None:
        self.frame_id = frame_id
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.frame_id:
            self.frames.append(msg)


@dataclass
class Run:
    """A finished lockstep run and the CTRL_STATUS frames it sent."""

    bench: LockstepBench
    statuses: list[Status]

    def code(self, step: str) -> int:
        """The CycleStep code of ``step``."""
        return self.bench.machine.cycle.step(step).code

    def during(self, step: str) -> list[Status]:
        """The frames sent while ``step`` ran."""
        code = self.code(step)
        return [s for s in self.statuses if s.step == code]


@pytest.fixture(scope="module")
def run() -> Run:
    bench = LockstepBench(BenchOptions(seed=1, cycles=1, machine_cycle=True, stroke_mm=300.0))
    codec = bench.firmware.contract.codec("CTRL_STATUS")
    collect = Collect(codec.frame_id)
    try:
        bench.run([collect])
    finally:
        bench.close()
    assert bench.firmware.status.phase is Phase.DONE, bench.firmware.status.fault
    statuses = []
    for frame in collect.frames:
        values = codec.decode(bytes(frame.data))
        statuses.append(Status(frame.timestamp, int(values.cycle_step),
                               int(values.machine_flags)))
    return Run(bench, statuses)


def test_flags_before_homing_are_clear(run: Run) -> None:
    first = run.statuses[0]
    assert first.step == STEP_IDLE and first.flags == 0  # booting: nothing enabled yet
    homing = [s for s in run.statuses if s.step == STEP_HOMING]
    assert homing, "no CTRL_STATUS while homing"
    assert not homing[0].flags & FLAG_HOMED
    assert homing[-1].flags & FLAG_ENABLED  # homing runs with the drives enabled
    running = [s for s in run.statuses if s.step not in (STEP_IDLE, STEP_HOMING)]
    assert running and all(s.flags & FLAG_HOMED for s in running)


def test_flags_in_the_cut_say_homed_clamped_enabled(run: Run) -> None:
    cut = run.during("cut")
    assert len(cut) > 10
    assert {s.flags for s in cut} == {FLAG_HOMED | FLAG_CLAMPED | FLAG_ENABLED}


def test_clamped_follows_the_clamp_sensor(run: Run) -> None:
    lift_down, lift_up = run.during("lift_down"), run.during("lift_up")
    assert lift_down and lift_up
    assert all(s.flags & FLAG_CLAMPED for s in lift_down)  # closed in the clamp step
    assert not any(s.flags & FLAG_CLAMPED for s in lift_up)  # opened in the unclamp step
    both = FLAG_HOMED | FLAG_ENABLED
    assert all(s.flags & both == both for s in lift_up)


def test_warning_and_fault_bits(run: Run) -> None:
    fw = run.bench.firmware
    telemetry, feedback, status = fw.telemetry, fw.drives[0].feedback, fw.status
    assert not telemetry.machine_flags() & (FLAG_WARNING | FLAG_FAULT)
    statusword, phase = feedback.statusword, status.phase
    try:
        feedback.statusword |= SW_WARNING
        assert telemetry.machine_flags() & FLAG_WARNING
        status.phase = Phase.FAULT
        assert telemetry.machine_flags() & FLAG_FAULT
    finally:
        feedback.statusword, status.phase = statusword, phase


def test_the_trace_phase_is_the_cycle_step_on_the_bus(run: Run) -> None:
    trace: Trace = run.bench.trace
    t_s, phase = trace.column("t_s"), trace.column("phase")
    matched = 0
    for status in run.statuses:
        row = int(np.searchsorted(t_s, status.t_s + 1e-9, side="right")) - 1
        if row < 0 or status.t_s - t_s[row] >= 1e-3:
            continue  # before the run: the trace starts with it
        assert phase[row] == status.step, f"at {status.t_s:.3f} s"
        matched += 1
    assert matched > 100
    steps = {step.code for step in run.bench.machine.cycle.steps}
    assert steps <= set(np.unique(phase).astype(int))
    assert phase[-1] == STEP_IDLE  # done: the bus says idle, and so does the trace
