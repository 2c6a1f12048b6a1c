"""What the firmware watches every cycle while the machine runs, and why it stops.

Each check returns the reason to stop, or None. The reaction is always the same and leaves a
defined safe state: quick stop commanded to every drive that can still hear, so each ramps to
standstill on its own quick-stop deceleration and engages its brake, and the reason kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from controller_fw.config import FirmwareConfig
from controller_fw.node import RemoteDrive
from dbc.cia402 import PowerState, state_from_statusword
from dbc.emcy import emcy_meaning


def describe_emcy(code: int) -> str:
    """``0x8611 following error`` (meanings from the contract's CiA 301/402 table)."""
    return f"0x{code:04X} {emcy_meaning(code)}"


@dataclass
class RunCounter:
    """How many cycles in a row a condition has held."""

    cycles: int = 0

    def count(self, holds: bool) -> int:
        """This cycle's outcome; the length of the run it makes (0 once it does not hold)."""
        self.cycles = self.cycles + 1 if holds else 0
        return self.cycles


@dataclass
class AxisWatch:
    """Counters of one axis between cycles."""

    overspeed: RunCounter = field(default_factory=RunCounter)
    following_error: RunCounter = field(default_factory=RunCounter)


class Supervisor:
    """Per-cycle checks of the drives and the main-axis control loop."""

    def __init__(self, config: FirmwareConfig) -> None:
        self.config = config
        self.watch: dict[int, AxisWatch] = {a.node_id: AxisWatch() for a in config.axes}
        self.saturated = RunCounter()

    def drive_state(self, drive: RemoteDrive, now_ns: int) -> str | None:
        """Heartbeat, TPDO loss, drive fault or a drive that left operation enabled."""
        sup = self.config.supervision
        if drive.last_heartbeat_ns is not None:
            silent_ms = (now_ns - drive.last_heartbeat_ns) / 1e6
            if silent_ms > sup.heartbeat_timeout_ms:
                return f"{drive.label} heartbeat lost (none for {silent_ms:.0f} ms)"
        if drive.feedback.consecutive_missed >= sup.feedback_loss_cycles:
            return f"{drive.label}: no TPDO1 for {drive.feedback.consecutive_missed} cycles"
        state = state_from_statusword(drive.feedback.statusword)
        if state in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            cause = f": EMCY {describe_emcy(drive.emcy[-1][0])}" if drive.emcy else ""
            return f"{drive.label} fault{cause}"
        if state is not PowerState.OPERATION_ENABLED:
            return f"{drive.label} left operation enabled ({state.value})"
        return None

    def motion(self, drive: RemoteDrive, position_m: float, velocity_m_s: float,
               error_m: float) -> str | None:
        """Soft limits, speed and following error of one axis."""
        axis = self.config.axes[0] if drive.node_id == self.config.main.node_id else (
            self.config.lift or self.config.main
        )
        low, high = axis.soft_limits_m
        if not low <= position_m <= high:
            return (f"{drive.label} at {position_m * 1e3:.2f} mm, outside its soft limits "
                    f"{low * 1e3:g}..{high * 1e3:g} mm")
        watch, sup = self.watch[drive.node_id], self.config.supervision
        cycles = watch.overspeed.count(abs(velocity_m_s) > axis.max_speed_m_s)
        if cycles >= sup.overspeed_cycles:
            return (f"{drive.label} at {velocity_m_s * 1e3:.1f} mm/s, above its "
                    f"{axis.max_speed_m_s * 1e3:g} mm/s limit for {cycles} cycles")
        cycles = watch.following_error.count(abs(error_m) > axis.following_error_limit_m)
        if cycles >= sup.following_error_cycles:
            return (f"{drive.label} following error {error_m * 1e3:.3f} mm above "
                    f"{axis.following_error_limit_m * 1e3:g} mm for {cycles} cycles")
        return None

    def torque(self, saturated: bool) -> str | None:
        """The main torque command saturated for too long (jam or overload)."""
        limit_s = self.config.supervision.torque_saturation_s
        if self.saturated.count(saturated) * self.config.period_s >= limit_s:
            return f"main torque command saturated for {limit_s:g} s (tool jam or overload)"
        return None
