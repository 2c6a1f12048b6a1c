"""The drive's inner loops between two control cycles: torque, speed and position.

Torque (CST) passes the command straight to the current loop of the plant, one plant call per
period. The speed loop is a PI at 5 kHz (every two 10 kHz substeps) with anti-windup at the
torque limit and a speed reference that may ramp (quick stop, homing), the ramp's torque fed
forward. The position loop (CSP, holds) runs at the same rate: P on the position error in
increments plus the velocity feed-forward of the setpoint stream, the demand extrapolated
along that velocity within the period so a 1 kHz setpoint stream is followed without a cycle
of lag. Both run in the numba kernel of :mod:`drive_emulator.loop_kernel`; the encoder is
read through ``offset_inc`` once per call (an injected encoder error included).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import Enum
from typing import Final

from drive_emulator import loop_kernel as lk
from drive_emulator.plant import AxisModel
from drive_emulator.plant import kernel as kn


class LoopMode(Enum):
    """Which loop produces the torque."""

    OFF = "off"
    TORQUE = "torque"
    SPEED = "speed"
    POSITION = "position"


# the members as module names: a global is read ten times faster than an Enum member (3.11),
# and Final ones are constants to the compiled build
_OFF: Final = LoopMode.OFF
_TORQUE: Final = LoopMode.TORQUE
_SPEED: Final = LoopMode.SPEED
_POSITION: Final = LoopMode.POSITION


class MotionLoops:
    """Speed and position loops of one drive around its plant.

    Args:
        model: the axis plant.
        substep_s: the plant substep.
        inc_per_rad: position increments per motor radian.
        measured_inc: the measured position (encoder, offset applied), increments.
        offset_inc: what the encoder adds to the motor angle (offset and encoder error).
        bandwidth_hz: speed-loop bandwidth.
        position_gain_1_s: position-loop gain.
    """

    def __init__(self, model: AxisModel, substep_s: float, inc_per_rad: float,
                 measured_inc: Callable[[], float], offset_inc: Callable[[], float],
                 bandwidth_hz: float, position_gain_1_s: float) -> None:
        self.model = model
        self._substep_s = substep_s
        self._rad_per_inc = 1.0 / inc_per_rad
        self._measured_inc = measured_inc
        self._offset_inc = offset_inc
        self._loop = lk.new_loop_vector()
        params = model.params
        inertia = params.motor_side_inertia_kgm2
        self.inertia_kgm2 = inertia + params.moving_mass_kg * params.screw_ratio_m_rad ** 2
        omega_bw = 2 * math.pi * bandwidth_hz
        self._kp_nm_s_rad = inertia * omega_bw
        self._ki_nm_rad = self._kp_nm_s_rad * omega_bw / 4
        self._kpos_1_s = position_gain_1_s
        self.limit_nm = math.inf
        loop = self._loop
        loop[lk.L_KP], loop[lk.L_KI], loop[lk.L_KPOS] = (
            self._kp_nm_s_rad, self._ki_nm_rad, position_gain_1_s)
        loop[lk.L_RAD_PER_INC], loop[lk.L_INC_PER_RAD] = self._rad_per_inc, inc_per_rad
        loop[lk.L_SUBSTEP_S], loop[lk.L_INERTIA] = substep_s, self.inertia_kgm2
        # the kernels' machine code for this drive's arguments, bound at the first call of each
        self._plant_kernel: Callable[..., None] = self._bind_plant_kernel
        self._loops_kernel: Callable[..., tuple[float, float, float, float, float, float, bool]]
        self._loops_kernel = self._bind_loops_kernel
        self.reset()

    def reset(self) -> None:
        """No torque, loops idle."""
        self.mode = _OFF
        self.torque_command_nm = 0.0
        self.torque_limited = False
        self.speed_reference_rad_s = 0.0
        self._speed_target_rad_s = 0.0
        self._ramp_rad_s2 = 0.0
        self._integral_nm = 0.0
        self._torque_ff_nm = 0.0
        self.demand_inc = 0.0
        self._demand_start_inc = 0.0
        self._velocity_ff_inc_s = 0.0
        self._horizon_s = 0.0
        self._elapsed_s = 0.0
        self._clamp_direction = 0
        self._clamp_nm = 0.0

    # ------------------------------------------------------------------------- commands
    def off(self) -> None:
        """Power stage off: no torque."""
        self.mode = _OFF
        self.torque_command_nm = 0.0
        self.torque_limited = False

    def torque(self, torque_nm: float) -> None:
        """Cyclic torque: ``torque_nm`` (clamped to the limit) until the next cycle."""
        self.mode = _TORQUE
        limit = self.limit_nm
        self.torque_limited = abs(torque_nm) > limit
        self.torque_command_nm = max(-limit, min(limit, torque_nm))

    def speed(self, target_rad_s: float, ramp_rad_s2: float = 0.0) -> None:
        """Speed loop to ``target_rad_s``, reference ramped at ``ramp_rad_s2`` (0: a step)."""
        if self.mode is not _SPEED:
            if self.mode is not _POSITION:
                self._bumpless()
            self.speed_reference_rad_s = self.model.motor_speed_rad_s
            self.mode = _SPEED
        self._speed_target_rad_s = target_rad_s
        self._ramp_rad_s2 = ramp_rad_s2

    def position(self, demand_inc: float, velocity_ff_inc_s: float = 0.0,
                 horizon_s: float = 0.0, torque_ff_nm: float = 0.0) -> None:
        """Position loop on ``demand_inc``, moving at ``velocity_ff_inc_s`` for ``horizon_s``."""
        if self.mode is not _POSITION:
            if self.mode is not _SPEED:
                self._bumpless()
            self.mode = _POSITION
        self.demand_inc = self._demand_start_inc = demand_inc
        self._velocity_ff_inc_s = velocity_ff_inc_s
        self._horizon_s = horizon_s
        self._elapsed_s = 0.0
        self._torque_ff_nm = torque_ff_nm
        self._clamp_direction = 0

    def torque_at_limit(self, torque_nm: float, limit_inc: float, direction: int) -> None:
        """Cyclic torque that cannot push past a limit: at most what holds ``limit_inc``.

        The position loop holds ``limit_inc``; the torque applied is the smaller (``direction``
        +1, a positive limit) or larger (-1) of ``torque_nm`` and the holding torque, so the
        command still moves the axis away from the limit but never beyond it.
        """
        if self.mode is not _POSITION:
            self._bumpless()
            self.mode = _POSITION
        self.demand_inc = self._demand_start_inc = limit_inc
        self._velocity_ff_inc_s = 0.0
        self._horizon_s = 0.0
        self._torque_ff_nm = 0.0
        self._clamp_direction = direction
        self._clamp_nm = max(-self.limit_nm, min(self.limit_nm, torque_nm))

    def hold(self) -> None:
        """Hold the present position (keeps the hold point while already holding)."""
        if (self.mode is _POSITION and self._velocity_ff_inc_s == 0.0
                and self._torque_ff_nm == 0.0 and not self._clamp_direction):
            return
        self.position(self._measured_inc())

    def shift(self, delta_inc: float) -> None:
        """The position was re-referenced by ``delta_inc``: move the demand with it."""
        self.demand_inc += delta_inc
        self._demand_start_inc += delta_inc

    def _bumpless(self) -> None:
        self._integral_nm = self.model.motor_torque_nm
        self._torque_ff_nm = 0.0

    @property
    def speed_settled(self) -> bool:
        """The speed reference reached its target."""
        return self.speed_reference_rad_s == self._speed_target_rad_s

    # ---------------------------------------------------------------------- integration
    def compile_ahead(self) -> None:
        """Compile (or load from numba's disk cache) both kernels ``advance`` calls, as it
        calls them, on copies of the state: a drive running in real time must not wait for
        the compiler at its first move (close to a second on a fresh install)."""
        state, params, teeth, extra_n = self.model.kernel_inputs()
        lk.loops_kernel(self._loop.copy(), state.copy(), params, teeth, extra_n, 1, True, True,
                        0.0, 1.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        kn.advance_kernel(state.copy(), params, teeth, 0.0, 1, True, extra_n)

    def advance(self, substeps: int, brake_engaged: bool) -> None:
        """Integrate the plant over ``substeps`` substeps with the present command."""
        mode = self.mode
        if mode is _OFF or mode is _TORQUE:
            state, params, teeth, extra_n = self.model.step_inputs()
            self._plant_kernel(state, params, teeth, self.torque_command_nm, substeps,
                               brake_engaged, extra_n)
            return
        offset_inc = self._offset_inc()
        state, params, teeth, extra_n = self.model.step_inputs()
        (self._integral_nm, self._torque_ff_nm, self.speed_reference_rad_s, self._elapsed_s,
         self.demand_inc, self.torque_command_nm, self.torque_limited) = self._loops_kernel(
            self._loop, state, params, teeth, extra_n, substeps, brake_engaged,
            mode is _POSITION, offset_inc, self.limit_nm, self._demand_start_inc,
            self._velocity_ff_inc_s, self._horizon_s, self._clamp_direction, self._clamp_nm,
            self._speed_target_rad_s, self._ramp_rad_s2, self._integral_nm, self._torque_ff_nm,
            self.speed_reference_rad_s, self._elapsed_s, self.demand_inc)

    def _bind_plant_kernel(self, *args: object) -> None:
        self._plant_kernel = kn.specialised(kn.advance_kernel, args)
        self._plant_kernel(*args)

    def _bind_loops_kernel(self, *args: object
                           ) -> tuple[float, float, float, float, float, float, bool]:
        self._loops_kernel = kn.specialised(lk.loops_kernel, args)
        result: tuple[float, float, float, float, float, float, bool] = self._loops_kernel(*args)
        return result
