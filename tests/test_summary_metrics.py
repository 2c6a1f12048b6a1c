"""The summary's metrics on synthetic traces whose figures are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbc import load_machine
from dbc.machine import STEP_IDLE, STEP_PAUSED
from dbc.machine_file import variant
from rig.summary import SETTLING_BAND_MM, stroke_end_metrics, stroke_summary, window_means
from rig.trace import Trace

PERIOD_S = 1e-3
MACHINE = variant(load_machine(), stroke_only=True)
CUT, RETURN = MACHINE.stroke_steps()
DWELL = MACHINE.cycle.step("retrieve").code


def _trace(rows: int) -> Trace:
    trace = Trace(rows, MACHINE)
    trace.rows = rows
    trace.column("t_s")[:] = np.arange(rows) * PERIOD_S
    return trace


def _stroke(top_error: list[tuple[int, float]], bottom_error: list[tuple[int, float]],
            retrieve_rows: int = 300) -> Trace:
    """A cut (rows 0-999, up at 100 mm/s), a dwell of ``retrieve_rows``, a return (1000 rows,
    down at 200 mm/s) and 1000 rows at rest. After each move the error follows the
    ``(rows, error_mm)`` pieces given, then 0; in the moves it is the lag of each
    (0.02 mm in the cut, -0.3 mm in the return: well outside the settling band)."""
    return_start = 1000 + retrieve_rows
    rows = return_start + 2000
    trace = _trace(rows)
    phase, ref_v, error = (trace.column(n) for n in ("phase", "ref_velocity_mm_s", "error_mm"))
    phase[:1000], ref_v[:999], error[:1000] = CUT, 100.0, 0.02
    phase[1000:return_start] = DWELL
    phase[return_start:return_start + 1000] = RETURN
    ref_v[return_start:return_start + 999] = -200.0
    error[return_start:return_start + 1000] = -0.3
    phase[return_start + 1000:] = STEP_IDLE
    for start, pieces in ((1000, top_error), (return_start + 1000, bottom_error)):
        for length, value in pieces:
            error[start:start + length] = value
            start += length
    return trace


def test_overshoot_and_settling_are_measured_up_to_the_next_move() -> None:
    # Top: 50 µm past the target for 50 ms, 20 µm past until 120 ms, then inside the band;
    # the return starts 300 ms after the cut ended, its 0.3 mm lag must not count.
    # Bottom: 30 µm past (below) the target for 40 ms, then settled.
    trace = _stroke([(50, -0.05), (70, -0.02), (10, 0.004)], [(40, 0.03)])
    figures = stroke_end_metrics(trace)
    assert figures["overshoot_top_mm"] == pytest.approx(0.05)
    assert figures["settling_top_s"] == pytest.approx(0.120)
    assert figures["overshoot_bottom_mm"] == pytest.approx(0.03)
    assert figures["settling_bottom_s"] == pytest.approx(0.040)


def test_an_error_short_of_the_target_is_no_overshoot() -> None:
    trace = _stroke([(30, 0.015)], [(30, -0.015)])  # still behind the target, each way
    figures = stroke_end_metrics(trace)
    assert figures["overshoot_top_mm"] == 0.0 and figures["overshoot_bottom_mm"] == 0.0
    assert figures["settling_top_s"] == pytest.approx(0.030)
    assert figures["settling_bottom_s"] == pytest.approx(0.030)


def test_inside_the_band_from_the_end_is_settled_at_once() -> None:
    inside = SETTLING_BAND_MM * 0.9
    figures = stroke_end_metrics(_stroke([(100, -inside)], [(100, inside)]))
    assert figures["settling_top_s"] == 0.0 and figures["settling_bottom_s"] == 0.0
    assert figures["overshoot_top_mm"] == pytest.approx(inside)


def test_not_settled_when_the_next_move_starts_is_nan_not_the_window() -> None:
    # Outside the band through the whole 100 ms dwell: the return starts before it settles.
    trace = _stroke([(100, -0.02)], [], retrieve_rows=100)
    figures = stroke_end_metrics(trace)
    assert math.isnan(figures["settling_top_s"])
    assert figures["overshoot_top_mm"] == pytest.approx(0.02)
    assert figures["settling_bottom_s"] == 0.0


def test_a_feed_hold_inside_the_cut_does_not_end_it() -> None:
    trace = _stroke([(60, -0.04)], [])
    phase, ref_v, error = (trace.column(n) for n in ("phase", "ref_velocity_mm_s", "error_mm"))
    phase[400:500], ref_v[400:500], error[400:500] = STEP_PAUSED, 0.0, 0.5
    figures = stroke_end_metrics(trace)
    assert figures["overshoot_top_mm"] == pytest.approx(0.04)
    assert figures["settling_top_s"] == pytest.approx(0.060)


def test_no_such_move_gives_nan() -> None:
    figures = stroke_end_metrics(_trace(100))
    assert all(math.isnan(value) for value in figures.values())


def test_the_three_cut_speed_ripples() -> None:
    # 2 s of cut at 100 mm/s: the true ram carries a 100 Hz ring of ±2 mm/s (two whole periods
    # in every 20 ms window, so the 20 ms means do not see it) and steps by 1 mm/s halfway;
    # the encoder velocity is flat but for one sample of 100.8 mm/s.
    rows = 2000
    trace = _trace(rows)
    t = trace.column("t_s")
    trace.column("phase")[:] = CUT
    trace.column("ref_velocity_mm_s")[:] = 100.0
    trace.column("cutting_force_n")[:] = 80e3
    step = np.where(np.arange(rows) < rows // 2, 100.0, 101.0)
    ring = 2.0 * np.sin(2 * np.pi * 100.0 * t)
    trace.column("ram_velocity_mm_s")[:] = step + ring
    encoder = trace.column("velocity_mm_s")
    encoder[:] = 100.0
    encoder[700] = 100.8
    summary = stroke_summary(trace)

    ram = step + ring
    assert summary["cut_speed_ripple_ram_pct"] == pytest.approx(np.ptp(ram) / ram.mean() * 100)
    assert summary["cut_speed_ripple_ram_pct"] > 4.0  # the ring and the step
    assert summary["cut_speed_ripple_pct"] == summary["cut_speed_ripple_ram_pct"]
    assert summary["cut_speed_ripple_encoder_pct"] == pytest.approx(
        0.8 / (100.0 + 0.8 / rows) * 100)
    assert summary["cut_speed_ripple_20ms_pct"] == pytest.approx(1.0 / 100.5 * 100, rel=1e-6)


def test_window_means_keep_whole_windows_inside_each_run() -> None:
    values = np.arange(12, dtype=float)
    mask = np.array([1, 1, 1, 1, 1, 0, 1, 1, 1, 1, 0, 1], dtype=bool)
    np.testing.assert_allclose(window_means(values, mask, 2), [0.5, 2.5, 6.5, 8.5])
    assert window_means(values, mask, 0).size == 0
