"""The drive's own protections, checked once per control cycle.

Each one raises a fault (EMCY, 0x603F, 0x1001, 0x1003 and the fault reaction of 0x605E):

* over-speed: motor speed above ``overspeed_factor`` x 0x6080 (0x8400);
* encoder plausibility: a position step between two cycles no motor could make in the plant's
  time between their samples (0x7305);
* I²t, on the motor's continuous (S1) torque: the warning bit above ``i2t_warning``; at
  ``i2t_foldback`` the torque limit folds back to the S1 torque at the present speed (as a
  real drive limits its current to the continuous current) until the load is below the
  warning level again, so a long demand above S1 is held at S1 instead of tripping; at
  ``i2t_fault`` the fault 0x2310 (reset only once the load is below the warning level);
* motor blocked: at the torque limit and (nearly) standing still, below 2 % of 0x6080, for
  ``stall_time_ms`` (0x7121);
* following error (CSP): beyond 0x6065 for longer than 0x6066 ms (0x8611, statusword bit 13).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Final, Protocol

from dbc.cia402 import MODE_CSP
from drive_emulator.axis_drive import AxisDrive
from drive_emulator.brake import Stage
from drive_emulator.emcy import (
    EMCY_ENCODER,
    EMCY_FOLLOWING_ERROR,
    EMCY_I2T,
    EMCY_MOTOR_BLOCKED,
    EMCY_OVERSPEED,
)

if TYPE_CHECKING:
    from drive_emulator.brake import PowerStage
    from drive_emulator.config import DriveConfig
    from drive_emulator.emcy import ErrorHandler

STALL_SPEED_FRACTION: Final = 0.02  # at the torque limit and slower than 2 % of 0x6080: blocked
FOLLOWING_ERROR_OFF: Final = 0xFFFF_FFFF
ENCODER_JUMP_MARGIN_INC: Final = 1000.0
_STAGE_ON: Final = Stage.ON  # read every cycle: a global is read faster than an Enum member


class SupervisedMotion(Protocol):
    """What the protections read of the drive's motion functions."""

    @property
    def active_mode(self) -> int: ...
    @property
    def following_error_inc(self) -> int: ...


class SupervisedDrive(AxisDrive, Protocol):
    """What the protections read of their drive and the calls they make."""

    @property
    def config(self) -> DriveConfig: ...
    @property
    def stage(self) -> PowerStage: ...
    @property
    def errors(self) -> ErrorHandler: ...
    @property
    def motion(self) -> SupervisedMotion: ...
    @property
    def faulted(self) -> bool: ...

    def fault(self, code: int, reason: str, present: bool = False) -> None: ...


class Supervisor:
    """Protections of one drive."""

    def __init__(self, drive: SupervisedDrive) -> None:
        self.drive = drive
        self._cycle = drive.cycle_values
        self._stage = drive.stage
        self._loops = drive.loops
        self._motion = drive.motion
        config = drive.config
        self._i2t_warning = config.i2t_warning
        self._i2t_fault = config.i2t_fault
        self._i2t_foldback = config.i2t_foldback
        self._overspeed_factor = config.overspeed_factor
        self._stall_ns = config.stall_time_ms * 1_000_000
        self._jump_factor = config.encoder_jump_factor
        self._substep_ns = round(config.substep_s * 1e9)
        self.refresh()
        self.reset()

    def refresh(self) -> None:
        """Re-read the parameters cached between cycles (after a configuration write)."""
        drive, cycle = self.drive, self._cycle
        store = drive.store
        max_rad_s = store.get(0x6080, 0) * (math.pi / 30.0)
        self._overspeed_rad_s = self._overspeed_factor * max_rad_s
        self._jump_inc_per_ns = self._jump_factor * max_rad_s * cycle.inc_per_rad / 1e9
        self._window_inc = store.get(0x6065, 0)
        self._following_timeout_ns = store.get(0x6066, 0) * 1_000_000
        self._stall_rad_s = STALL_SPEED_FRACTION * max_rad_s

    def reset(self) -> None:
        """Power-on: nothing counted."""
        self.warning = False
        self.foldback = False
        self.following_error = False
        self._following_ns = 0
        self._stalled_ns = 0
        self._last_position_inc: float | None = None
        self._last_sample_ns = 0

    def resync(self) -> None:
        """The position was re-referenced (homing): forget the last position."""
        self._last_position_inc = None

    def cycle(self, dt_ns: int) -> None:
        """Run every check over the ``dt_ns`` since the last cycle."""
        drive, cycle = self.drive, self._cycle
        speed = cycle.cycle_speed_rad_s
        if speed > self._overspeed_rad_s or speed < -self._overspeed_rad_s:
            drive.fault(EMCY_OVERSPEED, f"motor speed {speed:.0f} rad/s above "
                        f"{self._overspeed_factor:g} x 0x6080")
        position = cycle.cycle_position_inc
        last = self._last_position_inc
        self._last_position_inc = position
        sample_ns = cycle.cycle_sample_ns
        last_ns, self._last_sample_ns = self._last_sample_ns, sample_ns
        if last is not None:
            step = position - last
            # over the plant's time between the two samples, which is not the cycle's while
            # a plant waits for a late SYNC; it moves in whole substeps: up to one more
            allowed = (self._jump_inc_per_ns * (sample_ns - last_ns + self._substep_ns)
                       + ENCODER_JUMP_MARGIN_INC)
            if step > allowed or step < -allowed:
                drive.fault(EMCY_ENCODER, f"position jumped {step:.0f} increments in one cycle")
        i2t = drive.model.i2t_load
        if i2t > self._i2t_warning:
            self.warning = True
            if i2t >= self._i2t_foldback:
                self.foldback = True
            if i2t >= self._i2t_fault:
                drive.fault(EMCY_I2T, f"I²t load {i2t:.2f} above {self._i2t_fault:g}",
                            present=True)
        elif self.warning:
            self.warning = self.foldback = False
            if drive.errors.is_present(EMCY_I2T):
                drive.errors.cause_gone(EMCY_I2T)
        powered = self._stage.follows
        stall = self._stall_rad_s
        if powered and self._loops.torque_limited and -stall < speed < stall:
            self._stalled_ns += dt_ns
            if self._stalled_ns > self._stall_ns:
                drive.fault(EMCY_MOTOR_BLOCKED, "at the torque limit without moving")
        elif self._stalled_ns:
            self._stalled_ns = 0
        if powered and self._motion.active_mode == MODE_CSP:
            self._check_following_error(dt_ns)
        elif self._following_ns or self.following_error:
            self._following_ns = 0
            if not drive.faulted:  # bit 13 stays up while the fault it caused does
                self.following_error = False

    def quiet_cycle(self, dt_ns: int, sample_ns: int, speed_rad_s: float, position_inc: float,
                    i2t_load: float) -> bool:
        """:meth:`cycle` on the drive's samples (taken at the plant's time ``sample_ns``) when
        no check has anything to do (the lean cyclic path): True when so, and done; False,
        with nothing changed, when one might and :meth:`cycle` must run instead."""
        if speed_rad_s > self._overspeed_rad_s or speed_rad_s < -self._overspeed_rad_s:
            return False
        last = self._last_position_inc
        if last is None:
            return False
        step = position_inc - last
        allowed = (self._jump_inc_per_ns * (sample_ns - self._last_sample_ns + self._substep_ns)
                   + ENCODER_JUMP_MARGIN_INC)
        if step > allowed or step < -allowed or i2t_load > self._i2t_warning or self.warning:
            return False
        powered = self._stage.stage is _STAGE_ON
        stall = self._stall_rad_s
        if powered and self._loops.torque_limited and -stall < speed_rad_s < stall:
            return False
        motion = self._motion
        following = powered and motion.active_mode == MODE_CSP
        if following:
            window = self._window_inc
            if window != FOLLOWING_ERROR_OFF and abs(motion.following_error_inc) > window:
                return False
        elif self._following_ns or self.following_error:
            return False
        self._last_position_inc = position_inc
        self._last_sample_ns = sample_ns
        self._stalled_ns = 0
        if following:
            self._following_ns = 0
            self.following_error = False
        return True

    def _check_following_error(self, dt_ns: int) -> None:
        window = self._window_inc
        error = abs(self._motion.following_error_inc)
        if window == FOLLOWING_ERROR_OFF or error <= window:
            self._following_ns = 0
            self.following_error = False
            return
        self._following_ns += dt_ns
        if self._following_ns > self._following_timeout_ns:
            self.following_error = True
            self.drive.fault(EMCY_FOLLOWING_ERROR,
                             f"following error {error} increments beyond 0x6065 = {window}")
