"""Homing mode (0x6060 = 6): methods 17-22 (limit or home switch) and 35/37 (here).

A switch method is one rule: the home position is the point where a switch signal changes from
state A while moving in the final direction d. If the signal is not in state A at the start,
the drive searches in direction -d at the search speed (0x6099:1) until it is; if it is, the
drive runs to the change in direction d at the search speed and backs off at the zero speed
(0x6099:2) until it is in state A again. Then it approaches in direction d at the zero speed
and latches the home position at the change. Every change of speed uses the homing
acceleration (0x609A). The position actual value at the home position becomes the home offset
(0x607C).

======  ===================  ===  ==========
method  signal               d    state A
======  ===================  ===  ==========
17      negative limit       +    on
18      positive limit       -    on
19      home (positive)      -    on
20      home (positive)      +    off
21      home (negative)      +    on
22      home (negative)      -    off
35, 37  current position
======  ===================  ===  ==========

A limit switch reached in the direction of motion that is not the method's signal is a homing
error. Statusword bits 10/12/13 follow CiA 402: in progress 0/0/0, not started or interrupted
1/0/0, attained 0/1/0, completed 1/1/0, error 0/0/1 (bit 10 too at standstill).
"""

from __future__ import annotations

from enum import Enum
from typing import TYPE_CHECKING, Protocol

from dbc.cia402 import SW_OP_MODE_12, SW_OP_MODE_13, SW_TARGET_REACHED
from drive_emulator.axis_drive import AxisDrive

if TYPE_CHECKING:
    from drive_emulator.dio import DigitalIo

NEGATIVE_LIMIT, POSITIVE_LIMIT, HOME = "negative limit", "positive limit", "home"
SWITCH_METHODS: dict[int, tuple[str, int, bool]] = {
    17: (NEGATIVE_LIMIT, +1, True),
    18: (POSITIVE_LIMIT, -1, True),
    19: (HOME, -1, True),
    20: (HOME, +1, False),
    21: (HOME, +1, True),
    22: (HOME, -1, False),
}
CURRENT_POSITION_METHODS = (35, 37)
SUPPORTED_METHODS = frozenset((*SWITCH_METHODS, *CURRENT_POSITION_METHODS))


class HomingPhase(Enum):
    """Where the homing procedure is."""

    IDLE = "not started"
    SEARCH = "searching the switch"
    FAST_APPROACH = "running to the edge"
    BACK_OFF = "backing off the edge"
    APPROACH = "approaching the edge"
    STOPPING = "attained, stopping"
    DONE = "completed"
    INTERRUPTED = "interrupted"
    ERROR = "error"


class HomingDrive(AxisDrive, Protocol):
    """What the homing procedure reads of its drive and the calls it makes."""

    @property
    def dio(self) -> DigitalIo: ...

    def quick_stop_rad_s2(self) -> float: ...

    def set_position_actual(self, position_inc: int) -> None: ...


class Homing:
    """The homing procedure of one drive."""

    def __init__(self, drive: HomingDrive) -> None:
        self.drive = drive
        self._cycle = drive.cycle_values
        self.phase = HomingPhase.IDLE
        self.homed = False
        self.error = ""
        self._method = 0

    def reset(self) -> None:
        """Power-on: not homed, not started."""
        self.phase = HomingPhase.IDLE
        self.homed = False
        self.error = ""

    # --------------------------------------------------------------------------- commands
    def start(self) -> None:
        """Controlword bit 4 rose in homing mode with operation enabled."""
        drive = self.drive
        self._method = drive.store.get(0x6098, 0)
        self.error = ""
        if self._method in CURRENT_POSITION_METHODS:
            drive.set_position_actual(drive.store.get(0x607C, 0))
            self.homed = True
            self.phase = HomingPhase.DONE
            return
        if self._method not in SWITCH_METHODS:
            self._fail(f"homing method {self._method} is not supported")
            return
        signal, _, state_a = SWITCH_METHODS[self._method]
        self.phase = (HomingPhase.FAST_APPROACH if self._signal(signal) == state_a
                      else HomingPhase.SEARCH)

    def interrupt(self) -> None:
        """Bit 4 fell, halt, or the mode changed while homing ran."""
        if self.phase in _MOVING:
            self.phase = HomingPhase.INTERRUPTED

    def _fail(self, reason: str) -> None:
        self.phase = HomingPhase.ERROR
        self.error = reason

    # ------------------------------------------------------------------------------ cycle
    def cycle(self) -> None:
        """One control cycle in homing mode with the power stage following."""
        drive, cycle = self.drive, self._cycle
        loops = drive.loops
        phase = self.phase
        accel = drive.store.get(0x609A, 0) / cycle.inc_per_rad
        if phase in _SEEKING:
            signal, direction, state_a = SWITCH_METHODS[self._method]
            in_a = self._signal(signal) == state_a
            velocity = drive.model.motor_speed_rad_s
            if phase is HomingPhase.SEARCH and in_a:
                phase = self.phase = HomingPhase.APPROACH
            elif phase is HomingPhase.FAST_APPROACH and not in_a:
                phase = self.phase = HomingPhase.BACK_OFF
            elif phase is HomingPhase.BACK_OFF and in_a:
                phase = self.phase = HomingPhase.APPROACH
            elif phase is HomingPhase.APPROACH and not in_a and velocity * direction > 0:
                drive.set_position_actual(drive.store.get(0x607C, 0))
                self.homed = True
                self.phase = HomingPhase.STOPPING
                loops.speed(0.0, accel)
                return
            moving = direction if phase in (HomingPhase.FAST_APPROACH,
                                            HomingPhase.APPROACH) else -direction
            fast = phase in (HomingPhase.SEARCH, HomingPhase.FAST_APPROACH)
            speed = drive.store.get(0x6099, 1 if fast else 2) / cycle.inc_per_rad
            if self._blocked(moving, signal):
                self._fail(f"limit switch reached moving {'+' if moving > 0 else '-'} "
                           f"before the {signal} signal of method {self._method}")
                loops.speed(0.0, drive.quick_stop_rad_s2())
                return
            loops.speed(moving * speed, accel)
        elif phase is HomingPhase.STOPPING or phase is HomingPhase.INTERRUPTED:
            if self._stopped():
                loops.hold()
                if phase is HomingPhase.STOPPING:
                    self.phase = HomingPhase.DONE
            else:
                loops.speed(0.0, accel)
        elif phase is HomingPhase.ERROR and not self._stopped():
            loops.speed(0.0, drive.quick_stop_rad_s2())
        else:
            loops.hold()

    def _signal(self, signal: str) -> bool:
        dio = self.drive.dio
        if signal == NEGATIVE_LIMIT:
            return dio.negative_limit()
        if signal == POSITIVE_LIMIT:
            return dio.positive_limit()
        return dio.home_switch()

    def _blocked(self, moving: int, signal: str) -> bool:
        dio = self.drive.dio
        if moving > 0:
            return signal != POSITIVE_LIMIT and dio.positive_limit()
        return signal != NEGATIVE_LIMIT and dio.negative_limit()

    def _stopped(self) -> bool:
        loops = self.drive.loops
        return (abs(self.drive.model.motor_speed_rad_s) < self._cycle.standstill_rad_s
                and (loops.speed_settled or loops.speed_reference_rad_s == 0.0))

    # ----------------------------------------------------------------------------- status
    def status_bits(self) -> int:
        """Statusword bits 10, 12 and 13 in homing mode."""
        phase = self.phase
        if phase is HomingPhase.DONE:
            return SW_OP_MODE_12 | SW_TARGET_REACHED
        if phase is HomingPhase.STOPPING:
            return SW_OP_MODE_12
        if phase is HomingPhase.ERROR:
            standstill = abs(self.drive.model.motor_speed_rad_s) < self._cycle.standstill_rad_s
            return SW_OP_MODE_13 | (SW_TARGET_REACHED if standstill else 0)
        if phase is HomingPhase.IDLE or phase is HomingPhase.INTERRUPTED:
            return SW_TARGET_REACHED
        return 0


_SEEKING = frozenset({HomingPhase.SEARCH, HomingPhase.FAST_APPROACH, HomingPhase.BACK_OFF,
                      HomingPhase.APPROACH})
_MOVING = _SEEKING | {HomingPhase.STOPPING}
