"""The firmware's own frames: machine status and controller internals for the dashboard.

CTRL_STATUS carries the CycleStep code of :meth:`Telemetry.cycle_step` (the trace's ``phase``
column records the same code) and the MachineFlags bits of :meth:`Telemetry.machine_flags`.
CTRL_ASMPID carries the cutting axis's sliding surface and adapted gains in the units of the
law ``u[‰] = K̂P·s + K̂I·∫s + K̂D·ds/dt`` with s in mm/s: K̂P ‰·s/mm, K̂I ‰/mm, K̂D ‰·s²/mm.
Every value is limited to its signal's DBC range (read from the contract, not repeated here),
so a gain outside it shows at the range's end instead of stopping the frame.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Final, Protocol

from controller_fw.control.asmpid import Asmpid
from controller_fw.master import Step
from controller_fw.status import Phase
from controller_fw.supervision import power_state
from dbc import Contract
from dbc.cia402 import SW_WARNING, PowerState
from dbc.machine import STEP_ESTOP, STEP_FAULT, STEP_HOMING, STEP_IDLE, STEP_PAUSED

if TYPE_CHECKING:
    from controller_fw.axis_loop import AxisLoop
    from controller_fw.master import Bringup
    from controller_fw.node import RemoteDrive
    from controller_fw.sequencer import Sequencer
    from controller_fw.status import Status

_RUN: Final = Phase.RUN
_FAULT: Final = Phase.FAULT
_ESTOP: Final = Phase.ESTOP
_HOMING: Final = Phase.HOMING
"""The phases :meth:`Telemetry.cycle_step` tells apart, as module names (read every cycle: a
global is read ten times faster than an Enum member)."""

FLAG_HOMED: Final = 0x01
"""MachineFlags bit 0: bring-up has homed every axis that homes."""
FLAG_CLAMPED: Final = 0x02
"""MachineFlags bit 1: the workpiece clamp is closed (its sensor; the valve without one)."""
FLAG_ENABLED: Final = 0x04
"""MachineFlags bit 2: every drive is in operation enabled."""
FLAG_WARNING: Final = 0x08
"""MachineFlags bit 3: a drive's statusword shows its warning bit."""
FLAG_FAULT: Final = 0x10
"""MachineFlags bit 4: the firmware stopped on a fault, or a drive is in fault."""


def every_cycles(cycle_time_ms: int, period_s: float) -> int:
    """How many control periods a frame of ``cycle_time_ms`` waits between sends (>= 1)."""
    return max(round(cycle_time_ms / 1e3 / period_s), 1)


def signal_ranges(contract: Contract, frame: str) -> tuple[tuple[float, float], ...]:
    """The DBC range ``(minimum, maximum)`` of each signal of ``frame``, in start-bit order
    (the order its codec takes the values)."""
    message = contract.db.get_message_by_name(frame)
    ranges = []
    for signal in sorted(message.signals, key=lambda s: s.start):
        low = -math.inf if signal.minimum is None else float(signal.minimum)
        high = math.inf if signal.maximum is None else float(signal.maximum)
        ranges.append((low, high))
    return tuple(ranges)


class TelemetrySource(Protocol):
    """What the telemetry reads of the firmware (``controller_fw.firmware.Firmware``)."""

    @property
    def axes(self) -> list[AxisLoop]: ...
    @property
    def cutting(self) -> AxisLoop | None: ...
    @property
    def drives(self) -> list[RemoteDrive]: ...
    @property
    def sequencer(self) -> Sequencer: ...
    @property
    def bringup(self) -> Bringup: ...
    @property
    def status(self) -> Status: ...

    def cutting_force_estimate_kn(self) -> float: ...


class Telemetry:
    """Encodes CTRL_STATUS and CTRL_ASMPID at their DBC cycle times."""

    def __init__(self, contract: Contract, firmware: TelemetrySource, period_s: float) -> None:
        self.firmware = firmware
        self.status_codec = contract.codec("CTRL_STATUS")
        self.asmpid_codec = contract.codec("CTRL_ASMPID")
        self.status_every = every_cycles(contract.cycle_time_ms("CTRL_STATUS"), period_s)
        self.asmpid_every = every_cycles(contract.cycle_time_ms("CTRL_ASMPID"), period_s)
        self.due_every = math.gcd(self.status_every, self.asmpid_every)
        """Cycles between two cycles in which a frame may be due (publish is called only then)."""
        status = dict(zip(self.status_codec.signal_names,
                          signal_ranges(contract, "CTRL_STATUS"), strict=True))
        self._error_range = status["TrackingError"]
        self._force_range = status["CuttingForceEstimate"]
        self._asmpid_ranges = signal_ranges(contract, "CTRL_ASMPID")
        axes = firmware.axes
        self._sensor = next((a for a in axes if a.spec.io.clamp_sensor_bit is not None), None)
        self._valve = next((a for a in axes if a.spec.io.clamp_valve_bit is not None), None)

    def publish(self, cycle: int) -> list[tuple[int, bytes]]:
        """The frames due in this cycle, (COB-ID, data) each, for the caller to send (none
        unless ``cycle`` is a multiple of :attr:`due_every`).

        Each value is limited to its range (``low if v < low else high if v > high else v``),
        NaN shown as 0.
        """
        fw = self.firmware
        loop = fw.cutting
        frames: list[tuple[int, bytes]] = []
        if cycle % self.status_every == 0:
            error_mm = loop.output.error_mm if loop is not None else 0.0
            low, high = self._error_range
            error_mm = (0.0 if error_mm != error_mm  # NaN
                        else low if error_mm < low else high if error_mm > high else error_mm)
            force_kn = fw.cutting_force_estimate_kn()
            low, high = self._force_range
            force_kn = (0.0 if force_kn != force_kn
                        else low if force_kn < low else high if force_kn > high else force_kn)
            data = self.status_codec.encode((
                self.cycle_step(), fw.sequencer.cycles_completed % 65536, error_mm, force_kn,
                self.machine_flags(),
            ))
            frames.append((self.status_codec.frame_id, data))
        controller = loop.controller if loop is not None else None
        if cycle % self.asmpid_every == 0 and isinstance(controller, Asmpid):  # plain law too
            values = list(controller.surface_and_gains())
            for index, (low, high) in enumerate(self._asmpid_ranges):
                value = values[index]
                values[index] = (0.0 if value != value
                                 else low if value < low else high if value > high else value)
            data = self.asmpid_codec.encode(values)
            frames.append((self.asmpid_codec.frame_id, data))
        return frames

    def cycle_step(self) -> int:
        """The CTRL_STATUS CycleStep code of the present state (the trace's ``phase``)."""
        fw = self.firmware
        phase = fw.status.phase
        if phase is _RUN:  # the trace asks every cycle: the run first
            sequencer = fw.sequencer
            return STEP_PAUSED if sequencer.feed_rate == 0.0 else sequencer.step.code
        if phase is _FAULT:
            return STEP_FAULT
        if phase is _ESTOP:
            return STEP_ESTOP
        if phase is _HOMING:
            return STEP_HOMING
        return STEP_IDLE

    def machine_flags(self) -> int:
        """The CTRL_STATUS MachineFlags of the present state (``FLAG_*`` bits)."""
        fw = self.firmware
        step = fw.bringup.step
        flags = FLAG_HOMED if step is Step.SET_MODE or step is Step.READY else 0  # homing done
        if self.clamped():
            flags |= FLAG_CLAMPED
        drives = fw.drives
        enabled, warning, drive_fault = True, False, False
        for drive in drives:
            statusword = drive.feedback.statusword
            state = power_state(statusword)
            if state is not PowerState.OPERATION_ENABLED:
                enabled = False
            if statusword & SW_WARNING:
                warning = True
            if state is PowerState.FAULT or state is PowerState.FAULT_REACTION_ACTIVE:
                drive_fault = True
        if enabled and drives:
            flags |= FLAG_ENABLED
        if warning:
            flags |= FLAG_WARNING
        if fw.status.phase is Phase.FAULT or drive_fault:
            flags |= FLAG_FAULT
        return flags

    def clamped(self) -> bool:
        """The clamp is closed: its sensor says so, or without a sensor its valve is
        commanded closed; False for a machine without a clamp."""
        sensor = self._sensor
        if sensor is not None and sensor.spec.io.clamp_sensor_bit is not None:
            return (sensor.drive.feedback.digital_inputs
                    & (1 << sensor.spec.io.clamp_sensor_bit)) != 0
        return self._valve is not None and self.firmware.sequencer.clamp_output
