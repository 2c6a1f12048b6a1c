"""Numba kernel of the drive's speed and position loops around the plant kernel.

One call runs the loops of :mod:`drive_emulator.loops` over a whole span of substeps, the PI
update every ``SPEED_LOOP_SUBSTEPS`` substeps and one plant kernel call in between, exactly
as the Python loop does; the loop state travels in one float64 vector (``L_*`` layout).

numba's disk cache of :func:`loops_kernel` is keyed on this file alone, yet it compiles the
plant kernel in: a change to :mod:`drive_emulator.plant.kernel` must come with a new
``PLANT_KERNEL_REVISION`` here, or a drive's loops keep running the cached old plant.
"""

from __future__ import annotations

import numpy as np

from drive_emulator.plant import kernel as kn
from drive_emulator.plant.kernel import FloatArray, jit

SPEED_LOOP_SUBSTEPS = 2
PLANT_KERNEL_REVISION = 2  # 2: stiffness K(x) of the nut position, I²t on the S1 torque

# Loop vector: parameters, then states the kernel updates.
L_POSITION_MODE = 0  # 1.0: position loop, 0.0: speed loop
L_KP = 1  # speed-loop gain, N·m·s/rad
L_KI = 2  # speed-loop integral gain, N·m/rad
L_KPOS = 3  # position-loop gain, 1/s
L_RAD_PER_INC = 4
L_INC_PER_RAD = 5
L_OFFSET_INC = 6  # position offset (homing), increments
L_LIMIT_NM = 7  # torque limit of this cycle
L_SUBSTEP_S = 8
L_INERTIA = 9  # for the ramp's torque feed-forward, kg·m²
L_DEMAND_START = 10  # position demand at the setpoint, increments
L_VELOCITY_FF = 11  # setpoint velocity, increments/s
L_HORIZON = 12  # how long the demand moves on, s
L_CLAMP_DIRECTION = 13  # CST at a limit: +1 / -1, 0 none
L_CLAMP_NM = 14  # CST at a limit: the commanded torque
L_SPEED_TARGET = 15  # speed loop target, rad/s
L_RAMP = 16  # speed reference ramp, rad/s² (<= 0: step)
L_INTEGRAL = 17  # state: PI integral, N·m
L_TORQUE_FF = 18  # state: torque feed-forward, N·m
L_SPEED_REFERENCE = 19  # state: speed reference, rad/s
L_ELAPSED = 20  # state: time since the setpoint, s
L_DEMAND = 21  # state: present position demand, increments
L_TORQUE = 22  # state: last torque command, N·m
L_LIMITED = 23  # state: 1.0 if the torque limit clipped during the call
LOOP_SIZE = 24


def new_loop_vector() -> FloatArray:
    """A zeroed loop vector."""
    return np.zeros(LOOP_SIZE, dtype=np.float64)


@jit
def loops_kernel(loop: FloatArray, state: FloatArray, params: FloatArray,
                 tooth_forces_n: FloatArray, extra_force_n: float, substeps: int,
                 brake_engaged: bool) -> None:
    """Run the speed or position loop and the plant over ``substeps`` substeps in place."""
    position_mode = loop[L_POSITION_MODE] > 0.5
    kp = loop[L_KP]
    ki = loop[L_KI]
    kpos = loop[L_KPOS]
    rad_per_inc = loop[L_RAD_PER_INC]
    inc_per_rad = loop[L_INC_PER_RAD]
    offset = loop[L_OFFSET_INC]
    limit = loop[L_LIMIT_NM]
    substep_s = loop[L_SUBSTEP_S]
    clamp = loop[L_CLAMP_DIRECTION]
    clamp_nm = loop[L_CLAMP_NM]
    integral = loop[L_INTEGRAL]
    torque_ff = loop[L_TORQUE_FF]
    reference = loop[L_SPEED_REFERENCE]
    elapsed = loop[L_ELAPSED]
    demand = loop[L_DEMAND]
    torque = loop[L_TORQUE]
    limited = 0.0
    done = 0
    while done < substeps:
        n = substeps - done
        if n > SPEED_LOOP_SUBSTEPS:
            n = SPEED_LOOP_SUBSTEPS
        dt_s = n * substep_s
        if position_mode:
            at = elapsed
            elapsed = at + dt_s
            velocity_ff = loop[L_VELOCITY_FF]
            horizon = loop[L_HORIZON]
            if at >= horizon:
                at = horizon
                velocity_ff = 0.0
                torque_ff = 0.0
            demand = loop[L_DEMAND_START] + loop[L_VELOCITY_FF] * at
            measured = state[kn.S_THETA] * inc_per_rad + offset
            reference = (kpos * (demand - measured) + velocity_ff) * rad_per_inc
        else:
            target = loop[L_SPEED_TARGET]
            ramp = loop[L_RAMP]
            if ramp <= 0.0:
                reference = target
                torque_ff = 0.0
            else:
                step = ramp * dt_s
                delta = target - reference
                if abs(delta) <= step:
                    reference = target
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
            limited = 1.0
            integral -= step_nm
            torque = limit if torque > 0.0 else -limit
        if clamp != 0.0 and (torque - clamp_nm) * clamp > 0.0:
            integral -= step_nm
            torque = clamp_nm
        kn.advance_kernel(state, params, tooth_forces_n, torque, n, brake_engaged,
                          extra_force_n)
        done += n
    loop[L_INTEGRAL] = integral
    loop[L_TORQUE_FF] = torque_ff
    loop[L_SPEED_REFERENCE] = reference
    loop[L_ELAPSED] = elapsed
    loop[L_DEMAND] = demand
    loop[L_TORQUE] = torque
    loop[L_LIMITED] = limited
