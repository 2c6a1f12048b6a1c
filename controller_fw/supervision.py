"""What the firmware watches every cycle while the machine runs, and why it stops.

Each check returns the reason to stop, or None. The reaction is always the same and leaves a
defined safe state: quick stop commanded to every drive that can still hear, so each ramps to
standstill on its own quick-stop deceleration and engages its brake, and the reason kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

from controller_fw.config import SupervisionConfig
from controller_fw.node import RemoteDrive
from dbc.cia402 import PowerState, state_from_statusword
from dbc.emcy import emcy_meaning
from dbc.machine import AxisSpec

power_state = cache(state_from_statusword)
"""The CiA 402 power state of a statusword, each statusword decoded once (a drive repeats
the same few every cycle)."""


def describe_emcy(code: int) -> str:
    """``0x8611 following error`` (meanings from the contract's CiA 301/402 table)."""
    return f"0x{code:04X} {emcy_meaning(code)}"


@dataclass
class RunCounter:
    """How many cycles in a row a condition has held (0 once it does not hold)."""

    cycles: int = 0


@dataclass
class AxisWatch:
    """Counters of one axis between cycles."""

    overspeed: RunCounter = field(default_factory=RunCounter)
    following_error: RunCounter = field(default_factory=RunCounter)
    saturated: RunCounter = field(default_factory=RunCounter)


class Supervisor:
    """Per-cycle checks of the drives and the axes' motion."""

    def __init__(self, config: SupervisionConfig, axes: tuple[AxisSpec, ...],
                 heartbeat_timeout_ms: int, period_s: float) -> None:
        self.config = config
        self.heartbeat_timeout_ms = heartbeat_timeout_ms
        self.period_s = period_s
        self.watch: dict[str, AxisWatch] = {axis.name: AxisWatch() for axis in axes}

    def drive_state(self, drive: RemoteDrive, now_ns: int) -> str | None:
        """Heartbeat, TPDO loss or length, drive fault or a drive that left operation
        enabled."""
        if drive.pdo_length_errors and drive.pdo_errors_in_row >= self.config.pdo_length_errors:
            return f"{drive.pdo_error} ({drive.pdo_errors_in_row} in a row)"
        if drive.last_heartbeat_ns is not None:
            silent_ms = (now_ns - drive.last_heartbeat_ns) / 1e6
            if silent_ms > self.heartbeat_timeout_ms:
                return f"{drive.label} heartbeat lost (none for {silent_ms:.0f} ms)"
        missed = drive.feedback.consecutive_missed
        if missed >= self.config.feedback_loss_cycles:
            return (f"{drive.label}: no cyclic TPDO (0x{drive.feedback_cob_id:03X}) for "
                    f"{missed} cycles")
        state = power_state(drive.feedback.statusword)
        if state is PowerState.OPERATION_ENABLED:
            return None
        if state in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            cause = f": EMCY {describe_emcy(drive.emcy[-1][0])}" if drive.emcy else ""
            return f"{drive.label} fault{cause}"
        return f"{drive.label} left operation enabled ({state.value})"

    def motion(self, drive: RemoteDrive, position_m: float, velocity_m_s: float,
               error_m: float) -> str | None:
        """Soft limits, speed and following error of one axis."""
        axis = drive.axis
        low, high = axis.soft_limits_m
        if not low <= position_m <= high:
            return (f"{drive.label} at {position_m * 1e3:.2f} mm, outside its soft limits "
                    f"{low * 1e3:g}..{high * 1e3:g} mm")
        watch, sup = self.watch[axis.name], self.config
        run = watch.overspeed
        cycles = run.cycles = run.cycles + 1 if abs(velocity_m_s) > axis.max_speed_m_s else 0
        if cycles >= sup.overspeed_cycles:
            return (f"{drive.label} at {velocity_m_s * 1e3:.1f} mm/s, above its "
                    f"{axis.max_speed_m_s * 1e3:g} mm/s limit for {cycles} cycles")
        run = watch.following_error
        cycles = run.cycles = (run.cycles + 1 if abs(error_m) > axis.following_error_limit_m
                               else 0)
        if cycles >= sup.following_error_cycles:
            return (f"{drive.label} following error {error_m * 1e3:.3f} mm above "
                    f"{axis.following_error_limit_m * 1e3:g} mm for {cycles} cycles")
        return None

    def torque(self, drive: RemoteDrive, saturated: bool) -> str | None:
        """An axis's torque command saturated for too long (jam or overload)."""
        limit_s = self.config.torque_saturation_s
        run = self.watch[drive.axis.name].saturated
        run.cycles = run.cycles + 1 if saturated else 0
        if run.cycles * self.period_s >= limit_s:
            return (f"{drive.axis.name} torque command saturated for {limit_s:g} s "
                    "(tool jam or overload)")
        return None
