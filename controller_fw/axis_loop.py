"""One axis in the firmware's cycle: its drive, and the position controller or the setpoints.

A torque-mode (CST) axis closes its position loop here: the controller computes the torque
command from the motor-encoder position every cycle. A position- or velocity-mode axis (CSP,
CSV) follows its reference on the drive's own loops; the firmware sends the setpoint and
watches the following error. Everything is in the axis's own units through its factor group.
"""

from __future__ import annotations

from controller_fw.control.base import ControlOutput, PositionController, Setpoint
from controller_fw.node import RemoteDrive
from controller_fw.sequencer import Reference
from dbc.cia402 import CMD_ENABLE_OPERATION
from dbc.rounding import round_int


class AxisLoop:
    """The firmware's per-cycle state of one axis.

    Attributes:
        drive: the drive as the master sees it.
        controller: the position controller (torque-mode axes), else None.
        output: the controller's last output (zero for the other axes).
        position_mm: the position the controller last used, mm.
        velocity_mm_s: the velocity from the last two positions used, mm/s.
        error_m: reference minus measured position at the last check, m.
        target_inc: the last position setpoint sent (CSP), None before the first.
        velocity_inc_s: the last velocity setpoint (CSV), increments/s.
        prev_position_mm: the position the velocity is taken from next, None before the
            first sample.
        prev_sample_ns: when that position was sampled, ns.
    """

    def __init__(self, drive: RemoteDrive, controller: PositionController | None) -> None:
        self.drive = drive
        self.spec = drive.axis
        self.name = drive.axis.name
        self.controller = controller
        self.output = ControlOutput(0.0, False, 0.0)
        self.position_mm = 0.0
        self.velocity_mm_s = 0.0
        self.error_m = 0.0
        self.target_inc: int | None = None
        self.velocity_inc_s = 0
        self.prev_position_mm: float | None = None
        self.prev_sample_ns = 0

    @property
    def closes_loop(self) -> bool:
        """The firmware closes this axis's position loop (torque mode)."""
        return self.controller is not None

    def read(self, now_ns: int) -> None:
        """Take this cycle's position and the velocity since the previous sample used (over
        more than one period after a lost TPDO or SYNC)."""
        self.position_mm = self.drive.position_m() * 1e3
        prev = self.prev_position_mm
        dt_s = (now_ns - self.prev_sample_ns) / 1e9
        self.velocity_mm_s = 0.0 if prev is None or dt_s <= 0 else (
            (self.position_mm - prev) / dt_s)
        self.prev_position_mm = self.position_mm
        self.prev_sample_ns = now_ns

    def start(self) -> None:
        """The machine cycle begins: the controller starts from the present position."""
        if self.controller is not None:
            self.controller.reset(self.position_mm)

    def control(self, reference: Reference, dt_s: float) -> ControlOutput:
        """The torque command for ``reference`` (torque-mode axes)."""
        assert self.controller is not None
        setpoint = Setpoint(reference.position_m * 1e3, reference.velocity_m_s * 1e3,
                            reference.acceleration_m_s2 * 1e3)
        self.output = self.controller.update(setpoint, self.position_mm, self.velocity_mm_s,
                                             dt_s)
        return self.output

    def follow(self, reference: Reference) -> None:
        """The next setpoint for ``reference`` (position and velocity modes); the error of the
        one before against the measured position."""
        scaling = self.drive.scaling
        position_m = self.drive.position_m()
        if self.target_inc is not None:
            self.error_m = scaling.increments_to_m(self.target_inc) - position_m
        self.target_inc = scaling.m_to_increments(reference.position_m)
        self.velocity_inc_s = round_int(reference.velocity_m_s / scaling.metres_per_increment)

    def hold_target(self) -> int:
        """What to command while holding: torque 0, the last or the measured position,
        velocity 0."""
        mode = self.spec.mode
        if mode == "cst" or mode == "csv":
            return 0
        if self.target_inc is not None:
            return self.target_inc
        return self.drive.feedback.position_actual

    def run_target(self) -> int:
        """What to command this cycle in the machine cycle."""
        mode = self.spec.mode
        if mode == "cst":
            return round_int(self.output.torque_permille)
        if mode == "csv":
            return self.velocity_inc_s
        target = self.target_inc
        return target if target is not None else self.hold_target()

    def command_enabled(self) -> None:
        """Operation enabled with this cycle's target."""
        self.drive.command(CMD_ENABLE_OPERATION, self.run_target())

    def command_hold(self, controlword: int) -> None:
        """``controlword`` with the holding target."""
        self.drive.command(controlword, self.hold_target())

