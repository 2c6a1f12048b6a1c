"""Screw stiffness that follows the nut (docs/plant.md): the law and the axial mode it moves."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drive_emulator.plant import AxisModel, PlantVariation, main_axis_params
from drive_emulator.plant import kernel as kn
from drive_emulator.plant.axis import pack_params
from drive_emulator.plant.kernel import FloatArray

SUBSTEP_S = 1e-4
BOTTOM_M, TOP_M = 0.0, 1.235  # the main stroke (P)
IMPULSE_M_S = 0.01  # the ram's velocity right after the impulse (m·v = the impulse)


def _impulse_response(position_m: float, duration_s: float = 1.0) -> FloatArray:
    """Ram deviation per substep after a force impulse on the ram, motor held by its brake.

    The plant alone: no drive, no loop; the impulse gives the ram ``IMPULSE_M_S`` at rest.
    """
    model = AxisModel(main_axis_params(), position_m=position_m)
    rest_m = model.position_m
    angle = model.motor_angle_rad
    model.set_state(motor_angle_rad=angle, motor_speed_rad_s=0.0, position_m=rest_m,
                    velocity_m_s=IMPULSE_M_S)
    deviation = np.empty(round(duration_s / SUBSTEP_S))
    for i in range(deviation.shape[0]):
        model.advance(0.0, SUBSTEP_S, brake_engaged=True)
        deviation[i] = model.position_m - rest_m
    assert model.motor_angle_rad == angle  # the brake held: the motor shaft is locked
    return deviation


def _peak_hz(signal: FloatArray, sample_s: float) -> float:
    """Frequency of the largest FFT peak above 20 Hz, zero padded to 0.01 Hz bins and refined
    by a parabola through the three bins around it."""
    padded = 1 << math.ceil(math.log2(100.0 / sample_s))
    spectrum = np.abs(np.fft.rfft(signal - np.mean(signal), n=padded))
    frequencies = np.fft.rfftfreq(padded, sample_s)
    band = np.nonzero(frequencies > 20.0)[0]
    i = int(band[np.argmax(spectrum[band])])
    left, centre, right = spectrum[i - 1], spectrum[i], spectrum[i + 1]
    shift = 0.5 * (left - right) / (left - 2.0 * centre + right)
    return float(frequencies[i] + shift * (frequencies[1] - frequencies[0]))


def test_stiffness_law_fixed_bearing_at_the_top() -> None:
    params = main_axis_params()
    assert params.fixed_bearing_m > TOP_M  # fixed (thrust) bearing above the stroke
    for x in (BOTTOM_M, 0.44, TOP_M):
        free_length = params.fixed_bearing_m - x
        expected = 1.0 / (1.0 / params.stiffness_n_m + free_length / params.shaft_rigidity_n)
        assert params.stiffness_at_n_m(x) == pytest.approx(expected, rel=1e-12)
    bottom, top = params.stiffness_at_n_m(BOTTOM_M), params.stiffness_at_n_m(TOP_M)
    assert 4.0e8 <= bottom < 4.2e8 and 8.2e8 < top <= 8.4e8  # DESIGN §5: 4–8e8 N/m
    stroke = np.linspace(BOTTOM_M, TOP_M, 50)
    assert np.all(np.diff([params.stiffness_at_n_m(x) for x in stroke]) > 0.0)
    assert params.locked_mode_hz(BOTTOM_M) == pytest.approx(105.0, abs=1.0)
    assert params.locked_mode_hz(TOP_M) == pytest.approx(150.0, abs=1.0)
    assert params.stiffness_at_n_m(0.44) == pytest.approx(5.0e8, rel=0.01)  # DESIGN §5, mid-cut


def test_kernel_stiffness_agrees_with_the_parameters() -> None:
    params = main_axis_params()
    packed = pack_params(params, SUBSTEP_S)
    for x in (-0.005, 0.0, 0.3, 0.8, 1.235, 1.24):
        kernel_k = kn.stiffness_n_m(x, packed[kn.P_K], packed[kn.P_INV_K],
                                    packed[kn.P_SHAFT_COMPLIANCE], packed[kn.P_FIXED_X])
        assert kernel_k == params.stiffness_at_n_m(x)
    constant = dataclasses.replace(params, shaft_rigidity_n=0.0)
    assert constant.stiffness_at_n_m(0.0) == constant.stiffness_at_n_m(1.2) == 1.0e9


@pytest.mark.parametrize("position_m", [BOTTOM_M, TOP_M], ids=["bottom", "top"])
def test_first_axial_mode_moves_with_the_nut(position_m: float) -> None:
    params = main_axis_params()
    measured_hz = _peak_hz(_impulse_response(position_m), SUBSTEP_S)
    assert measured_hz == pytest.approx(params.locked_mode_hz(position_m), abs=3.0)


def test_mode_shift_over_the_stroke_is_the_law_not_a_constant() -> None:
    bottom = _peak_hz(_impulse_response(BOTTOM_M, 0.5), SUBSTEP_S)
    top = _peak_hz(_impulse_response(TOP_M, 0.5), SUBSTEP_S)
    assert top - bottom > 40.0
    assert top / bottom == pytest.approx(
        math.sqrt(main_axis_params().stiffness_at_n_m(TOP_M)
                  / main_axis_params().stiffness_at_n_m(BOTTOM_M)), rel=0.02)


def test_screw_carries_gravity_at_every_nut_position() -> None:
    params = main_axis_params()
    for x in (BOTTOM_M, 0.6, TOP_M):
        model = AxisModel(params, position_m=x)
        assert model.screw_force_n == pytest.approx(params.weight_n, rel=1e-9)
        stretch = params.screw_ratio_m_rad * model.motor_angle_rad - x
        assert stretch == pytest.approx(params.weight_n / params.stiffness_at_n_m(x), rel=1e-6)


def test_stiffness_variation_scales_the_whole_law() -> None:
    params = main_axis_params()
    stiffer = PlantVariation(stiffness=1.2).apply(params)
    for x in (BOTTOM_M, TOP_M):
        assert stiffer.stiffness_at_n_m(x) == pytest.approx(1.2 * params.stiffness_at_n_m(x))
