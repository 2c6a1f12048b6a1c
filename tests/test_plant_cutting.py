"""Cutting force of DESIGN §5, alone and acting on the main axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_emulator.plant import (
    AxisModel,
    BroachParams,
    CuttingLoad,
    PlantParameterError,
    WorkpieceParams,
    cutting_force_n,
    main_axis_params,
    nominal_tooth_forces_n,
    tooth_forces_n,
)
from drive_emulator.plant.kernel import FloatArray

PERIOD_S = 1e-3
CUT_SPEED_M_S = 0.1


def _profile_n(load: CuttingLoad, positions_m: FloatArray, velocity_m_s: float) -> FloatArray:
    """Returns the cutting force along ``positions_m`` at a constant velocity."""
    return np.array([load.force_n(float(x), velocity_m_s) for x in positions_m])


def _dominant_hz(signal: FloatArray, sample_s: float) -> float:
    """Returns the frequency of the largest non-DC FFT bin."""
    spectrum = np.abs(np.fft.rfft(signal - signal.mean()))
    frequencies = np.fft.rfftfreq(signal.shape[0], sample_s)
    return float(frequencies[1 + int(np.argmax(spectrum[1:]))])


@dataclass
class CutTrace:
    """Per-period samples of a closed-loop run."""

    position_m: FloatArray
    velocity_m_s: FloatArray
    cutting_force_n: FloatArray
    peak_cutting_force_n: FloatArray
    torque_nm: FloatArray


def _run_speed_loop(
    model: AxisModel, duration_s: float, speed_m_s: float = CUT_SPEED_M_S, ramp_s: float = 0.2
) -> CutTrace:
    """Runs a 1 kHz PI loop on the motor speed with gravity feed-forward."""
    r = model.params.screw_ratio_m_rad
    kp_nm_s_rad, ki_nm_rad = 5.6, 210.0  # ≈ 30 Hz speed loop on J ≈ 0.03 kg·m²
    integral_nm = model.params.holding_torque_nm
    count = round(duration_s / PERIOD_S)
    samples = np.zeros((5, count))
    for i in range(count):
        reference_rad_s = speed_m_s * min(1.0, (i + 1) * PERIOD_S / ramp_s) / r
        error = reference_rad_s - model.motor_speed_rad_s
        integral_nm += ki_nm_rad * error * PERIOD_S
        torque = kp_nm_s_rad * error + integral_nm
        model.advance(torque, PERIOD_S)
        samples[:, i] = (
            model.position_m,
            model.velocity_m_s,
            model.cutting_force_n,
            model.peak_cutting_force_n,
            torque,
        )
    return CutTrace(*samples)


def test_tooth_forces_follow_kienzle() -> None:
    broach, part = BroachParams(), WorkpieceParams()
    nominal = nominal_tooth_forces_n(broach, part)
    assert nominal.shape == (60,)
    # kc(0.03 mm) = 2140 · 0.03^-0.25 = 5143 N/mm²; F = kc · 86 mm · 0.03 mm ≈ 13.27 kN
    assert nominal[0] == pytest.approx(2140.0 * 0.03**-0.25 * 86.0 * 0.03)
    assert 13.0e3 < nominal[0] < 13.5e3
    assert nominal[40] == pytest.approx(2140.0 * 0.015**-0.25 * 86.0 * 0.015)
    assert nominal[48] == pytest.approx(2140.0 * 0.005**-0.25 * 86.0 * 0.005)
    assert np.all(nominal[54:] == 0.0)
    soft = nominal_tooth_forces_n(broach, WorkpieceParams(material_factor=0.9))
    np.testing.assert_allclose(soft, 0.9 * nominal)


def test_scatter_is_seeded() -> None:
    broach, part = BroachParams(), WorkpieceParams()
    first = tooth_forces_n(broach, part, seed=7)
    assert np.array_equal(first, tooth_forces_n(broach, part, seed=7))
    assert not np.array_equal(first, tooth_forces_n(broach, part, seed=8))
    relative = first[:40] / nominal_tooth_forces_n(broach, part)[:40] - 1.0
    assert 0.01 < float(np.std(relative)) < 0.06
    assert np.array_equal(CuttingLoad(seed=3).tooth_forces_n, tooth_forces_n(broach, part, 3))


def test_force_profile_at_cutting_speed() -> None:
    load = CuttingLoad(seed=1)
    x0 = load.start_position_m
    positions = np.arange(0.0, 1.0, 1e-5)
    force = _profile_n(load, positions, CUT_SPEED_M_S)

    assert np.all(force[positions < x0] == 0.0)
    assert np.all(force[positions >= load.end_position_m] == 0.0)
    peak = float(force.max())
    assert 75e3 <= peak <= 85e3
    plateau = (positions >= x0 + 0.056) & (positions < x0 + 0.39)
    assert 70e3 < float(force[plateau].mean()) < 80e3
    assert float(force[plateau].min()) > 60e3

    # stepped ramp-in: one more tooth every pitch, each ≈ 13 kN
    steps = [load.force_n(x0 + k * 0.010 + 0.005, CUT_SPEED_M_S) for k in range(6)]
    increments = np.diff([0.0, *steps])
    assert np.all((increments > 12.5e3) & (increments < 14.5e3))
    # 5–6 roughing teeth engaged on the plateau
    depth = positions[plateau][::500, None] - x0 - 0.010 * np.arange(60)[None, :]
    engaged = np.count_nonzero((depth >= 0.0) & (depth < 0.056), axis=1)
    assert set(engaged.tolist()) == {5, 6}
    # lower semi-finishing and finishing stages, then a stepped exit
    semi = load.force_n(x0 + 0.40 + 0.056 + 0.0005, CUT_SPEED_M_S)
    finish = load.force_n(x0 + 0.48 + 0.056 + 0.0005, CUT_SPEED_M_S)
    assert 35e3 < semi < 50e3
    assert 15e3 < finish < 25e3
    exit_zone = force[(positions > x0 + 0.537) & (positions < load.end_position_m)]
    assert np.all(np.diff(exit_zone) <= 1e-9)

    # 10 Hz tooth ripple (pitch / speed) on the plateau, sampled at 1 kHz
    sampled = force[plateau][::10]
    assert _dominant_hz(sampled, 1e-5 / CUT_SPEED_M_S * 10) == pytest.approx(10.0, abs=0.4)


def test_force_only_in_cutting_direction() -> None:
    load = CuttingLoad(seed=1)
    x = load.start_position_m + 0.2
    assert load.force_n(x, 0.0) == 0.0
    assert load.force_n(x, -0.2) == 0.0
    full = load.force_n(x, CUT_SPEED_M_S)
    assert load.force_n(x, 0.5e-3) == pytest.approx(0.5 * full)
    assert load.force_n(x, 1e-3) == pytest.approx(full)


@pytest.fixture(scope="module")
def compiled_force() -> None:
    """``cutting_force_n`` compiled before the examples run (numba compiles on first call)."""
    load = CuttingLoad(seed=2)
    broach = load.broach
    cutting_force_n(0.0, CUT_SPEED_M_S, load.tooth_forces_n, broach.first_tooth_position_m,
                    broach.pitch_m, load.workpiece.length_m, broach.engage_ramp_m)


@settings(deadline=None)  # wall time per example depends on the host's load, not the law
@given(st.floats(-0.5, 1.5), st.floats(-1.0, 1.0))
def test_force_is_bounded(compiled_force: None, position_m: float, velocity_m_s: float) -> None:
    load = CuttingLoad(seed=2)
    broach = load.broach
    force = cutting_force_n(
        position_m,
        velocity_m_s,
        load.tooth_forces_n,
        broach.first_tooth_position_m,
        broach.pitch_m,
        load.workpiece.length_m,
        broach.engage_ramp_m,
    )
    assert 0.0 <= force <= 6.0 * float(load.tooth_forces_n.max())
    if velocity_m_s <= 0.0:
        assert force == 0.0


def test_closed_loop_cut_on_main_axis() -> None:
    model = AxisModel(main_axis_params(), CuttingLoad(seed=1), position_m=0.05)
    trace = _run_speed_loop(model, 8.0)
    cutting = (trace.position_m > 0.15) & (trace.position_m < 0.796)
    speed = trace.velocity_m_s[cutting]
    assert float(np.mean(speed)) == pytest.approx(CUT_SPEED_M_S, abs=1e-3)
    assert np.all(np.abs(speed - CUT_SPEED_M_S) < 0.01)
    peak = float(trace.peak_cutting_force_n.max())
    assert 75e3 <= peak <= 85e3
    plateau = (trace.position_m > 0.206) & (trace.position_m < 0.54)
    assert 70e3 < float(trace.cutting_force_n[plateau].mean()) < 80e3
    assert _dominant_hz(trace.cutting_force_n[plateau], PERIOD_S) == pytest.approx(10.0, abs=0.4)
    # ≈ 84 N·m needed against 80 kN + gravity (DESIGN §5)
    assert 75.0 < float(trace.torque_nm[plateau].max()) < 95.0
    assert np.all(trace.cutting_force_n[trace.position_m > 0.8] == 0.0)


def test_cut_converges_with_substep() -> None:
    traces = []
    for substep_s in (1e-4, 2e-5):
        model = AxisModel(main_axis_params(), CuttingLoad(seed=4), substep_s, position_m=0.13)
        traces.append(_run_speed_loop(model, 2.0))
    coarse, fine = traces
    assert float(coarse.position_m[-1]) > 0.3
    assert float(np.max(np.abs(coarse.position_m - fine.position_m))) < 1e-6
    force_error = np.abs(coarse.cutting_force_n - fine.cutting_force_n)
    assert float(np.max(force_error)) < 0.01 * float(fine.cutting_force_n.max())
    assert float(np.max(np.abs(coarse.peak_cutting_force_n - fine.peak_cutting_force_n))) < (
        0.01 * float(fine.peak_cutting_force_n.max())
    )


def test_same_seed_is_bit_identical() -> None:
    states = []
    for seed in (5, 5):
        model = AxisModel(main_axis_params(), CuttingLoad(seed=seed), position_m=0.12)
        _run_speed_loop(model, 1.0)
        states.append(model.state)
    assert states[0].tobytes() == states[1].tobytes()
    other = AxisModel(main_axis_params(), CuttingLoad(seed=6), position_m=0.12)
    _run_speed_loop(other, 1.0)
    assert other.state.tobytes() != states[0].tobytes()


def test_tool_jam_stalls_the_ram_without_chatter() -> None:
    load = CuttingLoad(seed=1)
    params = main_axis_params()
    model = AxisModel(params, load, position_m=0.25)
    r = params.screw_ratio_m_rad
    model.set_state(
        motor_angle_rad=model.motor_angle_rad,
        motor_speed_rad_s=CUT_SPEED_M_S / r,
        position_m=0.25,
        velocity_m_s=CUT_SPEED_M_S,
        motor_torque_nm=84.0,
    )
    load.extra_force_n = 400e3
    velocities = []
    for _ in range(300):
        model.advance(215.0, PERIOD_S)
        velocities.append(model.velocity_m_s)
    tail = np.array(velocities[-100:])
    # the regularised gate lets a jammed ram creep below the onset speed, smoothly
    assert np.all((tail >= 0.0) & (tail < load.broach.onset_speed_m_s))
    assert float(np.ptp(tail)) < 0.05 * load.broach.onset_speed_m_s
    # the motor creeps along at peak torque: the screw carries ≈ (215 − Tf)·η/r ≈ 229 kN
    assert model.screw_force_n == pytest.approx(213.0 * params.efficiency_driving / r, rel=0.03)
    assert model.cutting_force_n == pytest.approx(model.peak_cutting_force_n, rel=0.01)
    assert model.cutting_force_n < model.screw_force_n


def test_cutting_parameters_are_validated() -> None:
    with pytest.raises(PlantParameterError, match="seed"):
        CuttingLoad(seed=-1)
    with pytest.raises(PlantParameterError, match="extra_force_n"):
        CuttingLoad(extra_force_n=-5.0)
    with pytest.raises(PlantParameterError, match="pitch_m"):
        BroachParams(pitch_m=0.0)
    with pytest.raises(PlantParameterError, match="stage_tooth_counts"):
        BroachParams(stage_tooth_counts=(40, 8, 6))
    with pytest.raises(PlantParameterError, match="tooth_scatter"):
        WorkpieceParams(tooth_scatter=-0.1)
    with pytest.raises(PlantParameterError, match="engage_ramp_m"):
        CuttingLoad(BroachParams(engage_ramp_m=0.008), WorkpieceParams(length_m=0.005))
