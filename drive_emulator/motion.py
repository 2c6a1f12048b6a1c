"""What the drive's power stage does in each state and mode, between two SYNCs.

Cyclic synchronous torque (CST) passes the target torque straight to the current loop. The
drive's own speed loop (PI at 5 kHz) serves cyclic synchronous velocity (CSV), cyclic
synchronous position (CSP, through a position P loop) and the stopping ramps of quick stop and
fault reaction. With the power stage off the holding brake is engaged.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from dbc.cia402 import MODE_CSP, MODE_CST, MODE_CSV, SW_OP_MODE_13, SW_TARGET_REACHED, PowerState

if TYPE_CHECKING:
    from drive_emulator.drive import ServoDrive

SPEED_LOOP_SUBSTEPS = 2
STANDSTILL_RAD_S = 0.05
POSITION_LOOP_GAIN_1_S = 60.0


class MotionControl:
    """The drive's motion functions; reads its targets from the drive's object store."""

    def __init__(self, drive: ServoDrive) -> None:
        self.drive = drive
        axis = drive.config.axis
        inertia = axis.motor_side_inertia_kgm2
        omega_bw = 2 * math.pi * drive.config.speed_loop_bandwidth_hz
        self._kp_nm_s_rad = inertia * omega_bw
        self._ki_nm_rad = self._kp_nm_s_rad * omega_bw / 4
        self.reset()

    def reset(self) -> None:
        """Power-on state: no command, brake engaged, speed loop idle."""
        self.torque_command_nm = 0.0
        self.torque_limited = False
        self.speed_loop = False
        self.speed_reference_rad_s = 0.0
        self._speed_target_rad_s = 0.0
        self._ramp_rad_s2 = 0.0
        self._speed_integral_nm = 0.0
        self.offset_inc = 0
        self.following_error_inc = 0
        self.target_reached = False

    # --------------------------------------------------------------------------- per SYNC
    def on_sync(self) -> None:
        """Choose the command for the next period from the state and mode."""
        drive = self.drive
        state = drive.device.state
        get = drive.store.get
        values = drive.store.values
        if state is PowerState.OPERATION_ENABLED:
            mode = values[(0x6060, 0)]
            if mode == MODE_CST:
                self.speed_loop = False
                self.target_reached = False
                target = int(values[(0x6071, 0)]) + int(values[(0x60B2, 0)])
                rated_mnm = int(values[(0x6076, 0)])
                self.torque_command_nm = self._limit(target * rated_mnm / 1e6)
            elif mode == MODE_CSV:
                self._enter_speed_loop(get(0x60FF, 0) / drive._inc_per_rad, ramp_rad_s2=0.0)
            elif mode == MODE_CSP:
                error_inc = get(0x607A, 0) - drive.position_increments()
                self.following_error_inc = error_inc
                speed = error_inc * POSITION_LOOP_GAIN_1_S / drive._inc_per_rad
                self._enter_speed_loop(speed, ramp_rad_s2=0.0)
            else:
                self._enter_speed_loop(0.0, ramp_rad_s2=self._quick_stop_rad_s2())
        elif state in (PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT_REACTION_ACTIVE):
            option = get(0x605A, 0) if state is PowerState.QUICK_STOP_ACTIVE else get(0x605E, 0)
            drive.device.quick_stop_stays = option in (5, 6, 7, 8)
            if option == 0:
                self._power_off()
                drive.device.reaction_complete()
            else:
                self._enter_speed_loop(0.0, ramp_rad_s2=self._quick_stop_rad_s2())
                if abs(drive.model.motor_speed_rad_s) < STANDSTILL_RAD_S and (
                    self.speed_reference_rad_s == 0.0
                ):
                    self.target_reached = True
                    drive.device.reaction_complete()
                    if not drive.powered:
                        self._power_off()
        else:
            self._power_off()
        max_speed: float = values[(0x6080, 0)] * 2 * math.pi / 60  # type: ignore[operator]
        if max_speed > 0 and abs(drive.model.motor_speed_rad_s) > 1.1 * max_speed:
            drive.raise_fault(0x8400, "motor speed above 110 % of 0x6080")

    def _quick_stop_rad_s2(self) -> float:
        return self.drive.store.get(0x6085, 0) / self.drive._inc_per_rad

    def _limit(self, torque_nm: float) -> float:
        values = self.drive.store.values
        limit_nm: float = values[(0x6072, 0)] * values[(0x6076, 0)] / 1e6  # type: ignore[operator]
        self.torque_limited = abs(torque_nm) > limit_nm
        return max(-limit_nm, min(limit_nm, torque_nm))

    def _enter_speed_loop(self, target_rad_s: float, ramp_rad_s2: float) -> None:
        if not self.speed_loop:
            self.speed_loop = True
            self.speed_reference_rad_s = self.drive.model.motor_speed_rad_s
            self._speed_integral_nm = self.drive.model.motor_torque_nm
        self._speed_target_rad_s = target_rad_s
        self._ramp_rad_s2 = ramp_rad_s2

    def _power_off(self) -> None:
        self.speed_loop = False
        self.torque_command_nm = 0.0
        self.torque_limited = False

    # ------------------------------------------------------------------------- between SYNCs
    def advance(self, substeps: int, substep_ns: int) -> None:
        """Integrate the plant over ``substeps`` steps with the present command."""
        model = self.drive.model
        brake = not self.drive.powered
        if not self.speed_loop:
            model.advance(self.torque_command_nm, substeps * substep_ns / 1e9, brake)
            return
        done = 0
        while done < substeps:
            n = min(SPEED_LOOP_SUBSTEPS, substeps - done)
            dt_s = n * substep_ns / 1e9
            self._ramp_reference(dt_s)
            error = self.speed_reference_rad_s - model.motor_speed_rad_s
            self._speed_integral_nm += self._ki_nm_rad * error * dt_s
            torque = self._limit(self._kp_nm_s_rad * error + self._speed_integral_nm)
            if self.torque_limited:
                self._speed_integral_nm -= self._ki_nm_rad * error * dt_s
            self.torque_command_nm = torque
            model.advance(torque, dt_s, brake)
            done += n

    def _ramp_reference(self, dt_s: float) -> None:
        target = self._speed_target_rad_s
        if self._ramp_rad_s2 <= 0:
            self.speed_reference_rad_s = target
            return
        step = self._ramp_rad_s2 * dt_s
        delta = target - self.speed_reference_rad_s
        self.speed_reference_rad_s = target if abs(delta) <= step else (
            self.speed_reference_rad_s + math.copysign(step, delta)
        )

    # ------------------------------------------------------------------------------- status
    def status_bits(self) -> int:
        """Mode-specific statusword bits: target reached (10), following error (13)."""
        bits = SW_TARGET_REACHED if self.target_reached else 0
        window = self.drive.store.get(0x6065, 0)
        if self.drive.store.get(0x6060, 0) == MODE_CSP and abs(self.following_error_inc) > window:
            bits |= SW_OP_MODE_13
        return bits

    def digital_inputs(self) -> int:
        """0x60FD: bit 0 negative limit, bit 1 positive limit (from the load position)."""
        axis = self.drive.config.axis
        position_m = self.drive.model.position_m
        bits = 0
        if position_m <= axis.travel_min_m:
            bits |= 0x1
        if position_m >= axis.travel_max_m:
            bits |= 0x2
        return bits
