"""Numba kernel of the drive's speed and position loops around the plant kernel.

One call runs the loops of :mod:`drive_emulator.loops` over a whole span of substeps, the PI
update every ``SPEED_LOOP_SUBSTEPS`` substeps and one plant kernel call in between, exactly
as the Python loop does; the loops' constants travel in one float64 vector (``L_*`` layout),
the command and the state as arguments and the returned tuple.

numba's disk cache of :func:`loops_kernel` is keyed on this file alone, yet it compiles the
plant kernel in: a change to :mod:`drive_emulator.plant.kernel` must come with a new
``PLANT_KERNEL_REVISION`` here, or a drive's loops keep running the cached old plant.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from drive_emulator.plant import kernel as kn
from drive_emulator.plant.kernel import FloatArray, jit

SPEED_LOOP_SUBSTEPS: Final = 2
PLANT_KERNEL_REVISION: Final = 2  # 2: stiffness K(x) of the nut position, I²t on the S1 torque

# Loop vector: the loops' constants, then the one state only the kernel keeps.
L_KP: Final = 0  # speed-loop gain, N·m·s/rad
L_KI: Final = 1  # speed-loop integral gain, N·m/rad
L_KPOS: Final = 2  # position-loop gain, 1/s
L_RAD_PER_INC: Final = 3
L_INC_PER_RAD: Final = 4
L_SUBSTEP_S: Final = 5
L_INERTIA: Final = 6  # for the ramp's torque feed-forward, kg·m²
L_TORQUE: Final = 7  # state: last torque command, N·m
LOOP_SIZE: Final = 8


def new_loop_vector() -> FloatArray:
    """A zeroed loop vector."""
    return np.zeros(LOOP_SIZE, dtype=np.float64)


@jit
def loops_kernel(loop: FloatArray, state: FloatArray, params: FloatArray,
                 tooth_forces_n: FloatArray, extra_force_n: float, substeps: int,
                 brake_engaged: bool, position_mode: bool, offset: float, limit: float,
                 demand_start: float, velocity_ff_inc_s: float, horizon: float, clamp: int,
                 clamp_nm: float, speed_target: float, ramp: float, integral: float,
                 torque_ff: float, reference: float, elapsed: float, demand: float
                 ) -> tuple[float, float, float, float, float, float, bool]:
    """Run the speed loop (``position_mode`` False) or the position loop and the plant over
    ``substeps`` substeps in place, from the loops' state (``integral``, ``torque_ff``,
    ``reference``, ``elapsed``, ``demand``) and this cycle's command (``offset`` the encoder's
    offset, ``limit`` the torque limit, N·m; ``demand_start``, ``velocity_ff_inc_s`` and
    ``horizon`` the position setpoint, increments, increments/s and s; ``clamp`` +1/-1 and
    ``clamp_nm`` a CST command at a limit, 0 none; ``speed_target`` and ``ramp`` the speed
    loop's target and reference ramp, rad/s and rad/s², <= 0: a step). Returns the loops'
    state after it: integral, torque feed-forward, speed reference, time since the setpoint,
    position demand, the last torque command, and whether the torque limit clipped."""
    kp = loop[L_KP]
    ki = loop[L_KI]
    kpos = loop[L_KPOS]
    rad_per_inc = loop[L_RAD_PER_INC]
    inc_per_rad = loop[L_INC_PER_RAD]
    substep_s = loop[L_SUBSTEP_S]
    torque = loop[L_TORQUE]
    limited = False
    done = 0
    while done < substeps:
        n = substeps - done
        if n > SPEED_LOOP_SUBSTEPS:
            n = SPEED_LOOP_SUBSTEPS
        dt_s = n * substep_s
        if position_mode:
            at = elapsed
            elapsed = at + dt_s
            velocity_ff = velocity_ff_inc_s
            if at >= horizon:
                at = horizon
                velocity_ff = 0.0
                torque_ff = 0.0
            demand = demand_start + velocity_ff_inc_s * at
            measured = state[kn.S_THETA] * inc_per_rad + offset
            reference = (kpos * (demand - measured) + velocity_ff) * rad_per_inc
        elif ramp <= 0.0:
            reference = speed_target
            torque_ff = 0.0
        else:
            step = ramp * dt_s
            delta = speed_target - reference
            if abs(delta) <= step:
                reference = speed_target
                torque_ff = 0.0
            elif delta > 0.0:
                reference += step
                torque_ff = loop[L_INERTIA] * ramp
            else:
                reference -= step
                torque_ff = -loop[L_INERTIA] * ramp
        error = reference - state[kn.S_OMEGA]
        step_nm = ki * error * dt_s
        integral += step_nm
        torque = kp * error + integral + torque_ff
        if torque > limit or torque < -limit:
            limited = True
            integral -= step_nm
            torque = limit if torque > 0.0 else -limit
        if clamp != 0 and (torque - clamp_nm) * clamp > 0.0:
            integral -= step_nm
            torque = clamp_nm
        kn.advance_kernel(state, params, tooth_forces_n, torque, n, brake_engaged,
                          extra_force_n)
        done += n
    loop[L_TORQUE] = torque
    return integral, torque_ff, reference, elapsed, demand, torque, limited
