"""The figures of a bench run, computed from its trace."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from tools.trace import Trace

PLATEAU_TOLERANCE_MM_S = 0.01


class SummaryError(ValueError):
    """A ``summary.json`` that cannot be read as a run's summary; the message names the file."""


def load_summary(path: Path) -> dict[str, Any]:
    """The figures of a run's ``summary.json``: a JSON object.

    Raises:
        FileNotFoundError: there is no such file.
        SummaryError: it is a directory, unreadable, not UTF-8 JSON, or not a JSON object.
    """
    path = Path(path)
    if path.is_dir():
        raise SummaryError(f"{path}: is a directory, not a summary")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise SummaryError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise SummaryError(f"{path}: not UTF-8 text, not a summary") from exc
    try:
        summary = json.loads(text)
    except (ValueError, RecursionError) as exc:
        what = "empty" if not text.strip() else f"not JSON ({exc})"
        raise SummaryError(f"{path}: malformed: {what}") from exc
    if not isinstance(summary, dict):
        raise SummaryError(f"{path}: malformed: a JSON {type(summary).__name__}, "
                           "not an object of figures")
    return summary


def stroke_summary(trace: Trace) -> dict[str, Any]:
    """Cut and return speeds, cutting force, tracking error, torque and power of a stroke.

    The cut window (the cutting plateau) is every cycle of the up-stroke in which the broach is
    cutting (cutting force > 0) while the reference runs at cutting speed; the return plateau
    is every cycle whose reference runs at the return speed.
    Tracking error is the firmware's own: reference minus the motor-encoder position in ram
    millimetres. ``ram_error_*`` is the reference minus the true ram position (screw
    compression under load included), which no sensor on the bus measures.
    """
    phase = trace.column("phase")
    force_n = trace.column("cutting_force_n")
    ram_v = trace.column("ram_velocity_mm_s")
    ref_v = trace.column("ref_velocity_mm_s")
    cut = (phase == trace.cut_step) & (force_n > 0)
    if cut.any():  # the plateau: cutting while the reference runs at cutting speed
        cut_speed = float(np.max(ref_v[cut]))
        cut &= np.abs(ref_v - cut_speed) < PLATEAU_TOLERANCE_MM_S
    ret = phase == trace.return_step
    if ret.any():
        return_speed = float(np.min(ref_v[ret]))
        ret &= np.abs(ref_v - return_speed) < PLATEAU_TOLERANCE_MM_S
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
        **_axes_summary(trace),
    }


def _axes_summary(trace: Trace) -> dict[str, Any]:
    """Peak speed, peak tracking error (reference minus true position) and torque of every
    axis but the cutting one: ``<axis>_speed_peak_mm_s`` and so on."""
    figures: dict[str, Any] = {}
    for axis in trace.machine.axes:
        if axis.cutting:
            continue
        name = axis.name
        position = trace.column(f"{name}_position_mm")
        if not position.size:
            continue
        ref = trace.column(f"{name}_ref_position_mm")
        figures.update({
            f"{name}_speed_peak_mm_s": float(np.max(np.abs(trace.column(f"{name}_velocity_mm_s")))),
            f"{name}_tracking_error_peak_mm": float(np.max(np.abs(ref - position))),
            f"{name}_motor_torque_peak_nm": float(
                np.max(np.abs(trace.column(f"{name}_motor_torque_nm")))),
        })
    return figures


def _period_s(trace: Trace) -> float:
    t = trace.column("t_s")
    return float(t[1] - t[0]) if t.size > 1 else 0.0


SETTLING_BAND_MM = 0.01


def stroke_end_metrics(trace: Trace) -> dict[str, float]:
    """Overshoot and settling of the main axis at the top and bottom of each stroke.

    At the end of a cut (top) and of a return (bottom): overshoot is how far the measured
    position went past the target in the direction of motion, settling the time after the
    move ended until the error stays inside ±10 µm (NaN if it never does in the trace).
    The worst over all strokes is reported.
    """
    phase = trace.column("phase")
    error = trace.column("error_mm")
    t = trace.column("t_s")
    results: dict[str, list[float]] = {"top": [], "bottom": [], "top_s": [], "bottom_s": []}
    for code, where, sign in ((trace.cut_step, "top", 1.0), (trace.return_step, "bottom", -1.0)):
        in_move = phase == code
        ends = np.flatnonzero(in_move[:-1] & ~in_move[1:]) + 1
        for end in ends:
            window = slice(end, min(end + 2000, error.size))
            # error = ref - measured; past the target means measured beyond ref.
            beyond = -sign * error[window]
            results[where].append(max(float(np.max(beyond)), 0.0) if beyond.size else 0.0)
            outside = np.flatnonzero(np.abs(error[window]) > SETTLING_BAND_MM)
            if outside.size == 0:
                results[f"{where}_s"].append(0.0)
            elif outside[-1] + 1 < beyond.size:
                results[f"{where}_s"].append(float(t[end + outside[-1] + 1] - t[end]))
            else:
                results[f"{where}_s"].append(float("nan"))

    def worst(values: list[float]) -> float:
        return max(values) if values else float("nan")

    return {
        "overshoot_top_mm": worst(results["top"]),
        "overshoot_bottom_mm": worst(results["bottom"]),
        "settling_top_s": worst(results["top_s"]),
        "settling_bottom_s": worst(results["bottom_s"]),
    }
