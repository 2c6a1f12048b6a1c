"""Adaptive sliding-mode PID (ASMPID), the paper's equations (11)-(20).

Faithful core, per cycle of length dt (e in mm, u in per-mille of rated torque)::

    e   = x_d - x                       s = de/dt + λ·e                         (11)
    u   = K̂P·s + K̂I·∫s + K̂D·ds/dt + u_h                                        (14)
    u_h = η·sgn(s)                                                               (19)
    dK̂P/dt = γ·b·s·s,  dK̂I/dt = γ·b·s·∫s,  dK̂D/dt = γ·b·s·ds/dt                 (18)

The practical parts a real axis needs are explicit options, each off when set to its neutral
value, so the plain law of the paper is ``AsmpidParams.paper()``:

- ``boundary_layer_mm_s`` Φ: ``sat(s/Φ)`` instead of ``sgn(s)`` (None = sgn, no chattering cure);
- ``gamma_p/gamma_i/gamma_d``: a separate adaptation rate per gain;
- ``adaptation_dead_zone_mm_s``: no adaptation while ``|s|`` is below it (noise does not pump
  K̂P, which can only grow under the plain law since s² ≥ 0);
- ``kp_bounds/ki_bounds/kd_bounds``: projection onto the bounds; ``sigma_1_s``: σ-modification
  leakage pulling each gain back towards its initial value. K̂D is bounded at 0.1 by default:
  on the machine model γD·s·ds/dt pumps it from 0.058 to ≈ 0.9 over a stroke, and the loop
  then rings at ≈ 166 Hz with torque peaks at the motor's limit;
- ``derivative_filter_hz``: first-order low-pass on ds/dt (None = raw difference);
- ``torque_limit_permille`` with conditional-integration anti-windup (``anti_windup``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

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

Bounds = tuple[float, float]

ASMPID_RANGES = {
    "lambda_1_s": Range(0.0, RATE_MAX, low_open=True),
    **dict.fromkeys(("kp0", "ki0", "kd0", "gamma_p", "gamma_i", "gamma_d"),
                    Range(0.0, GAIN_MAX)),
    "eta_permille": Range(0.0, TORQUE_MAX_PERMILLE),
    "boundary_layer_mm_s": Range(0.0, RATE_MAX, low_open=True, optional=True),
    "b_gain": Range(0.0, GAIN_MAX, low_open=True),
    "adaptation_dead_zone_mm_s": Range(0.0, RATE_MAX),
    "sigma_1_s": Range(0.0, RATE_MAX),
    "derivative_filter_hz": Range(0.0, RATE_MAX, low_open=True, optional=True),
    "torque_limit_permille": Range(0.0, TORQUE_MAX_PERMILLE, low_open=True),
}
"""The range of each numeric field of :class:`AsmpidParams` (each of the gain bounds: a
number or ±inf, low <= the initial gain <= high)."""


@dataclass(frozen=True)
class AsmpidParams:
    """ASMPID parameters: the design's starting point (DESIGN §6, tag E), K̂I0 raised.

    K̂I0 is 3000 instead of the design's 930: on the machine model the peak tracking error
    in the cut falls from 0.047 mm to 0.018 mm (each tooth's 13 kN arrives as a step the
    integral has to take up) with the same peak torque and speed ripple; 2000 gave 0.024 mm,
    4000 gave 0.015 mm (``broach bench --stroke-only``, seed 1).
    """

    lambda_1_s: float = 40.0
    kp0: float = 93.0
    ki0: float = 3000.0
    kd0: float = 0.058
    eta_permille: float = 150.0
    boundary_layer_mm_s: float | None = 1.6
    gamma_p: float = 1.0
    gamma_i: float = 100.0
    gamma_d: float = 0.01
    b_gain: float = 1.0
    adaptation_dead_zone_mm_s: float = 0.0
    kp_bounds: Bounds = (0.0, 1000.0)
    ki_bounds: Bounds = (0.0, 20000.0)
    kd_bounds: Bounds = (0.0, 0.1)
    sigma_1_s: float = 0.0
    derivative_filter_hz: float | None = 200.0
    torque_limit_permille: float = 2800.0
    anti_windup: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, ASMPID_RANGES, "asmpid.")
        for name, initial in (("kp_bounds", self.kp0), ("ki_bounds", self.ki0),
                              ("kd_bounds", self.kd0)):
            low, high = getattr(self, name)
            if not low <= initial <= high:
                raise ConfigError(
                    f"asmpid.{name} {low, high} must contain the initial gain {initial}"
                )

    @classmethod
    def paper(cls, **overrides: Any) -> AsmpidParams:
        """The plain law of the paper: sgn(s), one γ, no dead zone, no leakage, raw ds/dt."""
        plain = cls(
            boundary_layer_mm_s=None,
            gamma_i=1.0,
            gamma_d=1.0,
            derivative_filter_hz=None,
            kp_bounds=(-math.inf, math.inf),
            ki_bounds=(-math.inf, math.inf),
            kd_bounds=(-math.inf, math.inf),
            anti_windup=False,
        )
        return replace(plain, **overrides)


class Asmpid:
    """The ASMPID position controller; see the module docstring for the law."""

    name = "asmpid"

    def __init__(self, params: AsmpidParams | None = None) -> None:
        self.params = params or AsmpidParams()
        self.kp = self.params.kp0
        self.ki = self.params.ki0
        self.kd = self.params.kd0
        self.s_mm_s = 0.0
        self.s_integral_mm = 0.0
        self.ds_dt_mm_s2 = 0.0
        self.u_pid_permille = 0.0
        self.u_switch_permille = 0.0
        self._s_prev_mm_s: float | None = None

    def reset(self, position_mm: float) -> None:
        """Restore the initial gains and clear s, ∫s and ds/dt."""
        self.kp, self.ki, self.kd = self.params.kp0, self.params.ki0, self.params.kd0
        self.s_mm_s = self.s_integral_mm = self.ds_dt_mm_s2 = 0.0
        self.u_pid_permille = self.u_switch_permille = 0.0
        self._s_prev_mm_s = None

    def update(
        self, setpoint: Setpoint, position_mm: float, velocity_mm_s: float, dt_s: float
    ) -> ControlOutput:
        """One cycle of the law; ``dt_s`` must be > 0."""
        p = self.params
        error_mm = setpoint.position_mm - position_mm
        s = (setpoint.velocity_mm_s - velocity_mm_s) + p.lambda_1_s * error_mm
        raw_ds = 0.0 if self._s_prev_mm_s is None else (s - self._s_prev_mm_s) / dt_s
        self._s_prev_mm_s = s
        if p.derivative_filter_hz is None:
            ds = raw_ds
        else:
            ds = low_pass(self.ds_dt_mm_s2, raw_ds, p.derivative_filter_hz, dt_s)
        integral = self.s_integral_mm + s * dt_s

        if p.boundary_layer_mm_s is None:
            switching = p.eta_permille * (1.0 if s > 0 else -1.0 if s < 0 else 0.0)
        else:
            switching = p.eta_permille * clamp(s / p.boundary_layer_mm_s, -1.0, 1.0)
        u_pid = self.kp * s + self.ki * integral + self.kd * ds
        u = u_pid + switching
        limit = p.torque_limit_permille
        saturated = abs(u) > limit
        if saturated and p.anti_windup and s * u > 0:
            # Conditional integration: do not let ∫s grow further into the saturation.
            integral = self.s_integral_mm
            u_pid = self.kp * s + self.ki * integral + self.kd * ds
            u = u_pid + switching
        u_out = clamp(u, -limit, limit)

        if not (saturated and p.anti_windup):
            # (18) outside the dead zone, σ-modification leakage always.
            rate = p.b_gain * s * dt_s if abs(s) > p.adaptation_dead_zone_mm_s else 0.0
            leak = p.sigma_1_s * dt_s
            self.kp = clamp(self.kp + p.gamma_p * rate * s - leak * (self.kp - p.kp0),
                            *p.kp_bounds)
            self.ki = clamp(self.ki + p.gamma_i * rate * integral - leak * (self.ki - p.ki0),
                            *p.ki_bounds)
            self.kd = clamp(self.kd + p.gamma_d * rate * ds - leak * (self.kd - p.kd0),
                            *p.kd_bounds)

        self.s_mm_s, self.s_integral_mm, self.ds_dt_mm_s2 = s, integral, ds
        self.u_pid_permille, self.u_switch_permille = u_pid, switching
        return ControlOutput(u_out, saturated, error_mm)

    def internals(self) -> dict[str, float]:
        """s, ∫s, ds/dt, the three gains and the two parts of u."""
        return {
            "s_mm_s": self.s_mm_s,
            "s_integral_mm": self.s_integral_mm,
            "ds_dt_mm_s2": self.ds_dt_mm_s2,
            "kp": self.kp,
            "ki": self.ki,
            "kd": self.kd,
            "u_pid_permille": self.u_pid_permille,
            "u_switch_permille": self.u_switch_permille,
        }
