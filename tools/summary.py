"""The figures of a bench run, computed from its trace."""

from __future__ import annotations

from typing import Any

import numpy as np

from tools.trace import PHASE_CODES, Trace

RETURN_PLATEAU_TOLERANCE_MM_S = 0.01


def stroke_summary(trace: Trace) -> dict[str, Any]:
    """Cut and return speeds, cutting force, tracking error, torque and power of a stroke.

    The cut window is every cycle of the up-stroke in which the broach is cutting (cutting
    force > 0); the return plateau is every cycle whose reference runs at the return speed.
    Tracking error is the firmware's own: reference minus the motor-encoder position in ram
    millimetres. ``ram_error_*`` is the reference minus the true ram position (screw
    compression under load included), which no sensor on the bus measures.
    """
    phase = trace.column("phase")
    force_n = trace.column("cutting_force_n")
    ram_v = trace.column("ram_velocity_mm_s")
    ref_v = trace.column("ref_velocity_mm_s")
    cut = (phase == PHASE_CODES["cut"]) & (force_n > 0)
    ret = phase == PHASE_CODES["return"]
    if ret.any():
        return_speed = float(np.min(ref_v[ret]))
        ret &= np.abs(ref_v - return_speed) < RETURN_PLATEAU_TOLERANCE_MM_S
    error = trace.column("error_mm")
    ram_error = trace.column("ref_position_mm") - trace.column("ram_position_mm")
    torque = trace.column("motor_torque_nm")
    power_kw = np.abs(torque * trace.column("motor_speed_rad_s")) / 1e3

    def _mean(values: np.ndarray[Any, Any], mask: np.ndarray[Any, Any]) -> float:
        return float(np.mean(values[mask])) if mask.any() else float("nan")

    def _peak(values: np.ndarray[Any, Any], mask: np.ndarray[Any, Any]) -> float:
        return float(np.max(np.abs(values[mask]))) if mask.any() else float("nan")

    cut_mean = _mean(ram_v, cut)
    ripple = (float(np.ptp(ram_v[cut])) / cut_mean * 100) if cut.any() else float("nan")
    return {
        "cut_speed_mean_mm_s": cut_mean,
        "cut_speed_ripple_pct": ripple,
        "return_speed_mean_mm_s": abs(_mean(ram_v, ret)),
        "cutting_force_peak_kn": float(np.max(force_n)) / 1e3 if force_n.size else 0.0,
        "tracking_error_peak_mm": _peak(error, cut),
        "tracking_error_rms_mm": float(np.sqrt(np.mean(error[cut] ** 2))) if cut.any()
        else float("nan"),
        "tracking_error_peak_stroke_mm": _peak(error, phase > 0),
        "ram_error_peak_mm": _peak(ram_error, cut),
        "motor_torque_peak_nm": float(np.max(np.abs(torque))) if torque.size else 0.0,
        "motor_power_peak_kw": float(np.max(power_kw)) if power_kw.size else 0.0,
        "cut_duration_s": float(np.count_nonzero(cut)) * _period_s(trace),
    }


def _period_s(trace: Trace) -> float:
    t = trace.column("t_s")
    return float(t[1] - t[0]) if t.size > 1 else 0.0
