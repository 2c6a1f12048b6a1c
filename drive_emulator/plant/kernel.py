"""Numba kernels of the reduced-order plant (DESIGN §5).

The kernels work on float64 arrays laid out by the index constants below. They are compiled
with ``numba.njit(cache=True)`` and no fastmath, so results are bit-reproducible; with
``NUMBA_DISABLE_JIT=1`` they run as ordinary Python for debugging.

Integration over one substep ``dt``, as two half steps of kick–drift–kick (velocity Verlet,
second order in the positions):

* screw stiffness ``K(x)`` follows the nut: ``1/K = 1/K_chain + |x_fixed − x|/(E·A)``,
  evaluated at the positions of each kick (docs/plant.md);
* I²t is filtered ``(Tm / T_S1(θ'))²``, the S1 envelope flat at the rated torque up to the
  rated speed and at the rated power above;
* current loop, every half step: the command is clamped to the torque–speed envelope at the
  present speed and the first-order lag is integrated exactly (``exp(−h/τ)``); the kick uses
  the lag's exact mean torque over the half step;
* kicks update the velocities from the forces at the present positions, the drift between
  the two kicks moves the positions by ``dt`` at the mid-step velocities;
* every dry-friction term is resolved implicitly in the kicks, set-valued at zero speed:
  motor Coulomb and Stribeck friction, the screw's load-dependent loss and the holding brake
  on the motor shaft, the guide friction on the load. A shaft sticks while the torque needed
  to hold it is within the static capacity, so it neither creeps nor chatters. The
  efficiency switch on the sign of ``Fs·θ'`` is exactly a mean transmission
  ``(1/η + η_b)/2`` plus a Coulomb loss ``r·|Fs|·(1/η − η_b)/2``;
* the cutting force ``F(x)·clip(v/v_on, 0, 1)`` only resists upward motion; its velocity
  regularisation is solved implicitly too, so a ram stopped in the cut is stable (a jammed
  ram creeps at less than ``v_on``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
_F = TypeVar("_F", bound=Callable[..., Any])


def jit(func: _F) -> _F:
    """Compiles ``func`` in nopython mode, cached on disk, without fastmath."""
    return cast(_F, numba.njit(cache=True)(func))


def specialised(kernel: Callable[..., Any], args: tuple[object, ...]) -> Callable[..., Any]:
    """The machine code of the :func:`jit` ``kernel`` for arguments of the types of ``args``
    (compiled, or loaded from numba's disk cache, if it is not yet), to call directly.

    It is the code the kernel's dispatcher calls for such arguments, without the dispatcher's
    type resolution of every argument at every call: a call of the drive's loops (22
    arguments) costs half as much. Arguments of other types are converted as numba converts
    them into that code, so the caller passes the same types every call (the drive's loops
    do: their own vectors, floats, ints and bools). With numba's JIT disabled, ``kernel``
    itself.
    """
    dispatcher, typeof = cast(Any, kernel), cast(Callable[[object], Any], numba.typeof)
    if not hasattr(dispatcher, "get_overload"):  # NUMBA_DISABLE_JIT: the Python function
        return kernel
    signature = tuple(typeof(arg) for arg in args)
    dispatcher.compile(signature)
    return cast(Callable[..., Any], dispatcher.get_overload(signature))


# State vector: integrated states, then outputs written at the end of every advance.
S_THETA: Final = 0  # motor angle, rad
S_OMEGA: Final = 1  # motor speed, rad/s
S_X: Final = 2  # load (ram) position, m, up positive
S_V: Final = 3  # load velocity, m/s
S_TM: Final = 4  # motor air-gap torque (current-loop lag state), N·m
S_I2T: Final = 5  # filtered (T / T_rated)²
S_FS: Final = 6  # screw force on the load, N (output)
S_FC: Final = 7  # cutting force at the final state, N (output)
S_FC_PEAK: Final = 8  # peak cutting force over the last advance, N (output)
S_POWER: Final = 9  # motor mechanical power Tm·θ', W (output)
STATE_SIZE: Final = 10

# Parameter vector, packed by ``axis.pack_params``.
P_DT: Final = 0  # substep, s
P_J1: Final = 1  # motor-side inertia, kg·m²
P_R: Final = 2  # screw ratio, m/rad
P_ETA_MEAN: Final = 3  # (1/η + η_b) / 2
P_ETA_DELTA: Final = 4  # (1/η − η_b) / 2
P_K: Final = 5  # screw stiffness, N/m
P_C: Final = 6  # screw damping, N·s/m
P_HALF_BACKLASH: Final = 7  # half the dead-zone, m
P_MASS: Final = 8  # moving mass, kg
P_WEIGHT: Final = 9  # m·g, N
P_TC: Final = 10  # Coulomb torque, N·m
P_TS: Final = 11  # static torque, N·m
P_WS: Final = 12  # Stribeck speed, rad/s
P_B: Final = 13  # viscous torque, N·m·s/rad
P_GUIDE: Final = 14  # guide Coulomb force, N
P_X_MIN: Final = 15  # lower end stop, m
P_X_MAX: Final = 16  # upper end stop, m
P_K_END: Final = 17  # end-stop stiffness, N/m
P_C_END: Final = 18  # end-stop damping, N·s/m
P_T_PEAK: Final = 19  # envelope peak torque, N·m
P_W_CORNER: Final = 20  # envelope corner speed, rad/s
P_T_AT_MAX: Final = 21  # envelope torque at max speed, N·m
P_W_MAX: Final = 22  # max speed, rad/s
P_LAG_DECAY: Final = 23  # exp(−(dt/2)/τi), over a half step
P_LAG_MEAN: Final = 24  # (2τi/dt)·(1 − exp(−(dt/2)/τi)): start-torque weight of the half-step mean
P_BRAKE: Final = 25  # brake capacity, N·m
P_T_RATED: Final = 26  # rated torque, N·m
P_I2T_DECAY: Final = 27  # exp(−dt/τ_thermal)
P_CUT_X0: Final = 28  # first-tooth engagement position, m
P_CUT_PITCH: Final = 29  # tooth pitch, m
P_CUT_LENGTH: Final = 30  # length of cut, m
P_CUT_RAMP: Final = 31  # engagement ramp, m
P_CUT_ONSET: Final = 32  # onset speed, m/s
P_INV_K: Final = 33  # compliance of the axial chain without the shaft, 1/P_K, m/N
P_SHAFT_COMPLIANCE: Final = 34  # shaft compliance per metre of free length, 1/(E·A), 1/N (0: none)
P_FIXED_X: Final = 35  # load position of the screw's fixed bearing, m
P_W_RATED: Final = 36  # S1 envelope: rated speed, rad/s (inf: the rated torque at every speed)
P_P_RATED: Final = 37  # S1 envelope: rated power above the rated speed, W
PARAM_SIZE: Final = 38


@jit
def engaged_force_n(
    position_m: float,
    tooth_forces_n: FloatArray,
    x0_m: float,
    pitch_m: float,
    length_m: float,
    ramp_m: float,
) -> float:
    """Returns the cutting force of the teeth engaged at ``position_m`` in upward motion.

    Tooth ``k`` is engaged while ``0 <= x − x0 − k·pitch < length``; it ramps in linearly
    over the first ``ramp_m`` of its engagement and out over the last ``ramp_m`` (break-out),
    so the force is continuous in x and the integration converges at second order.
    """
    count = tooth_forces_n.shape[0]
    travel = position_m - x0_m
    if not 0.0 <= travel < (count - 1) * pitch_m + length_m:  # outside the part, or NaN
        return 0.0
    k_high = int(travel / pitch_m)
    if k_high > count - 1:
        k_high = count - 1
    k_low = math.floor((travel - length_m) / pitch_m)
    if k_low < 0:
        k_low = 0
    total = 0.0
    for k in range(k_low, k_high + 1):
        depth = travel - k * pitch_m
        if 0.0 <= depth < length_m:
            remaining = length_m - depth
            if depth < ramp_m:
                total += tooth_forces_n[k] * (depth / ramp_m)
            elif remaining < ramp_m:
                total += tooth_forces_n[k] * (remaining / ramp_m)
            else:
                total += tooth_forces_n[k]
    return total


@jit
def onset_factor(velocity_m_s: float, onset_speed_m_s: float) -> float:
    """Returns the cutting-direction gate ``clip(v / v_on, 0, 1)``."""
    if velocity_m_s <= 0.0:
        return 0.0
    if velocity_m_s >= onset_speed_m_s:
        return 1.0
    return velocity_m_s / onset_speed_m_s


@jit
def cutting_force_n(
    position_m: float,
    velocity_m_s: float,
    tooth_forces_n: FloatArray,
    x0_m: float,
    pitch_m: float,
    length_m: float,
    ramp_m: float,
    onset_speed_m_s: float = 1e-3,
) -> float:
    """Returns the cutting force on the ram at ``position_m`` moving at ``velocity_m_s``.

    The force resists upward motion only; it rises from zero at standstill to full at
    ``onset_speed_m_s`` and is zero moving down or outside the part.
    """
    if velocity_m_s <= 0.0:
        return 0.0
    gate = onset_factor(velocity_m_s, onset_speed_m_s)
    return gate * engaged_force_n(position_m, tooth_forces_n, x0_m, pitch_m, length_m, ramp_m)


@jit
def torque_limit_nm(
    speed_rad_s: float, peak_nm: float, corner_rad_s: float, at_max_nm: float, max_rad_s: float
) -> float:
    """Returns the torque–speed envelope magnitude at ``speed_rad_s``."""
    speed = abs(speed_rad_s)
    if speed <= corner_rad_s:
        return peak_nm
    if speed > max_rad_s:
        return 0.0
    return peak_nm + (at_max_nm - peak_nm) * (speed - corner_rad_s) / (max_rad_s - corner_rad_s)


@jit
def stiffness_n_m(
    x_m: float, k_n_m: float, inv_k_m_n: float, shaft_compliance: float, fixed_x_m: float
) -> float:
    """Returns the axial stiffness with the nut at ``x_m`` (``k_n_m`` without a shaft term)."""
    if shaft_compliance <= 0.0:
        return k_n_m
    return 1.0 / (inv_k_m_n + abs(fixed_x_m - x_m) * shaft_compliance)


@jit
def continuous_torque_nm(
    speed_rad_s: float, rated_nm: float, rated_rad_s: float, rated_w: float
) -> float:
    """Returns the S1 (continuous) torque at ``speed_rad_s``: the I²t reference."""
    speed = abs(speed_rad_s)
    if speed <= rated_rad_s:
        return rated_nm
    return rated_w / speed


@jit
def screw_force_n(
    theta_rad: float,
    omega_rad_s: float,
    x_m: float,
    v_m_s: float,
    r_m_rad: float,
    k_n_m: float,
    c_n_s_m: float,
    half_backlash_m: float,
) -> float:
    """Returns the screw force on the load, ``K·(rθ − x) + C·(rθ' − x')`` with dead-zone."""
    stretch = r_m_rad * theta_rad - x_m
    rate = r_m_rad * omega_rad_s - v_m_s
    if half_backlash_m <= 0.0:
        return k_n_m * stretch + c_n_s_m * rate
    if stretch > half_backlash_m:
        return max(0.0, k_n_m * (stretch - half_backlash_m) + c_n_s_m * rate)
    if stretch < -half_backlash_m:
        return min(0.0, k_n_m * (stretch + half_backlash_m) + c_n_s_m * rate)
    return 0.0


@jit
def end_stop_force_n(
    x_m: float, v_m_s: float, x_min_m: float, x_max_m: float, k_n_m: float, c_n_s_m: float
) -> float:
    """Returns the contact force of the hard end stops (pushes only, never pulls)."""
    if x_m < x_min_m:
        return max(0.0, k_n_m * (x_min_m - x_m) - c_n_s_m * v_m_s)
    if x_m > x_max_m:
        return min(0.0, -k_n_m * (x_m - x_max_m) - c_n_s_m * v_m_s)
    return 0.0


@jit
def refresh_outputs(
    state: FloatArray, params: FloatArray, tooth_forces_n: FloatArray, extra_force_n: float
) -> None:
    """Writes screw force, cutting force and power of the current state into ``state``."""
    theta = state[S_THETA]
    omega = state[S_OMEGA]
    x = state[S_X]
    v = state[S_V]
    k = stiffness_n_m(
        x, params[P_K], params[P_INV_K], params[P_SHAFT_COMPLIANCE], params[P_FIXED_X]
    )
    state[S_FS] = screw_force_n(
        theta, omega, x, v, params[P_R], k, params[P_C], params[P_HALF_BACKLASH]
    )
    full = extra_force_n + engaged_force_n(
        x,
        tooth_forces_n,
        params[P_CUT_X0],
        params[P_CUT_PITCH],
        params[P_CUT_LENGTH],
        params[P_CUT_RAMP],
    )
    state[S_FC] = full * onset_factor(v, params[P_CUT_ONSET])
    state[S_POWER] = state[S_TM] * omega


@jit
def motor_kick(
    omega: float,
    tm_mean: float,
    fs: float,
    j_h: float,
    viscous: float,
    r: float,
    eta_mean: float,
    eta_delta: float,
    t_c: float,
    t_s_excess: float,
    w_s: float,
    t_brake: float,
) -> float:
    """Returns the motor speed after a kick of length ``J/j_h`` (set-valued dry friction).

    Solves ``(J/h + B)·θ'₊ + capacity·sgn(θ'₊) ∋ J/h·θ' + Tm − r·Fs·η_mean``, where the
    capacity holds motor Coulomb/Stribeck friction, the screw loss and the brake.
    """
    ratio = omega / w_s
    ratio *= ratio
    capacity = t_c + r * abs(fs) * eta_delta + t_brake
    if ratio < 40.0:
        capacity += t_s_excess * math.exp(-ratio)
    drive = j_h * omega + tm_mean - r * fs * eta_mean
    if drive > capacity:
        return (drive - capacity) / (j_h + viscous)
    if drive < -capacity:
        return (drive + capacity) / (j_h + viscous)
    return 0.0


@jit
def load_kick(
    push: float, m_h: float, guide: float, cut_full: float, onset: float
) -> tuple[float, float]:
    """Returns load velocity and cutting force after a kick of length ``m/m_h``.

    Solves ``m/h·x'₊ + Fg·sgn(x'₊) + Fcut·clip(x'₊/v_on, 0, 1) = push`` where ``push`` is
    ``m/h·x' + Fs − m·g + Fend``; the left side is monotone, so the solution is unique.
    """
    if push > guide:
        v_next = (push - guide) / (m_h + cut_full / onset)
        if v_next >= onset:
            return (push - guide - cut_full) / m_h, cut_full
        return v_next, cut_full * (v_next / onset)
    if push < -guide:
        return (push + guide) / m_h, 0.0
    return 0.0, 0.0


@jit
def advance_kernel(
    state: FloatArray,
    params: FloatArray,
    tooth_forces_n: FloatArray,
    torque_command_nm: float,
    substeps: int,
    brake_engaged: bool,
    extra_force_n: float,
) -> None:
    """Integrates ``substeps`` substeps of the axis in place (see the module docstring)."""
    dt = params[P_DT]
    half = 0.5 * dt
    j_h = params[P_J1] / half
    viscous = params[P_B]
    m_h = params[P_MASS] / half
    r = params[P_R]
    eta_mean = params[P_ETA_MEAN]
    eta_delta = params[P_ETA_DELTA]
    k_chain = params[P_K]
    inv_k = params[P_INV_K]
    shaft_compliance = params[P_SHAFT_COMPLIANCE]
    fixed_x = params[P_FIXED_X]
    c = params[P_C]
    half_backlash = params[P_HALF_BACKLASH]
    weight = params[P_WEIGHT]
    t_c = params[P_TC]
    t_s_excess = params[P_TS] - t_c
    w_s = params[P_WS]
    guide = params[P_GUIDE]
    x_min = params[P_X_MIN]
    x_max = params[P_X_MAX]
    k_end = params[P_K_END]
    c_end = params[P_C_END]
    t_peak = params[P_T_PEAK]
    w_corner = params[P_W_CORNER]
    t_at_max = params[P_T_AT_MAX]
    w_max = params[P_W_MAX]
    lag_decay = params[P_LAG_DECAY]
    lag_mean = params[P_LAG_MEAN]
    t_brake = params[P_BRAKE] if brake_engaged else 0.0
    t_rated = params[P_T_RATED]
    w_rated = params[P_W_RATED]
    p_rated = params[P_P_RATED]
    i2t_decay = params[P_I2T_DECAY]
    cut_x0 = params[P_CUT_X0]
    cut_pitch = params[P_CUT_PITCH]
    cut_length = params[P_CUT_LENGTH]
    cut_ramp = params[P_CUT_RAMP]
    onset = params[P_CUT_ONSET]

    theta = state[S_THETA]
    omega = state[S_OMEGA]
    x = state[S_X]
    v = state[S_V]
    tm = state[S_TM]
    i2t = state[S_I2T]
    k = stiffness_n_m(x, k_chain, inv_k, shaft_compliance, fixed_x)
    peak = 0.0
    for half_step in range(2 * substeps):
        # Half step: the current loop first (exact lag, mean torque over the half step) ...
        limit = torque_limit_nm(omega, t_peak, w_corner, t_at_max, w_max)
        command = torque_command_nm
        if command > limit:
            command = limit
        elif command < -limit:
            command = -limit
        tm_mean = command + (tm - command) * lag_mean
        tm = command + (tm - command) * lag_decay
        # ... then a kick from the forces at the current positions. The first kick of each
        # substep is followed by the drift: kick–drift–kick (velocity Verlet).
        fs = screw_force_n(theta, omega, x, v, r, k, c, half_backlash)
        omega_next = motor_kick(
            omega, tm_mean, fs, j_h, viscous, r, eta_mean, eta_delta, t_c, t_s_excess, w_s, t_brake
        )
        push = m_h * v + fs - weight + end_stop_force_n(x, v, x_min, x_max, k_end, c_end)
        cut_full = extra_force_n + engaged_force_n(
            x, tooth_forces_n, cut_x0, cut_pitch, cut_length, cut_ramp
        )
        v, cut = load_kick(push, m_h, guide, cut_full, onset)
        omega = omega_next
        if cut > peak:
            peak = cut
        if half_step % 2 == 0:
            theta += dt * omega
            x += dt * v
            if shaft_compliance > 0.0:
                k = 1.0 / (inv_k + abs(fixed_x - x) * shaft_compliance)
        else:
            speed = abs(omega)
            load = tm / t_rated if speed <= w_rated else tm * speed / p_rated
            load *= load
            i2t = load + (i2t - load) * i2t_decay

    state[S_THETA] = theta
    state[S_OMEGA] = omega
    state[S_X] = x
    state[S_V] = v
    state[S_TM] = tm
    state[S_I2T] = i2t
    refresh_outputs(state, params, tooth_forces_n, extra_force_n)
    state[S_FC_PEAK] = max(peak, state[S_FC])
