"""One axis of the plant: motor, current loop, gear, elastic ball screw and moving mass.

DESIGN §5, integrated at a fixed substep by the numba kernels of
:mod:`drive_emulator.plant.kernel`, one kernel call per :meth:`AxisModel.advance`. An axis
that takes part in a payload handover (the broach between lift and ram, docs/plant.md)
reports its position before every advance and moves its own mass plus the payload's while it
holds it.
"""

from __future__ import annotations

import math

import numpy as np

from drive_emulator.plant import kernel as kn
from drive_emulator.plant.checks import PlantParameterError
from drive_emulator.plant.cutting import CuttingLoad
from drive_emulator.plant.kernel import FloatArray
from drive_emulator.plant.params import AxisParams

__all__ = ["MAX_SUBSTEP_S", "AxisModel", "pack_params"]

MAX_SUBSTEP_S = 1e-4  # E: 10 kHz floor of DESIGN §5 (4 kHz is the floor for a 118 Hz mode)
_MAX_OMEGA_DT = 0.5  # stiffest undamped mode · dt; velocity Verlet is stable below 2
_MAX_DAMPING_DT = 0.5  # explicit damping · dt / mass
_NO_TEETH: FloatArray = np.zeros(0, dtype=np.float64)
_DURATION_CACHE_SIZE = 64


def pack_params(
    params: AxisParams, substep_s: float, cutting: CuttingLoad | None = None
) -> FloatArray:
    """Returns the kernel parameter vector of an axis at a substep (layout: ``kernel.P_*``)."""
    motor = params.motor
    eta = params.efficiency_driving
    eta_b = params.efficiency_backdriven
    tau = motor.current_loop_tau_s
    half_step_s = 0.5 * substep_s
    lag_decay = math.exp(-half_step_s / tau)
    packed = np.zeros(kn.PARAM_SIZE, dtype=np.float64)
    packed[kn.P_DT] = substep_s
    packed[kn.P_J1] = params.motor_side_inertia_kgm2
    packed[kn.P_R] = params.screw_ratio_m_rad
    packed[kn.P_ETA_MEAN] = 0.5 * (1.0 / eta + eta_b)
    packed[kn.P_ETA_DELTA] = 0.5 * (1.0 / eta - eta_b)
    packed[kn.P_K] = params.stiffness_n_m
    packed[kn.P_C] = params.damping_n_s_m
    packed[kn.P_HALF_BACKLASH] = 0.5 * params.backlash_m
    packed[kn.P_MASS] = params.moving_mass_kg
    packed[kn.P_WEIGHT] = params.weight_n
    packed[kn.P_INV_K] = 1.0 / params.stiffness_n_m
    packed[kn.P_SHAFT_COMPLIANCE] = (
        1.0 / params.shaft_rigidity_n if params.shaft_rigidity_n > 0.0 else 0.0
    )
    packed[kn.P_FIXED_X] = params.fixed_bearing_m
    packed[kn.P_W_RATED] = motor.rated_speed_rad_s
    packed[kn.P_P_RATED] = motor.rated_power_w
    packed[kn.P_TC] = params.coulomb_torque_nm
    packed[kn.P_TS] = params.static_torque_nm
    packed[kn.P_WS] = params.stribeck_speed_rad_s
    packed[kn.P_B] = params.viscous_nm_s_rad
    packed[kn.P_GUIDE] = params.guide_friction_n
    packed[kn.P_X_MIN] = params.travel_min_m
    packed[kn.P_X_MAX] = params.travel_max_m
    packed[kn.P_K_END] = params.end_stop_stiffness_n_m
    packed[kn.P_C_END] = params.end_stop_damping_n_s_m
    packed[kn.P_T_PEAK] = motor.peak_torque_nm
    packed[kn.P_W_CORNER] = motor.corner_speed_rad_s
    packed[kn.P_T_AT_MAX] = motor.torque_at_max_speed_nm
    packed[kn.P_W_MAX] = motor.max_speed_rad_s
    packed[kn.P_LAG_DECAY] = lag_decay
    packed[kn.P_LAG_MEAN] = (tau / half_step_s) * (1.0 - lag_decay)
    packed[kn.P_BRAKE] = motor.brake_torque_nm
    packed[kn.P_T_RATED] = motor.rated_torque_nm
    packed[kn.P_I2T_DECAY] = math.exp(-substep_s / motor.thermal_time_constant_s)
    if params.payload is not None and params.payload.carried:
        mass = params.moving_mass_kg + params.payload.handover.mass_kg
        packed[kn.P_MASS] = mass
        packed[kn.P_WEIGHT] = mass * params.gravity_m_s2
    if cutting is None:
        packed[kn.P_CUT_PITCH] = 1.0
        packed[kn.P_CUT_RAMP] = 1.0
        packed[kn.P_CUT_ONSET] = 1.0
    else:
        packed[kn.P_CUT_X0] = cutting.broach.first_tooth_position_m
        packed[kn.P_CUT_PITCH] = cutting.broach.pitch_m
        packed[kn.P_CUT_LENGTH] = cutting.workpiece.length_m
        packed[kn.P_CUT_RAMP] = cutting.broach.engage_ramp_m
        packed[kn.P_CUT_ONSET] = cutting.broach.onset_speed_m_s
    return packed


def _check_substep(params: AxisParams, substep_s: float) -> None:
    """Rejects substeps above 1e-4 s or too coarse for the axis's stiffest mode."""
    if (
        isinstance(substep_s, bool)
        or not isinstance(substep_s, int | float)
        or not (math.isfinite(substep_s) and 0.0 < substep_s <= MAX_SUBSTEP_S)
    ):
        raise PlantParameterError(
            "substep_s", f"substep_s must be in (0, {MAX_SUBSTEP_S:g}] s, got {substep_s!r}"
        )
    mass = params.moving_mass_kg
    omega_max = math.sqrt((params.stiffness_n_m + params.end_stop_stiffness_n_m) / mass)
    damping = (params.damping_n_s_m + params.end_stop_damping_n_s_m) / mass
    if omega_max * substep_s > _MAX_OMEGA_DT or damping * substep_s > _MAX_DAMPING_DT:
        raise PlantParameterError(
            "substep_s",
            f"substep_s {substep_s:g} s is too coarse for axis {params.name!r}: stiffest mode "
            f"{omega_max:.0f} rad/s needs substep_s <= {_MAX_OMEGA_DT / omega_max:.3g} s",
        )


def _finite(name: str, value: float) -> float:
    """Returns ``value`` as float or raises naming ``name`` when it is not finite."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if isinstance(value, bool | str) or not math.isfinite(number):
        raise PlantParameterError(name, f"{name} must be finite, got {value!r}")
    return number


class AxisModel:
    """Reduced-order model of one axis (DESIGN §5); x is the load position, up positive.

    Args:
        params: Axis parameters.
        cutting: Cutting load acting on this axis's load, or None.
        substep_s: Integration substep, at most 1e-4 s.
        position_m: Initial load position; see :meth:`reset`.
    """

    def __init__(
        self,
        params: AxisParams,
        cutting: CuttingLoad | None = None,
        substep_s: float = 1e-4,
        position_m: float = 0.0,
    ) -> None:
        if not isinstance(params, AxisParams):
            raise PlantParameterError("params", f"params must be an AxisParams, got {params!r}")
        _check_substep(params, substep_s)
        self._params = params
        self._substep_s = float(substep_s)
        self._cutting: CuttingLoad | None = None
        self._teeth = _NO_TEETH
        self._packed = pack_params(params, self._substep_s)
        self._state = np.zeros(kn.STATE_SIZE, dtype=np.float64)
        self._substeps: dict[float, int] = {}
        self._payload = params.payload
        self._carrying = False if self._payload is None else self._payload.carried
        self.cutting = cutting
        self.reset(position_m)

    # -- configuration -------------------------------------------------------------------

    @property
    def params(self) -> AxisParams:
        """Axis parameters."""
        return self._params

    @property
    def substep_s(self) -> float:
        """Integration substep, s."""
        return self._substep_s

    @property
    def cutting(self) -> CuttingLoad | None:
        """Cutting load on this axis (assign a new one for the next part), or None."""
        return self._cutting

    @cutting.setter
    def cutting(self, load: CuttingLoad | None) -> None:
        if load is not None and not isinstance(load, CuttingLoad):
            raise PlantParameterError("cutting", f"cutting must be a CuttingLoad, got {load!r}")
        self._cutting = load
        self._teeth = _NO_TEETH if load is None else load.tooth_forces_n
        self._packed = pack_params(self._params, self._substep_s, load)
        self._carry(self._carrying)
        kn.refresh_outputs(self._state, self._packed, self._teeth, self._extra_force_n())

    # -- state ---------------------------------------------------------------------------

    def reset(self, position_m: float) -> None:
        """Puts the axis at rest at ``position_m`` with the screw carrying gravity.

        The spring is pre-deflected by m·g/K (plus half the backlash), the motor torque and
        I²t states are zero: the state of an axis held by its brake with the drive off.
        """
        params = self._params
        x = _finite("position_m", position_m)
        if not params.travel_min_m <= x <= params.travel_max_m:
            raise PlantParameterError(
                "position_m",
                f"position_m must be within the end stops [{params.travel_min_m:g}, "
                f"{params.travel_max_m:g}] m of axis {params.name!r}, got {position_m!r}",
            )
        weight_n = float(self._packed[kn.P_WEIGHT])
        stretch = weight_n / params.stiffness_at_n_m(x)
        if weight_n > 0.0:
            stretch += 0.5 * params.backlash_m
        self.set_state(
            motor_angle_rad=(x + stretch) / params.screw_ratio_m_rad,
            motor_speed_rad_s=0.0,
            position_m=x,
            velocity_m_s=0.0,
        )

    def set_state(
        self,
        *,
        motor_angle_rad: float,
        motor_speed_rad_s: float,
        position_m: float,
        velocity_m_s: float,
        motor_torque_nm: float = 0.0,
        i2t_load: float = 0.0,
    ) -> None:
        """Sets the integrated states directly (outputs are recomputed)."""
        state = self._state
        state[kn.S_THETA] = _finite("motor_angle_rad", motor_angle_rad)
        state[kn.S_OMEGA] = _finite("motor_speed_rad_s", motor_speed_rad_s)
        state[kn.S_X] = _finite("position_m", position_m)
        state[kn.S_V] = _finite("velocity_m_s", velocity_m_s)
        state[kn.S_TM] = _finite("motor_torque_nm", motor_torque_nm)
        i2t = _finite("i2t_load", i2t_load)
        if i2t < 0.0:
            raise PlantParameterError("i2t_load", f"i2t_load must be >= 0, got {i2t_load!r}")
        state[kn.S_I2T] = i2t
        kn.refresh_outputs(state, self._packed, self._teeth, self._extra_force_n())
        state[kn.S_FC_PEAK] = state[kn.S_FC]

    # -- payload handover ----------------------------------------------------------------

    @property
    def moving_mass_kg(self) -> float:
        """Mass moving with the load now: the axis's own and a payload it holds."""
        return float(self._packed[kn.P_MASS])

    @property
    def carries_payload(self) -> bool:
        """The axis holds its handover's payload now (False without a handover)."""
        return self._carrying

    def update_payload(self) -> None:
        """Reports the load position to the payload handover and takes the payload on or
        off as it says (nothing without a handover); the advances call it first."""
        payload = self._payload
        if payload is None:
            return
        carrying = payload.report(float(self._state[kn.S_X]))
        if carrying is not self._carrying:
            self._carry(carrying)

    def _carry(self, carrying: bool) -> None:
        """Sets the moving mass and weight of the kernel to the axis with or without its
        payload."""
        self._carrying = carrying
        payload = self._payload
        if payload is None:
            return
        params = self._params
        mass = params.moving_mass_kg + (payload.handover.mass_kg if carrying else 0.0)
        self._packed[kn.P_MASS] = mass
        self._packed[kn.P_WEIGHT] = mass * params.gravity_m_s2

    @property
    def state(self) -> FloatArray:
        """Copy of the state vector (layout: ``kernel.S_*``)."""
        return self._state.copy()

    def live_state(self) -> FloatArray:
        """The state vector itself (layout: ``kernel.S_*``), for readers that sample it
        without a call per value; the same array for the model's life, written in place.
        Read it only: :meth:`set_state` is the one way to set it."""
        return self._state

    # -- integration ---------------------------------------------------------------------

    def advance(
        self, torque_command_nm: float, duration_s: float, brake_engaged: bool = False
    ) -> None:
        """Integrates ``duration_s`` (a whole number of substeps) at a constant command.

        Args:
            torque_command_nm: Motor torque command, clamped to the torque–speed envelope.
            duration_s: Time to advance, a positive multiple of ``substep_s``.
            brake_engaged: Whether the holding brake acts on the motor shaft.
        """
        substeps = self._substeps.get(duration_s)
        if substeps is None:
            substeps = self._count_substeps(duration_s)
        torque = float(torque_command_nm)
        if not math.isfinite(torque):
            raise PlantParameterError(
                "torque_command_nm", f"torque_command_nm must be finite, got {torque_command_nm!r}"
            )
        if self._payload is not None:
            self.update_payload()
        cutting = self._cutting
        extra = 0.0 if cutting is None else cutting.extra_force_n
        kn.advance_kernel(
            self._state, self._packed, self._teeth, torque, substeps, bool(brake_engaged), extra
        )

    def advance_substeps(
        self, torque_command_nm: float, substeps: int, brake_engaged: bool = False
    ) -> None:
        """Integrates ``substeps`` whole substeps at a constant command (the drive's fast path).

        Same as :meth:`advance` over ``substeps * substep_s``, without its argument checks:
        the caller passes a finite torque and a positive substep count.
        """
        if self._payload is not None:
            self.update_payload()
        cutting = self._cutting
        extra = 0.0 if cutting is None else cutting.extra_force_n
        kn.advance_kernel(
            self._state, self._packed, self._teeth, torque_command_nm, substeps,
            brake_engaged, extra,
        )

    def step_inputs(self) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """:meth:`update_payload`, then :meth:`kernel_inputs`, in one call: what a kernel
        call that advances the plant needs (the drive's loops, every advance)."""
        if self._payload is not None:
            self.update_payload()
        cutting = self._cutting
        return (self._state, self._packed, self._teeth,
                0.0 if cutting is None else cutting.extra_force_n)

    def kernel_inputs(self) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """State vector, parameter vector, tooth forces and extra force, for kernels that
        call ``kernel.advance_kernel`` themselves (the drive's loops). The state is live."""
        return self._state, self._packed, self._teeth, self._extra_force_n()

    def set_i2t_load(self, i2t_load: float) -> None:
        """Sets the I²t state (a motor that is already hot, or has cooled down)."""
        i2t = _finite("i2t_load", i2t_load)
        if i2t < 0.0:
            raise PlantParameterError("i2t_load", f"i2t_load must be >= 0, got {i2t_load!r}")
        self._state[kn.S_I2T] = i2t

    def _count_substeps(self, duration_s: float) -> int:
        """Returns ``duration_s / substep_s`` or raises if it is not a whole number."""
        duration = _finite("duration_s", duration_s)
        ratio = duration / self._substep_s
        substeps = round(ratio)
        if substeps < 1 or abs(ratio - substeps) > 1e-9 * max(1.0, ratio):
            raise PlantParameterError(
                "duration_s",
                f"duration_s must be a positive whole number of substeps of "
                f"{self._substep_s:g} s, got {duration_s!r}",
            )
        if len(self._substeps) >= _DURATION_CACHE_SIZE:
            self._substeps.clear()
        self._substeps[duration_s] = substeps
        return substeps

    def _extra_force_n(self) -> float:
        """Returns the extra cutting-direction resistance of the cutting load."""
        return 0.0 if self._cutting is None else self._cutting.extra_force_n

    # -- outputs -------------------------------------------------------------------------

    def cycle_samples(self) -> tuple[float, float, float, float]:
        """What a drive's control cycle samples, in one read: motor angle (rad), motor speed
        (rad/s), load position (m) and the I²t load (the four properties' values)."""
        state: list[float] = self._state.tolist()  # one call, not a numpy scalar a value
        return state[kn.S_THETA], state[kn.S_OMEGA], state[kn.S_X], state[kn.S_I2T]

    def trace_samples(self) -> tuple[float, float, float, float, float]:
        """What a bench trace keeps of the plant each cycle, in one read: load position (m)
        and velocity (m/s), motor torque (N·m), the last advance's peak cutting force (N) and
        motor speed (rad/s) (the five properties' values)."""
        state: list[float] = self._state.tolist()
        return (state[kn.S_X], state[kn.S_V], state[kn.S_TM], state[kn.S_FC_PEAK],
                state[kn.S_OMEGA])

    @property
    def motor_angle_rad(self) -> float:
        """Motor shaft angle, rad."""
        return float(self._state[kn.S_THETA])

    @property
    def motor_speed_rad_s(self) -> float:
        """Motor shaft speed, rad/s."""
        return float(self._state[kn.S_OMEGA])

    @property
    def motor_torque_nm(self) -> float:
        """Motor air-gap torque (after the current-loop lag), N·m."""
        return float(self._state[kn.S_TM])

    @property
    def position_m(self) -> float:
        """Load (ram) position, m, up positive."""
        return float(self._state[kn.S_X])

    @property
    def velocity_m_s(self) -> float:
        """Load (ram) velocity, m/s."""
        return float(self._state[kn.S_V])

    @property
    def screw_force_n(self) -> float:
        """Screw force on the load at the end of the last advance, N (up positive)."""
        return float(self._state[kn.S_FS])

    @property
    def cutting_force_n(self) -> float:
        """Cutting force (extra force included) at the end of the last advance, N."""
        return float(self._state[kn.S_FC])

    @property
    def peak_cutting_force_n(self) -> float:
        """Largest cutting force during the last advance, N."""
        return float(self._state[kn.S_FC_PEAK])

    @property
    def i2t_load(self) -> float:
        """Filtered (T / T_rated)²; 1.0 is the steady state at rated torque."""
        return float(self._state[kn.S_I2T])

    @property
    def mechanical_power_w(self) -> float:
        """Motor shaft power Tm·θ', W (positive when motoring)."""
        return float(self._state[kn.S_POWER])
