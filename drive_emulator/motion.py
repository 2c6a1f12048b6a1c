"""What the drive does in each state and mode, once per control cycle.

Operation enabled: cyclic synchronous torque (CST) passes the target torque (0x6071 + 0x60B2)
to the current loop; velocity (CSV, 0x60FF + 0x60B1) runs the speed loop; position (CSP,
0x607A) runs the position loop with velocity and acceleration feed-forward from the setpoint
differences; homing runs :mod:`drive_emulator.homing`. Software limits (0x607D) and limit
switches stop motion past them in every mode and set the internal-limit bit. Halt (bit 8)
stops on the slow-down ramp (0x6084). The torque limit is 0x6072 within the motor's peak
torque–speed envelope, and its continuous (S1) torque while the I²t supervision folds it back.

Quick stop (0x605A) and fault reaction (0x605E) stop on the slow-down ramp (options 1, 5),
the quick-stop ramp 0x6085 (2, 6) or at the torque limit (3, 4, 7, 8); option 0 disables at
once. Disable operation / shutdown stop first on the slow-down ramp when 0x605C / 0x605B ask
for it. A stop is complete below the velocity threshold 0x606F. Every switch-off goes through
the brake's engage delay (:mod:`drive_emulator.brake`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Final, Protocol

from dbc.cia402 import (
    CW_HALT,
    MODE_CSP,
    MODE_CST,
    MODE_CSV,
    MODE_HOMING,
    SW_INTERNAL_LIMIT,
    SW_OP_MODE_12,
    SW_OP_MODE_13,
    SW_TARGET_REACHED,
    PowerState,
)
from dbc.rounding import round_int
from drive_emulator.axis_drive import AxisDrive
from drive_emulator.brake import Stage
from drive_emulator.loops import LoopMode
from drive_emulator.objects import Key

if TYPE_CHECKING:
    from drive_emulator.brake import PowerStage
    from drive_emulator.cia402 import Cia402Device
    from drive_emulator.config import DriveConfig
    from drive_emulator.dio import DigitalIo
    from drive_emulator.homing import Homing
    from drive_emulator.supervision import Supervisor

LIMIT_BAND_M: Final = 0.0005  # CST: leaves a limit once this far back from it
MAX_SETPOINT_INTERVAL_NS: Final = 100_000_000  # CSP without SYNC: slower setpoints hold between
CYCLIC_MODES = (MODE_CSP, MODE_CSV, MODE_CST)
SUPPORTED_MODES = frozenset((0, MODE_HOMING, *CYCLIC_MODES))
# Final: read as globals in the interpreter (faster than an Enum member), as constants compiled
_QS: Final = PowerState.QUICK_STOP_ACTIVE
_FRA: Final = PowerState.FAULT_REACTION_ACTIVE
_OE: Final = PowerState.OPERATION_ENABLED
_ON: Final = Stage.ON
_OFF: Final = Stage.OFF
_LOOP_SPEED: Final = LoopMode.SPEED
_LOOP_POSITION: Final = LoopMode.POSITION
_MODE: Final = (0x6060, 0)
_MAX_TORQUE: Final = (0x6072, 0)
_TARGET_TORQUE: Final = (0x6071, 0)
_TORQUE_OFFSET: Final = (0x60B2, 0)
_TARGET_POSITION: Final = (0x607A, 0)
_TARGET_VELOCITY: Final = (0x60FF, 0)
_VELOCITY_OFFSET: Final = (0x60B1, 0)


class MotionDrive(AxisDrive, Protocol):
    """What the motion functions read of their drive (of its cycle's values, they set
    ``brake_engaged``)."""

    @property
    def config(self) -> DriveConfig: ...
    @property
    def dio(self) -> DigitalIo: ...
    @property
    def device(self) -> Cia402Device: ...
    @property
    def stage(self) -> PowerStage: ...
    @property
    def homing(self) -> Homing: ...
    @property
    def supervisor(self) -> Supervisor: ...


class MotionControl:
    """The drive's motion functions; reads its targets from the drive's object store."""

    def __init__(self, drive: MotionDrive) -> None:
        self.drive = drive
        self._cycle = drive.cycle_values
        self._values: dict[Key, Any] = drive.store.values
        self._loops = drive.loops
        self._stage = drive.stage
        self._device = drive.device
        self._dio = drive.dio
        self._motor = drive.config.axis.motor
        self._corner_rad_s = self._motor.corner_speed_rad_s
        self._inertia_kgm2 = self._loops.inertia_kgm2  # motor side and load, as tuned
        self._negative_switch_m = drive.config.negative_limit_switch_m
        self._positive_switch_m = drive.config.positive_limit_switch_m
        self.refresh()
        self.reset()

    def refresh(self) -> None:
        """Re-read the parameters cached between cycles (after a configuration write)."""
        store = self.drive.store
        self._values = store.values
        self._nm_per_permille = store.get(0x6076, 0) / 1e6
        self._low_inc = float(store.get(0x607D, 1))  # the limits' increments, as positions
        self._high_inc = float(store.get(0x607D, 2))
        self._soft_limits = self._low_inc < self._high_inc
        inc_per_rad = self._cycle.inc_per_rad
        self._slow_down_rad_s2 = store.get(0x6084, 0) / inc_per_rad
        self._quick_stop_rad_s2 = store.get(0x6085, 0) / inc_per_rad
        self._quick_stop_inc_s2 = store.get(0x6085, 0)
        self._band_inc = LIMIT_BAND_M * self.drive.config.increments_per_m

    def reset(self) -> None:
        """Power-on: no mode, nothing limited."""
        self.active_mode = 0
        self.slow_down = False
        self.following_error_inc = 0
        self.position_limited = False
        self.target_reached = False
        self.status = 0
        self._override = 0
        self._limit_inc = 0.0
        self._last_target = 0
        self._last_velocity_ff = 0.0
        self._csp_primed = False
        self._target_ns = 0

    # ------------------------------------------------------------------------ the cycle
    def cycle(self, now_ns: int, synced: bool, dt_ns: int) -> None:
        """Choose the command until the next cycle from the state and the mode."""
        drive, cycle = self.drive, self._cycle
        values, loops, stage = self._values, self._loops, self._stage
        mode = values[_MODE]
        if mode != self.active_mode:
            self._enter_mode(mode)
        speed = cycle.cycle_speed_rad_s
        limit_nm = values[_MAX_TORQUE] * self._nm_per_permille
        if speed > self._corner_rad_s or speed < -self._corner_rad_s:
            limit_nm = min(limit_nm, self._motor.torque_limit_nm(speed))
        if drive.supervisor.foldback:  # I²t: held to the continuous (S1) torque
            limit_nm = min(limit_nm, self._motor.continuous_torque_nm(speed))
        loops.limit_nm = limit_nm
        device = self._device
        state = device.state
        if state is _OE:
            self.slow_down = False
            if stage.stage is not _ON:
                stage.update(True, now_ns)
        else:
            stopping = state is _QS or state is _FRA
            if stopping:
                self._stop_reaction(state)
                state = device.state
                stopping = state is _QS or state is _FRA
            stage.update(state is _OE or self.slow_down or (stopping and stage.energised),
                         now_ns)
        cycle.brake_engaged = stage.brake_applied or self._dio.brake_forced
        bits = 0
        if stage.stage is _ON:
            if state is _OE:
                bits = self._operate(synced, dt_ns)
            elif self.slow_down and not (state is _QS or state is _FRA):
                if self._stopped():
                    self.slow_down = False
                    loops.hold()
                else:
                    loops.speed(0.0, self._slow_down_rad_s2)
            elif not (state is _QS or state is _FRA):
                loops.hold()
        else:
            self._csp_primed = False
            self.position_limited = False
            if stage.stage is _OFF:
                loops.off()
                self.slow_down = False
            else:
                loops.hold()
        if mode == MODE_HOMING:
            bits = drive.homing.status_bits()
        elif self.target_reached:
            bits |= SW_TARGET_REACHED
        if mode == MODE_CSP and drive.supervisor.following_error:
            bits |= SW_OP_MODE_13
        if loops.torque_limited or self.position_limited:
            bits |= SW_INTERNAL_LIMIT
        self.status = bits

    def cyclic_cycle(self, now_ns: int, dt_ns: int, speed_rad_s: float,
                     position_inc: float, load_m: float) -> bool:
        """:meth:`cycle` after a SYNC in CST or CSP, operation enabled and the brake open,
        without halt, I²t fold-back or a limit in the way (the lean cyclic path): True when
        so, and done; False, with nothing changed, when :meth:`cycle` must run instead."""
        drive, cycle = self.drive, self._cycle
        values, stage = self._values, self._stage
        mode = values[_MODE]
        if (mode != self.active_mode or (mode != MODE_CST and mode != MODE_CSP)
                or self._device.state is not _OE or stage.stage is not _ON
                or cycle.controlword & CW_HALT or drive.supervisor.foldback):
            return False
        if mode == MODE_CST:
            if self._override:
                return False
            if load_m >= self._positive_switch_m or load_m <= self._negative_switch_m or (
                    self._soft_limits and not self._low_inc < position_inc < self._high_inc):
                return False
        loops = self._loops
        limit_nm = values[_MAX_TORQUE] * self._nm_per_permille
        if speed_rad_s > self._corner_rad_s or speed_rad_s < -self._corner_rad_s:
            limit_nm = min(limit_nm, self._motor.torque_limit_nm(speed_rad_s))
        loops.limit_nm = limit_nm
        self.slow_down = False
        cycle.brake_engaged = stage.brake_applied or self._dio.brake_forced
        self.target_reached = False
        bits = SW_OP_MODE_12
        if mode == MODE_CST:
            self.position_limited = False
            loops.torque((values[_TARGET_TORQUE] + values[_TORQUE_OFFSET]) * self._nm_per_permille)
        else:
            self._csp(True, dt_ns)
            if drive.supervisor.following_error:
                bits |= SW_OP_MODE_13
        if loops.torque_limited or self.position_limited:
            bits |= SW_INTERNAL_LIMIT
        self.status = bits
        return True

    def _enter_mode(self, mode: int) -> None:
        drive = self.drive
        if self.active_mode == MODE_HOMING:
            drive.homing.interrupt()
        self.active_mode = mode
        self._override = 0
        self._csp_primed = False
        self.following_error_inc = 0

    def _stop_reaction(self, state: PowerState) -> None:
        """Quick stop or fault reaction: stop as the option code says, then complete."""
        device, loops = self._device, self._loops
        quick_stop = state is _QS
        option = self._values[(0x605A, 0) if quick_stop else (0x605E, 0)]
        device.quick_stop_stays = quick_stop and option in (5, 6, 7, 8)
        if not self._stage.follows or option == 0 or self._stopped():
            device.reaction_complete()
            self.target_reached = True
            if self._stage.energised:
                loops.hold()
            return
        self.target_reached = False
        if option in (1, 5):
            loops.speed(0.0, self._slow_down_rad_s2)
        elif option in (2, 6):
            loops.speed(0.0, self._quick_stop_rad_s2)
        else:  # 3, 4, 7, 8: at the torque limit
            loops.speed(0.0, 0.0)

    def _operate(self, synced: bool, dt_ns: int) -> int:
        """Operation enabled, brake open: run the mode; return statusword bit 12/13."""
        drive, cycle = self.drive, self._cycle
        loops = self._loops
        mode = self.active_mode
        if cycle.controlword & CW_HALT:
            if mode == MODE_HOMING:
                drive.homing.interrupt()
            if self._stopped():
                loops.hold()
                self.target_reached = True
            else:
                loops.speed(0.0, self._slow_down_rad_s2)
            return 0
        self.target_reached = False
        if mode == MODE_CST:
            self._cst()
        elif mode == MODE_CSP:
            self._csp(synced, dt_ns)
            return SW_OP_MODE_12
        elif mode == MODE_CSV:
            self._csv()
        elif mode == MODE_HOMING:
            self.position_limited = False
            drive.homing.cycle()
            return 0
        else:
            loops.hold()
            return 0
        return SW_OP_MODE_12

    # ---------------------------------------------------------------------------- modes
    def _blocked(self, position_inc: float) -> tuple[bool, bool]:
        """Motion blocked in the positive / negative direction (switch or software limit)."""
        load_m = self._cycle.cycle_load_m
        positive = load_m >= self._positive_switch_m
        negative = load_m <= self._negative_switch_m
        if self._soft_limits:
            positive = positive or position_inc >= self._high_inc
            negative = negative or position_inc <= self._low_inc
        return positive, negative

    def _cst(self) -> None:
        values, loops = self._values, self._loops
        torque_nm = (values[_TARGET_TORQUE] + values[_TORQUE_OFFSET]) * self._nm_per_permille
        position = self._cycle.cycle_position_inc
        block_positive, block_negative = self._blocked(position)
        if self._override and not (block_positive or block_negative):
            # stay at the limit until the command has moved the axis clearly away from it
            block_positive = self._override > 0 and position > self._limit_inc - self._band_inc
            block_negative = self._override < 0 and position < self._limit_inc + self._band_inc
        if block_positive or block_negative:
            direction = 1 if block_positive else -1
            if self._override != direction:
                self._override = direction
                self._limit_inc = position
            if self._soft_limits:  # hold the software limit itself when beyond it
                if position >= self._high_inc and direction > 0:
                    self._limit_inc = self._high_inc
                elif position <= self._low_inc and direction < 0:
                    self._limit_inc = self._low_inc
            self.position_limited = True
            loops.torque_at_limit(torque_nm, self._limit_inc, direction)
            return
        self._override = 0
        self.position_limited = False
        loops.torque(torque_nm)

    def _csv(self) -> None:
        cycle = self._cycle
        values = self._values
        velocity: float = values[_TARGET_VELOCITY] + values[_VELOCITY_OFFSET]
        position = cycle.cycle_position_inc
        block_positive, block_negative = self._blocked(position)
        wanted = velocity
        if self._soft_limits:
            braking = 2.0 * self._quick_stop_inc_s2
            velocity = min(velocity, math.sqrt(braking * max(self._high_inc - position, 0.0)))
            velocity = max(velocity, -math.sqrt(braking * max(position - self._low_inc, 0.0)))
        if block_positive:
            velocity = min(velocity, 0.0)
        if block_negative:
            velocity = max(velocity, 0.0)
        self.position_limited = velocity != wanted
        self._loops.speed(velocity / cycle.inc_per_rad, 0.0)

    def _csp(self, synced: bool, dt_ns: int) -> None:
        cycle = self._cycle
        loops = self._loops
        target: int = self._values[_TARGET_POSITION]
        measured = cycle.cycle_position_inc
        if loops.mode is _LOOP_POSITION:
            self.following_error_inc = round_int(loops.demand_inc - measured)
        changed = target != self._last_target
        if not (synced or changed or not self._csp_primed):
            return  # between setpoints: the loops follow the extrapolated demand
        now_ns = cycle.cycle_ns
        if synced and cycle.sync_period_s > 0:
            period_s = cycle.sync_period_s
        else:  # a target without SYNC: the interval since the last change, within reason
            period_s = min(max(now_ns - self._target_ns, cycle.control_cycle_ns),
                           MAX_SETPOINT_INTERVAL_NS) / 1e9
        if changed:
            self._target_ns = now_ns
        if self._csp_primed:
            velocity_ff = (target - self._last_target) / period_s
            accel_ff = (velocity_ff - self._last_velocity_ff) / period_s
        else:
            velocity_ff = accel_ff = 0.0
            self._csp_primed = True
        self._last_target = target
        self._last_velocity_ff = velocity_ff
        demand = float(target)
        if self._soft_limits and not self._low_inc <= demand <= self._high_inc:
            demand = min(max(demand, self._low_inc), self._high_inc)
            velocity_ff = accel_ff = 0.0
        block_positive, block_negative = self._blocked(measured)
        if block_positive and demand > measured:
            demand, velocity_ff, accel_ff = min(measured, loops.demand_inc), 0.0, 0.0
        if block_negative and demand < measured:
            demand, velocity_ff, accel_ff = max(measured, loops.demand_inc), 0.0, 0.0
        self.position_limited = demand != target
        torque_ff_nm = self._inertia_kgm2 * accel_ff / cycle.inc_per_rad
        loops.position(demand, velocity_ff, period_s, torque_ff_nm)

    # --------------------------------------------------------------------------- helpers
    def _stopped(self) -> bool:
        loops = self._loops
        if abs(self.drive.model.motor_speed_rad_s) >= self._cycle.standstill_rad_s:
            return False
        return loops.mode is not _LOOP_SPEED or (
            loops.speed_settled and loops.speed_reference_rad_s == 0.0)
