"""The figures of a bench run, computed from its trace."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from dbc.machine import STEP_PAUSED
from rig.errors import RigError
from rig.trace import Trace

PLATEAU_TOLERANCE_MM_S = 0.01


class SummaryError(RigError, ValueError):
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
    The cut speed ripple is given three ways (:func:`cut_speed_ripples`);
    ``cut_speed_ripple_pct`` is the true ram's, ``cut_speed_ripple_ram_pct``.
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
    ripples = cut_speed_ripples(trace, cut)
    return {
        "cut_speed_mean_mm_s": cut_mean,
        "cut_speed_ripple_pct": ripples["cut_speed_ripple_ram_pct"],
        **ripples,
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


AVERAGING_WINDOW_S = 0.020
"""The averaging window of the third cut speed ripple: the paper's simulation ran 1000 steps
over 20 s (section 3.2), so its ram velocity (Fig. 11b) is resolved at 20 ms."""


def ripple_pct(velocity: np.ndarray[Any, Any]) -> float:
    """Peak-to-peak of ``velocity`` over its mean, % (NaN for no samples or a zero mean)."""
    if not velocity.size:
        return float("nan")
    mean = float(np.mean(velocity))
    return float(np.ptp(velocity)) / abs(mean) * 100 if mean else float("nan")


def window_means(values: np.ndarray[Any, Any], mask: np.ndarray[Any, Any],
                 samples: int) -> np.ndarray[Any, Any]:
    """Means of ``values`` over consecutive windows of ``samples`` rows, each wholly inside
    one unbroken run of ``mask`` (a partial window at a run's end is left out)."""
    means: list[float] = []
    if samples < 1:
        return np.array(means)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        whole = (stop - start) // samples
        if whole:
            block = values[start:start + whole * samples].reshape(whole, samples)
            means.extend(np.mean(block, axis=1).tolist())
    return np.array(means)


def cut_speed_ripples(trace: Trace, cut: np.ndarray[Any, Any]) -> dict[str, float]:
    """Peak-to-peak speed over the mean speed in the cut window ``cut``, %, three ways:

    - ``cut_speed_ripple_ram_pct``: the true ram velocity (the plant's, axial mode and tooth
      ripple included; no sensor on the bus sees it);
    - ``cut_speed_ripple_encoder_pct``: the velocity the firmware has from the motor encoder
      (the difference of its positions over each cycle);
    - ``cut_speed_ripple_20ms_pct``: the true ram velocity averaged over consecutive
      :data:`AVERAGING_WINDOW_S` windows, comparable with the paper's 20 ms simulation.

    A trace without the encoder velocity column (written before it was recorded) has NaN for
    that one.
    """
    ram_v = trace.column("ram_velocity_mm_s")
    encoder = (ripple_pct(trace.column("velocity_mm_s")[cut]) if trace.has("velocity_mm_s")
               else float("nan"))
    period_s = _period_s(trace)
    samples = round(AVERAGING_WINDOW_S / period_s) if period_s > 0 else 0
    return {
        "cut_speed_ripple_ram_pct": ripple_pct(ram_v[cut]),
        "cut_speed_ripple_encoder_pct": encoder,
        "cut_speed_ripple_20ms_pct": ripple_pct(window_means(ram_v, cut, samples)),
    }


SETTLING_BAND_MM = 0.01


def move_end_figures(t_s: np.ndarray[Any, Any], phase: np.ndarray[Any, Any],
                     error_mm: np.ndarray[Any, Any], ref_velocity_mm_s: np.ndarray[Any, Any],
                     code: int, direction: float) -> list[tuple[float, float]]:
    """Overshoot (mm) and settling time (s) at the end of every move of step ``code``.

    The move ends at the first row after its step (a feed hold at rest, ``paused``, inside
    the step does not end it). What follows is judged up to the start of the next move, the
    first row after the end whose reference velocity is not zero (or the end of the trace):

    - overshoot: how far the measured position went past the target in ``direction`` (+1 for
      a move up, -1 down), ``max(-direction·error)`` with ``error = ref - measured``, 0 if
      it never went past; NaN if nothing follows the move;
    - settling: the time from the end until the error stays inside ±``SETTLING_BAND_MM``
      (0 if it is inside from the end); NaN if it is still outside when the next move
      starts (it did not settle in the time it had) or nothing follows the move.
    """
    in_move = phase == code
    ends = np.flatnonzero(in_move[:-1] & ~in_move[1:]) + 1
    moving = np.abs(ref_velocity_mm_s) > 0.0
    figures: list[tuple[float, float]] = []
    for end in ends:
        if phase[end] == STEP_PAUSED:
            continue  # a feed hold at rest inside the move
        starts = np.flatnonzero(moving[end:])
        stop = end + int(starts[0]) if starts.size else error_mm.size
        window = error_mm[end:stop]
        if not window.size:
            figures.append((float("nan"), float("nan")))
            continue
        overshoot = max(float(np.max(-direction * window)), 0.0)
        outside = np.flatnonzero(np.abs(window) > SETTLING_BAND_MM)
        if not outside.size:
            settling = 0.0
        elif outside[-1] + 1 < window.size:
            settling = float(t_s[end + outside[-1] + 1] - t_s[end])
        else:
            settling = float("nan")
        figures.append((overshoot, settling))
    return figures


def stroke_end_metrics(trace: Trace) -> dict[str, float]:
    """Overshoot and settling of the main axis at the top and bottom of each stroke.

    At the end of a cut (top) and of a return (bottom), measured on the firmware's error
    (reference minus the motor-encoder position) from the end of the move to the start of
    the next one (:func:`move_end_figures`). The worst over all strokes is reported; NaN
    when there is no such move, nothing after it, or it had not settled when the next move
    started.
    """
    t = trace.column("t_s")
    phase = trace.column("phase")
    error = trace.column("error_mm")
    ref_v = trace.column("ref_velocity_mm_s")
    worst: dict[str, float] = {}
    for code, where, direction in ((trace.cut_step, "top", 1.0),
                                   (trace.return_step, "bottom", -1.0)):
        figures = move_end_figures(t, phase, error, ref_v, code, direction)
        worst[f"overshoot_{where}_mm"] = _worst([o for o, _ in figures])
        worst[f"settling_{where}_s"] = _worst([s for _, s in figures])
    return {name: worst[name] for name in ("overshoot_top_mm", "overshoot_bottom_mm",
                                           "settling_top_s", "settling_bottom_s")}


def _worst(values: list[float]) -> float:
    """The largest of ``values``; NaN if there are none or one is NaN (not judged)."""
    if not values or any(math.isnan(v) for v in values):
        return float("nan")
    return max(values)
