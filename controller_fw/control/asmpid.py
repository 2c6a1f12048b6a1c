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

from controller_fw.control.asmpid_params import (
    ASMPID_RANGES,
    B_MAIN_AXIS_MM_S2_PER_PERMILLE,
    AsmpidParams,
    Bounds,
)
from controller_fw.control.base import ControlOutput, Setpoint, low_pass_alpha

__all__ = [
    "ASMPID_RANGES",
    "B_MAIN_AXIS_MM_S2_PER_PERMILLE",
    "Asmpid",
    "AsmpidPaper",
    "AsmpidParams",
    "Bounds",
]


class Asmpid:
    """The ASMPID position controller; see the module docstring for the law."""

    name = "asmpid"

    def __init__(self, params: AsmpidParams | None = None) -> None:
        self.params = params or AsmpidParams()
        self.kp = self._kp0
        self.ki = self._ki0
        self.kd = self._kd0
        self.s_mm_s = 0.0
        self.s_integral_mm = 0.0
        self.ds_dt_mm_s2 = 0.0
        self.u_pid_permille = 0.0
        self.u_switch_permille = 0.0
        self._s_prev_mm_s: float | None = None
        self._filter_hz = math.nan  # the cut-off and the step of the weight kept, Hz and s
        self._filter_dt_s = math.nan
        self._filter_alpha = 0.0

    @property
    def params(self) -> AsmpidParams:
        """The law's parameters; setting them takes effect at the next update (the gains
        adapted so far stay until :meth:`reset`)."""
        return self._params

    @params.setter
    def params(self, params: AsmpidParams) -> None:
        # each field is read every cycle: kept as the law's own attributes, which the
        # compiled build reads without a lookup
        self._params = params
        self._lambda_1_s = params.lambda_1_s
        self._kp0, self._ki0, self._kd0 = params.kp0, params.ki0, params.kd0
        self._eta_permille = params.eta_permille
        self._boundary_layer_mm_s = params.boundary_layer_mm_s
        self._gamma_p, self._gamma_i, self._gamma_d = params.gamma_p, params.gamma_i, params.gamma_d
        self._b_gain = params.b_gain
        self._dead_zone_mm_s = params.adaptation_dead_zone_mm_s
        self._kp_low, self._kp_high = params.kp_bounds
        self._ki_low, self._ki_high = params.ki_bounds
        self._kd_low, self._kd_high = params.kd_bounds
        self._sigma_1_s = params.sigma_1_s
        self._derivative_filter_hz = params.derivative_filter_hz
        self._torque_limit_permille = params.torque_limit_permille
        self._anti_windup = params.anti_windup

    def reset(self, position_mm: float) -> None:
        """Restore the initial gains and clear s, ∫s and ds/dt."""
        self.kp, self.ki, self.kd = self._kp0, self._ki0, self._kd0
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
        error_mm = setpoint_mm - position_mm
        s = (setpoint_mm_s - velocity_mm_s) + self._lambda_1_s * error_mm
        raw_ds = 0.0 if self._s_prev_mm_s is None else (s - self._s_prev_mm_s) / dt_s
        self._s_prev_mm_s = s
        cutoff_hz = self._derivative_filter_hz
        if cutoff_hz is None:
            ds = raw_ds
        else:  # low_pass, its weight computed again only for a new step or cut-off
            if cutoff_hz != self._filter_hz or dt_s != self._filter_dt_s:
                self._filter_hz, self._filter_dt_s = cutoff_hz, dt_s
                self._filter_alpha = low_pass_alpha(cutoff_hz, dt_s)
            ds = self.ds_dt_mm_s2 + self._filter_alpha * (raw_ds - self.ds_dt_mm_s2)
        integral = self.s_integral_mm + s * dt_s

        boundary_layer_mm_s = self._boundary_layer_mm_s
        if boundary_layer_mm_s is None:
            switching = self._eta_permille * (1.0 if s > 0 else -1.0 if s < 0 else 0.0)
        else:
            ratio = s / boundary_layer_mm_s
            switching = self._eta_permille * (-1.0 if ratio < -1.0 else 1.0 if ratio > 1.0
                                               else ratio)
        u_pid = self.kp * s + self.ki * integral + self.kd * ds
        u = u_pid + switching
        limit = self._torque_limit_permille
        saturated = abs(u) > limit
        if saturated and self._anti_windup and s * u > 0:
            # Conditional integration: do not let ∫s grow further into the saturation.
            integral = self.s_integral_mm
            u_pid = self.kp * s + self.ki * integral + self.kd * ds
            u = u_pid + switching
        u_out = -limit if u < -limit else limit if u > limit else u

        if not (saturated and self._anti_windup):
            # (18) outside the dead zone, σ-modification leakage always, each gain projected
            # onto its bounds
            rate = self._b_gain * s * dt_s if abs(s) > self._dead_zone_mm_s else 0.0
            leak = self._sigma_1_s * dt_s
            low, high = self._kp_low, self._kp_high
            kp = self.kp + self._gamma_p * rate * s - leak * (self.kp - self._kp0)
            self.kp = low if kp < low else high if kp > high else kp
            low, high = self._ki_low, self._ki_high
            ki = self.ki + self._gamma_i * rate * integral - leak * (self.ki - self._ki0)
            self.ki = low if ki < low else high if ki > high else ki
            low, high = self._kd_low, self._kd_high
            kd = self.kd + self._gamma_d * rate * ds - leak * (self.kd - self._kd0)
            self.kd = low if kd < low else high if kd > high else kd

        self.s_mm_s, self.s_integral_mm, self.ds_dt_mm_s2 = s, integral, ds
        self.u_pid_permille, self.u_switch_permille = u_pid, switching
        return ControlOutput(u_out, saturated, error_mm)

    def surface_and_gains(self) -> tuple[float, float, float, float]:
        """s, K̂P, K̂I and K̂D of the last update: what the trace and the CTRL_ASMPID frame
        carry, without :meth:`internals`' dictionary (they read it every cycle)."""
        return self.s_mm_s, self.kp, self.ki, self.kd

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


class AsmpidPaper(Asmpid):
    """ASMPID under its own name: the paper's plain law (``"asmpid-paper"``) by default."""

    name = "asmpid-paper"
