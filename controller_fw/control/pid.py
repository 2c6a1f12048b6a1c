"""Fixed-gain PID on the position error, the first baseline against ASMPID.

Per cycle of length dt (e in mm, u in per-mille of rated torque)::

    e   = x_d - x
    u_P = KP·e                  u_I = KI·∫e dt              u_D = KD·ė
    u   = clamp(u_P + u_I + u_D, ±torque_limit)

ė is the error rate v_d - v from the setpoint velocity and the measured velocity
(``derivative_on = "error"``, the ė of ASMPID's surface), or -v (``"measurement"``: the
setpoint does not enter, so the D term drags by KD·v on any motion and the integral has to
carry it), optionally low-pass filtered to ``derivative_filter_hz``. Taking ė from velocities
rather than differencing e keeps a jump of the position setpoint from kicking the torque
through KD/dt. Anti-windup is conditional integration: while the command is saturated and e
pushes further into the limit, u_I is held. The integral is kept as u_I itself (u_I += KI·e·dt).

Default gains: the common rule of the three laws (``tools.loop_shape``, docs/control.md §2)
on the discrete loop of the DESIGN §5 plant over the cut (ZOH, one period of transport delay,
the current loop, the axial mode): the loop gain that puts the peak sensitivity at Ms = 1.80,
and the shape (KI/KP = 49.9 1/s, KD/KP = 13.5 ms) with the smallest integrated error after a
13 kN load step (one roughing tooth, 160 ‰) among those with Mt ≤ 1.5. On the model: 39.3 Hz
crossover, 41.6° phase margin, 9.2 dB gain margin, Ms 1.80, Mt 1.50. The derivative filter
is off: the velocity of a 10⁶-increment encoder
differenced at 1 kHz moves KD·ė by under 1 ‰, the resolution of 0x6071, and a filter only
costs phase. See docs/configuration.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from controller_fw.control.base import (
    GAIN_MAX,
    RATE_MAX,
    TORQUE_MAX_PERMILLE,
    ControlOutput,
    Range,
    Setpoint,
    check_ranges,
    clamp,
    low_pass,
)
from controller_fw.errors import ConfigError

DERIVATIVE_SOURCES = ("error", "measurement")

PID_RANGES = {
    "kp_permille_per_mm": Range(0.0, GAIN_MAX),
    "ki_permille_per_mm_per_s": Range(0.0, GAIN_MAX),
    "kd_permille_s_per_mm": Range(0.0, GAIN_MAX),
    "derivative_filter_hz": Range(0.0, RATE_MAX, low_open=True, optional=True),
    "torque_limit_permille": Range(0.0, TORQUE_MAX_PERMILLE, low_open=True),
}
"""The range of each numeric field of :class:`PidParams`."""


@dataclass(frozen=True)
class PidParams:
    """Fixed-gain PID parameters.

    Attributes:
        kp_permille_per_mm: proportional gain KP on e.
        ki_permille_per_mm_per_s: integral gain KI on ∫e (0 = no integral).
        kd_permille_s_per_mm: derivative gain KD on ė.
        derivative_on: ``"error"`` (ė = v_d - v) or ``"measurement"`` (-v).
        derivative_filter_hz: corner of the first-order low-pass on ė, None for no filter.
        torque_limit_permille: saturation of the command (2800 ‰ = 210 N·m, inside the
            motor's 215 N·m peak).
        anti_windup: hold u_I while saturated (conditional integration).
    """

    kp_permille_per_mm: float = 9010.0
    ki_permille_per_mm_per_s: float = 449_000.0
    kd_permille_s_per_mm: float = 121.0
    derivative_on: str = "error"
    derivative_filter_hz: float | None = None
    torque_limit_permille: float = 2800.0
    anti_windup: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, PID_RANGES, "pid.")
        if self.derivative_on not in DERIVATIVE_SOURCES:
            raise ConfigError(
                f"pid.derivative_on must be one of {', '.join(DERIVATIVE_SOURCES)}, "
                f"got {self.derivative_on!r}"
            )


class Pid:
    """The fixed-gain PID position controller; see the module docstring for the law."""

    name = "pid"

    def __init__(self, params: PidParams | None = None) -> None:
        self.params = params or PidParams()
        self.derivative_mm_s = 0.0
        self.u_p_permille = 0.0
        self.u_i_permille = 0.0
        self.u_d_permille = 0.0
        self.u_permille = 0.0
        self._fresh = True

    def reset(self, position_mm: float) -> None:
        """Clear u_I and the derivative filter (it restarts from the next rate)."""
        self.derivative_mm_s = 0.0
        self.u_p_permille = self.u_i_permille = self.u_d_permille = self.u_permille = 0.0
        self._fresh = True

    def update(
        self, setpoint: Setpoint, position_mm: float, velocity_mm_s: float, dt_s: float
    ) -> ControlOutput:
        """One cycle of the law; ``dt_s`` must be > 0."""
        p = self.params
        error_mm = setpoint.position_mm - position_mm
        raw_mm_s = ((setpoint.velocity_mm_s if p.derivative_on == "error" else 0.0)
                    - velocity_mm_s)
        if p.derivative_filter_hz is None or self._fresh:
            derivative = raw_mm_s
        else:
            derivative = low_pass(self.derivative_mm_s, raw_mm_s, p.derivative_filter_hz, dt_s)
        self._fresh = False
        u_p = p.kp_permille_per_mm * error_mm
        u_i = self.u_i_permille + p.ki_permille_per_mm_per_s * error_mm * dt_s
        u_d = p.kd_permille_s_per_mm * derivative
        u = u_p + u_i + u_d
        limit = p.torque_limit_permille
        saturated = abs(u) > limit
        if saturated and p.anti_windup and error_mm * u > 0:
            # Conditional integration: u_I does not grow further into the saturation.
            u_i = self.u_i_permille
            u = u_p + u_i + u_d

        self.derivative_mm_s = derivative
        self.u_p_permille, self.u_i_permille, self.u_d_permille = u_p, u_i, u_d
        self.u_permille = u
        return ControlOutput(clamp(u, -limit, limit), saturated, error_mm)

    def internals(self) -> dict[str, float]:
        """The error rate ė (filtered) and the three terms of u (before saturation)."""
        return {
            "derivative_mm_s": self.derivative_mm_s,
            "u_p_permille": self.u_p_permille,
            "u_i_permille": self.u_i_permille,
            "u_d_permille": self.u_d_permille,
            "u_permille": self.u_permille,
        }
