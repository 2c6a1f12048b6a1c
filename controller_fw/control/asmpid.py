"""Adaptive sliding-mode PID (ASMPID), the paper's equations (11)-(20).

Faithful core, per cycle of length dt (e in mm, u in per-mille of rated torque)::

    e   = x_d - x                       s = de/dt + λ·e                         (11)
    u   = K̂P·s + K̂I·∫s + K̂D·ds/dt + u_h                                        (14)
    u_h = η·sgn(s)                                                               (19)
    dK̂P/dt = γ·b·s·s,  dK̂I/dt = γ·b·s·∫s,  dK̂D/dt = γ·b·s·ds/dt                 (18)

b is b(X) of the paper's plant ẍ = f(X) + b(X)·u (10): the ram's acceleration per ‰ of
torque, from the axis model (:data:`B_MAIN_AXIS_MM_S2_PER_PERMILLE`, docs/control.md).

The practical parts a real axis needs are explicit options, each off when set to its neutral
value, so the plain law of the paper is ``AsmpidParams.paper()``:

- ``boundary_layer_mm_s`` Φ: ``sat(s/Φ)`` instead of ``sgn(s)`` (None = sgn, no chattering cure);
- ``gamma_p/gamma_i/gamma_d``: a separate adaptation rate per gain;
- ``adaptation_dead_zone_mm_s``: no adaptation while ``|s|`` is below it (noise does not pump
  K̂P, which can only grow under the plain law since s² ≥ 0);
- ``kp_bounds/ki_bounds/kd_bounds``: projection onto the bounds; ``sigma_1_s``: σ-modification
  leakage pulling each gain back towards its initial value. γD·s·ds/dt pumps K̂D up over
  every stroke, and unbounded the loop rings at the axial mode with torque peaks at the
  motor's limit; by default K̂D is bounded where the loop model reaches Ms 1.89, the edge of
  the ±5 % band the laws are compared in (``tools.loop_shape.kd_bound``: 0.106, 1.32·K̂D0);
- ``derivative_filter_hz``: first-order low-pass on ds/dt (None = raw difference);
- ``torque_limit_permille`` with conditional-integration anti-windup (``anti_windup``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Final

from controller_fw.control.base import (
    GAIN_MAX,
    RATE_MAX,
    TORQUE_MAX_PERMILLE,
    ControlOutput,
    Range,
    Setpoint,
    check_ranges,
    low_pass_alpha,
)
from controller_fw.errors import ConfigError

Bounds = tuple[float, float]

B_MAIN_AXIS_MM_S2_PER_PERMILLE: Final = 2.003
"""b(X) of eqs. (10) and (18) on the main axis, mm/s² of ram per ‰ of rated torque.

With the rigid screw, ẍ = b·u − f with b = (T_rated/1000)·r/(J1 + m·r²/η): T_rated 75 N·m,
r = 0.025 m/(2π·5) = 7.958e-4 m/rad, J1 0.0291 kg·m², m 936.6 kg, η 0.855 in the cut:
0.075·7.958e-4/(0.0291 + 6.94e-4) m/s² = 2.003 mm/s² per ‰. The screw is linear, so b does
not depend on the state X here. ``tools.loop_analysis.LoopPlant.control_gain_mm_s2_per_permille``
computes it from the emulator's plant parameters (a test holds the two together); the
firmware does not import the emulator, so the number is restated here.
"""

_GAMMA_P: Final = 1.0 / B_MAIN_AXIS_MM_S2_PER_PERMILLE
"""γP: the adaptation rate that was 1 with b folded in as 1, over b (γ·b unchanged)."""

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
    """ASMPID parameters: the design's starting point (DESIGN §6), at the common robustness.

    The gains come from the rule the PID's and the cascade's come from (``tools.loop_shape``,
    docs/control.md §2), on the linear loop with the adaptation frozen: the size puts the
    peak sensitivity at Ms = 1.80 over the cut, and the shape — λ = 52.8 s⁻¹,
    K̂I0 and K̂D0 over the proportional gain on s (K̂P0 + η/Φ = 113.5) 52.1 1/s and 0.71 ms —
    is the one with the smallest integrated error after a 13 kN load step among those with
    Mt ≤ 1.5. The proportional gain keeps the design's split between K̂P0 and the boundary
    layer's η/Φ (93 : 93.75, DESIGN §6) with η at 150 ‰ (the paper's bound on the
    disturbance), and the K̂P and K̂I bounds their ratio to the initial gains. On the model:
    40.0 Hz crossover, 45.5° phase margin, 7.8 dB gain margin, Ms 1.80 (at 123 Hz, near the
    axial mode), Mt 1.50. The design's own gains (λ 40, K̂P0 93, K̂I0 930, K̂D0 0.058, Φ 1.6)
    run a loop at Ms 2.71.

    γ is per unit of b: b(X) = 2.003 mm/s² per ‰ from the model (``b_gain``), the rates the
    old b = 1 gave over b, so that γ·b and the adaptation are as before.
    """

    lambda_1_s: float = 52.8
    kp0: float = 56.5
    ki0: float = 5910.0
    kd0: float = 0.0806
    eta_permille: float = 150.0
    boundary_layer_mm_s: float | None = 2.63
    gamma_p: float = _GAMMA_P
    gamma_i: float = 100.0 * _GAMMA_P
    gamma_d: float = 0.01 * _GAMMA_P
    b_gain: float = B_MAIN_AXIS_MM_S2_PER_PERMILLE
    adaptation_dead_zone_mm_s: float = 0.0
    kp_bounds: Bounds = (0.0, 605.0)
    ki_bounds: Bounds = (0.0, 39200.0)
    kd_bounds: Bounds = (0.0, 0.106)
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
        """The plain law of the paper: sgn(s), one γ (γP's), no dead zone, no leakage, raw
        ds/dt, no gain bounds, no anti-windup."""
        plain = cls(
            boundary_layer_mm_s=None,
            gamma_i=_GAMMA_P,
            gamma_d=_GAMMA_P,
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
        self._filter_hz = math.nan  # the cut-off and the step of the weight kept, Hz and s
        self._filter_dt_s = math.nan
        self._filter_alpha = 0.0

    def reset(self, position_mm: float) -> None:
        """Restore the initial gains and clear s, ∫s and ds/dt."""
        self.kp, self.ki, self.kd = self.params.kp0, self.params.ki0, self.params.kd0
        self.s_mm_s = self.s_integral_mm = self.ds_dt_mm_s2 = 0.0
        self.u_pid_permille = self.u_switch_permille = 0.0
        self._s_prev_mm_s = None

    def update(
        self, setpoint: Setpoint, position_mm: float, velocity_mm_s: float, dt_s: float
    ) -> ControlOutput:
        """One cycle of the law; ``dt_s`` must be > 0 (:meth:`update_values`)."""
        return self.update_values(setpoint.position_mm, setpoint.velocity_mm_s, position_mm,
                                  velocity_mm_s, dt_s)

    def update_values(
        self, setpoint_mm: float, setpoint_mm_s: float, position_mm: float,
        velocity_mm_s: float, dt_s: float
    ) -> ControlOutput:
        """One cycle of the law for the setpoint's position and velocity (the law takes no
        acceleration); ``dt_s`` must be > 0.

        The limits (sat, the torque limit, the gain bounds) are written out as conditional
        expressions, ``low if v < low else high if v > high else v`` as
        :func:`~controller_fw.control.base.clamp`: the law runs every cycle.
        """
        p = self.params
        error_mm = setpoint_mm - position_mm
        s = (setpoint_mm_s - velocity_mm_s) + p.lambda_1_s * error_mm
        raw_ds = 0.0 if self._s_prev_mm_s is None else (s - self._s_prev_mm_s) / dt_s
        self._s_prev_mm_s = s
        cutoff_hz = p.derivative_filter_hz
        if cutoff_hz is None:
            ds = raw_ds
        else:  # low_pass, its weight computed again only for a new step or cut-off
            if cutoff_hz != self._filter_hz or dt_s != self._filter_dt_s:
                self._filter_hz, self._filter_dt_s = cutoff_hz, dt_s
                self._filter_alpha = low_pass_alpha(cutoff_hz, dt_s)
            ds = self.ds_dt_mm_s2 + self._filter_alpha * (raw_ds - self.ds_dt_mm_s2)
        integral = self.s_integral_mm + s * dt_s

        if p.boundary_layer_mm_s is None:
            switching = p.eta_permille * (1.0 if s > 0 else -1.0 if s < 0 else 0.0)
        else:
            ratio = s / p.boundary_layer_mm_s
            switching = p.eta_permille * (-1.0 if ratio < -1.0 else 1.0 if ratio > 1.0
                                          else ratio)
        u_pid = self.kp * s + self.ki * integral + self.kd * ds
        u = u_pid + switching
        limit = p.torque_limit_permille
        saturated = abs(u) > limit
        if saturated and p.anti_windup and s * u > 0:
            # Conditional integration: do not let ∫s grow further into the saturation.
            integral = self.s_integral_mm
            u_pid = self.kp * s + self.ki * integral + self.kd * ds
            u = u_pid + switching
        u_out = -limit if u < -limit else limit if u > limit else u

        if not (saturated and p.anti_windup):
            # (18) outside the dead zone, σ-modification leakage always, each gain projected
            # onto its bounds
            rate = p.b_gain * s * dt_s if abs(s) > p.adaptation_dead_zone_mm_s else 0.0
            leak = p.sigma_1_s * dt_s
            low, high = p.kp_bounds
            kp = self.kp + p.gamma_p * rate * s - leak * (self.kp - p.kp0)
            self.kp = low if kp < low else high if kp > high else kp
            low, high = p.ki_bounds
            ki = self.ki + p.gamma_i * rate * integral - leak * (self.ki - p.ki0)
            self.ki = low if ki < low else high if ki > high else ki
            low, high = p.kd_bounds
            kd = self.kd + p.gamma_d * rate * ds - leak * (self.kd - p.kd0)
            self.kd = low if kd < low else high if kd > high else kd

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
