"""Axis model of DESIGN §5: axial mode, holding, efficiency, envelope, stops, brake."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drive_emulator.plant import (
    AxisModel,
    AxisParams,
    CuttingLoad,
    MotorParams,
    PlantParameterError,
    lift_axis_params,
    main_axis_params,
)
from drive_emulator.plant import kernel as kn
from drive_emulator.plant.kernel import FloatArray

PERIOD_S = 1e-3
SUBSTEP_S = 1e-4


def _frictionless(params: AxisParams) -> AxisParams:
    """Returns ``params`` without motor and guide friction (screw efficiency kept)."""
    return dataclasses.replace(
        params,
        coulomb_torque_nm=0.0,
        static_torque_nm=0.0,
        viscous_nm_s_rad=0.0,
        guide_friction_coefficient=0.0,
        guide_friction_offset_n=0.0,
    )


def _moving(model: AxisModel, velocity_m_s: float, motor_torque_nm: float = 0.0) -> None:
    """Puts the axis in steady motion at its present position, spring carrying gravity."""
    r = model.params.screw_ratio_m_rad
    model.set_state(
        motor_angle_rad=model.motor_angle_rad,
        motor_speed_rad_s=velocity_m_s / r,
        position_m=model.position_m,
        velocity_m_s=velocity_m_s,
        motor_torque_nm=motor_torque_nm,
    )


def _pluck(params: AxisParams, offset_m: float, duration_s: float) -> tuple[FloatArray, float]:
    """Returns the ram deviation per substep after an initial spring offset, brake locked."""
    model = AxisModel(params, position_m=0.5)
    rest_m = model.position_m
    model.set_state(
        motor_angle_rad=model.motor_angle_rad,
        motor_speed_rad_s=0.0,
        position_m=rest_m + offset_m,
        velocity_m_s=0.0,
    )
    angle = model.motor_angle_rad
    deviation = np.empty(round(duration_s / SUBSTEP_S))
    for i in range(deviation.shape[0]):
        model.advance(0.0, SUBSTEP_S, brake_engaged=True)
        deviation[i] = model.position_m - rest_m
    assert model.motor_angle_rad == angle  # the brake never slipped
    return deviation, SUBSTEP_S


def _mode(deviation: FloatArray, sample_s: float, cycles: int) -> tuple[float, float]:
    """Returns (frequency, damping ratio) from zero crossings and the log decrement."""
    sign = np.signbit(deviation)
    index = np.nonzero(sign[1:] != sign[:-1])[0]
    crossings = (index + deviation[index] / (deviation[index] - deviation[index + 1])) * sample_s
    frequency_hz = 1.0 / (2.0 * float(np.mean(np.diff(crossings[: 2 * cycles + 1]))))
    interior = deviation[1:-1]
    peaks = (
        np.nonzero((interior > deviation[:-2]) & (interior >= deviation[2:]) & (interior > 0.0))[0]
        + 1
    )
    decrement = math.log(deviation[peaks[0]] / deviation[peaks[cycles]]) / cycles
    return frequency_hz, decrement / math.sqrt(4.0 * math.pi**2 + decrement**2)


def _run(
    model: AxisModel, torque_nm: float, duration_s: float, brake_engaged: bool = False
) -> FloatArray:
    """Advances at a constant command, returning the ram position every period."""
    positions = np.empty(round(duration_s / PERIOD_S))
    for i in range(positions.shape[0]):
        model.advance(torque_nm, PERIOD_S, brake_engaged)
        positions[i] = model.position_m
    return positions


def test_main_axis_derived_values() -> None:
    params = main_axis_params()
    assert params.screw_ratio_m_rad == pytest.approx(7.958e-4, rel=1e-4)
    assert params.moving_mass_kg == pytest.approx(936.6)
    assert params.efficiency_driving == pytest.approx(0.855)
    assert params.efficiency_backdriven == pytest.approx(0.8)
    assert params.holding_torque_nm == pytest.approx(8.55, abs=0.01)
    assert 116.0 < params.locked_mode_hz(0.44) < 117.0
    model = AxisModel(params, position_m=0.3)
    assert model.screw_force_n == pytest.approx(params.weight_n)
    assert model.velocity_m_s == 0.0
    assert model.cutting_force_n == 0.0


def test_axial_mode_frequency_and_damping() -> None:
    deviation, sample_s = _pluck(main_axis_params(), 50e-6, 0.1)
    frequency_hz, zeta = _mode(deviation, sample_s, cycles=4)
    assert 116.0 <= frequency_hz <= 120.0
    assert zeta == pytest.approx(0.03, abs=0.003)
    viscous_only, _ = _pluck(_frictionless(main_axis_params()), 50e-6, 0.1)
    assert _mode(viscous_only, sample_s, cycles=4)[1] == pytest.approx(0.02996, rel=0.02)


def test_axial_mode_with_the_motor_free() -> None:
    # held by torque inside the screw's hold band, the motor takes part: ≈ 119.3 Hz at 0.5 m
    params = _frictionless(main_axis_params())
    r = params.screw_ratio_m_rad
    torque_nm = (
        0.5 * params.weight_n * r * (1.0 / params.efficiency_driving + params.efficiency_backdriven)
    )
    model = AxisModel(params, position_m=0.5)
    angle = model.motor_angle_rad
    model.set_state(
        motor_angle_rad=angle,
        motor_speed_rad_s=0.0,
        position_m=0.5 + 50e-6,
        velocity_m_s=0.0,
        motor_torque_nm=torque_nm,
    )
    stretch = np.empty(1000)
    for i in range(stretch.shape[0]):
        model.advance(torque_nm, SUBSTEP_S)
        stretch[i] = model.position_m - r * model.motor_angle_rad + (r * angle - 0.5)
    assert model.motor_angle_rad != angle
    frequency_hz, zeta = _mode(stretch, SUBSTEP_S, cycles=4)
    assert frequency_hz == pytest.approx(params.free_mode_hz(0.5), abs=0.5)
    assert frequency_hz > params.locked_mode_hz(0.5) + 0.8
    assert zeta == pytest.approx(0.03, abs=0.003)


def test_lift_axial_mode() -> None:
    params = lift_axis_params()
    deviation, sample_s = _pluck(params, 40e-6, 0.1)
    frequency_hz, zeta = _mode(deviation, sample_s, cycles=4)
    assert frequency_hz == pytest.approx(params.locked_mode_hz(0.5), rel=0.01)
    assert 150.0 < frequency_hz < 170.0
    assert 0.03 < zeta < 0.04  # guide friction adds to the viscous 0.03 at this amplitude
    viscous_only, _ = _pluck(_frictionless(params), 40e-6, 0.1)
    assert _mode(viscous_only, sample_s, cycles=4)[1] == pytest.approx(0.03, rel=0.02)


def test_static_hold_against_gravity() -> None:
    params = main_axis_params()
    hold_nm = params.holding_torque_nm  # m·g·r/η ≈ 8.55 N·m
    model = AxisModel(params, position_m=0.5)
    model.set_state(
        motor_angle_rad=model.motor_angle_rad,
        motor_speed_rad_s=0.0,
        position_m=0.5,
        velocity_m_s=0.0,
        motor_torque_nm=hold_nm,
    )
    positions = _run(model, hold_nm, 1.0)
    assert float(np.max(np.abs(positions - 0.5))) < 1e-6
    falling = AxisModel(params, position_m=0.5)
    positions = _run(falling, 0.0, 0.3)
    assert positions[-1] < 0.5 - 1e-3
    assert falling.velocity_m_s < 0.0
    # back-driven: (J1 + m·r²·η_b)·θ'' = −(r·η_b·(m·g − Fg) − Tc) − B·θ'
    r, eta_b = params.screw_ratio_m_rad, params.efficiency_backdriven
    inertia = params.motor_side_inertia_kgm2 + params.moving_mass_kg * r**2 * eta_b
    torque = r * eta_b * (params.weight_n - params.guide_friction_n) - params.coulomb_torque_nm
    viscous = params.viscous_nm_s_rad
    expected = -torque / viscous * (1.0 - math.exp(-viscous * 0.3 / inertia))
    assert falling.motor_speed_rad_s == pytest.approx(expected, rel=0.01)


def test_driving_and_backdriven_efficiency() -> None:
    params = _frictionless(main_axis_params())
    gravity_nm = params.weight_n * params.screw_ratio_m_rad
    eta, eta_b = params.efficiency_driving, params.efficiency_backdriven
    # the screw holds anywhere between m·g·r·η_b and m·g·r/η, moves outside that band
    for torque_nm, expected in (
        (gravity_nm / eta * 1.01, "up"),
        (gravity_nm / eta * 0.99, "hold"),
        (gravity_nm * eta_b * 1.01, "hold"),
        (gravity_nm * eta_b * 0.99, "down"),
    ):
        model = AxisModel(params, position_m=0.5)
        model.set_state(
            motor_angle_rad=model.motor_angle_rad,
            motor_speed_rad_s=0.0,
            position_m=0.5,
            velocity_m_s=0.0,
            motor_torque_nm=torque_nm,
        )
        travel = _run(model, torque_nm, 0.5)[-1] - 0.5
        moved = "up" if travel > 1e-6 else "down" if travel < -1e-6 else "hold"
        assert moved == expected, (torque_nm, travel)
    # lifting at constant acceleration the motor supplies 1/η of the load's power
    model = AxisModel(params, position_m=0.5)
    _moving(model, 0.1, gravity_nm / eta)
    _run(model, gravity_nm / eta, 0.2)
    assert model.velocity_m_s == pytest.approx(0.1, rel=1e-3)
    assert model.mechanical_power_w == pytest.approx(
        model.screw_force_n * model.velocity_m_s / eta, rel=1e-3
    )


def test_torque_speed_envelope() -> None:
    motor = main_axis_params().motor
    assert motor.torque_limit_nm(0.0) == 215.0
    assert motor.torque_limit_nm(-motor.corner_speed_rad_s) == 215.0
    middle = 0.5 * (motor.corner_speed_rad_s + motor.max_speed_rad_s)
    assert motor.torque_limit_nm(middle) == pytest.approx(0.5 * (215.0 + 110.0))
    assert motor.torque_limit_nm(motor.max_speed_rad_s) == pytest.approx(110.0)
    assert motor.torque_limit_nm(motor.max_speed_rad_s * 1.001) == 0.0
    for speed in np.linspace(-400.0, 400.0, 81):
        assert kn.torque_limit_nm(
            float(speed), 215.0, motor.corner_speed_rad_s, 110.0, motor.max_speed_rad_s
        ) == motor.torque_limit_nm(float(speed))
    # the model clamps the command at its present speed (a flywheel keeps the speed constant)
    params = dataclasses.replace(main_axis_params(), motor_side_inertia_kgm2=1000.0)
    r = params.screw_ratio_m_rad
    for speed_rad_s in (-middle, 0.9 * motor.max_speed_rad_s):
        model = AxisModel(params, position_m=0.5)
        _moving(model, speed_rad_s * r)
        model.advance(1000.0, 2 * PERIOD_S)
        assert model.motor_torque_nm == pytest.approx(motor.torque_limit_nm(speed_rad_s), rel=1e-4)
    model = AxisModel(params, position_m=0.5)
    _moving(model, 1.05 * motor.max_speed_rad_s * r)
    model.advance(200.0, PERIOD_S)
    assert model.motor_torque_nm == 0.0


def test_current_loop_lag() -> None:
    tau_s = main_axis_params().motor.current_loop_tau_s
    model = AxisModel(main_axis_params(), substep_s=2e-5, position_m=0.5)
    model.advance(50.0, tau_s, brake_engaged=True)
    assert model.motor_speed_rad_s == 0.0
    assert model.motor_torque_nm == pytest.approx(50.0 * (1.0 - math.exp(-1.0)), rel=1e-12)
    assert model.motor_torque_nm / 50.0 == pytest.approx(0.632, abs=1e-3)
    coarse = AxisModel(main_axis_params(), position_m=0.5)
    coarse.advance(50.0, SUBSTEP_S, brake_engaged=True)
    assert coarse.motor_torque_nm == pytest.approx(50.0 * (1.0 - math.exp(-SUBSTEP_S / tau_s)))


def test_end_stops_stop_the_ram() -> None:
    params = main_axis_params()
    r = params.screw_ratio_m_rad
    # coasting in at return speed: the ram, and the ≈ 46 t the motor inertia weighs at the
    # ram, stop within a few mm; the motor side bounces back slower than it came
    down = AxisModel(params, position_m=0.0)
    _moving(down, -0.2)
    positions = _run(down, 0.0, 0.3)
    assert params.travel_min_m - 3e-3 < float(np.min(positions)) < params.travel_min_m
    assert 0.0 < down.motor_speed_rad_s * r < 0.2
    up = AxisModel(params, position_m=1.235)
    _moving(up, 0.2)
    positions = _run(up, 0.0, 0.3)
    assert params.travel_max_m < float(np.max(positions)) < params.travel_max_m + 3e-3
    assert -0.2 < up.motor_speed_rad_s * r < 0.0
    pushing = AxisModel(params, position_m=1.235)
    highest = float(np.max(_run(pushing, 215.0, 0.5)))
    # the motor's ≈ 1.3 kJ after a 5 mm run at peak torque; the screw, stiffest at the top
    # (docs/plant.md), passes close to half of it to the stop block
    assert highest < params.travel_max_m + 1.5e-3
    assert abs(pushing.velocity_m_s) < 1e-3


def _energy_j(model: AxisModel) -> float:
    """Returns kinetic + spring + gravity + end-stop energy of an axis without backlash."""
    params = model.params
    x = model.position_m
    stretch = params.screw_ratio_m_rad * model.motor_angle_rad - x
    penetration = max(0.0, params.travel_min_m - x, x - params.travel_max_m)
    return (
        0.5 * params.motor_side_inertia_kgm2 * model.motor_speed_rad_s**2
        + 0.5 * params.moving_mass_kg * model.velocity_m_s**2
        + 0.5 * params.stiffness_at_n_m(x) * stretch**2
        + params.weight_n * x
        + 0.5 * params.end_stop_stiffness_n_m * penetration**2
    )


@pytest.mark.parametrize("params", [main_axis_params(), lift_axis_params()], ids=["main", "lift"])
@pytest.mark.parametrize(("start_m", "velocity_m_s"), [(0.0, -0.2), (0.3, 0.0), (0.69, 0.2)])
def test_energy_never_grows_without_torque(
    params: AxisParams, start_m: float, velocity_m_s: float
) -> None:
    model = AxisModel(params, position_m=start_m)
    _moving(model, velocity_m_s)
    model.set_state(
        motor_angle_rad=model.motor_angle_rad + 30e-6 / params.screw_ratio_m_rad,
        motor_speed_rad_s=model.motor_speed_rad_s,
        position_m=start_m,
        velocity_m_s=velocity_m_s,
    )  # plucked as well
    energy = _energy_j(model)
    for _ in range(3000):
        model.advance(0.0, SUBSTEP_S)
        now = _energy_j(model)
        assert now <= energy + 1e-9 * abs(energy)
        energy = now


def test_brake_holds_gravity_and_slips_above_capacity() -> None:
    params = main_axis_params()
    held = AxisModel(params, position_m=0.5)
    angle = held.motor_angle_rad
    positions = _run(held, 0.0, 1.0, brake_engaged=True)
    assert held.motor_angle_rad == angle
    assert float(np.ptp(positions)) < 1e-9
    # breakaway upwards: brake + static friction + m·g·r/η
    breakaway_nm = (
        params.motor.brake_torque_nm + params.static_torque_nm + (params.holding_torque_nm)
    )
    for torque_nm, slips in ((breakaway_nm - 1.0, False), (breakaway_nm + 1.0, True)):
        model = AxisModel(params, position_m=0.5)
        _run(model, torque_nm, 0.3, brake_engaged=True)
        assert (model.position_m - 0.5 > 1e-5) is slips
    lift = AxisModel(lift_axis_params(), position_m=0.3)
    assert float(np.ptp(_run(lift, 0.0, 0.5, brake_engaged=True))) < 1e-9
    assert _run(lift, 0.0, 0.3)[-1] < 0.3 - 1e-3


def test_i2t_follows_squared_torque() -> None:
    motor = dataclasses.replace(main_axis_params().motor, thermal_time_constant_s=0.5)
    params = dataclasses.replace(main_axis_params(), motor=motor)
    model = AxisModel(params, position_m=0.5)
    _run(model, 75.0, 0.5, brake_engaged=True)
    assert model.i2t_load == pytest.approx(1.0 - math.exp(-1.0), rel=2e-3)
    _run(model, 80.0, 5.0, brake_engaged=True)  # the brake still holds 80 N·m
    assert model.motor_speed_rad_s == 0.0
    assert model.i2t_load == pytest.approx((80.0 / 75.0) ** 2, rel=1e-3)


def test_backlash_dead_zone() -> None:
    params = dataclasses.replace(main_axis_params(), backlash_m=20e-6)
    model = AxisModel(params, position_m=0.5)
    assert model.screw_force_n == pytest.approx(params.weight_n)
    r = params.screw_ratio_m_rad
    model.set_state(
        motor_angle_rad=(0.5 + 5e-6) / r, motor_speed_rad_s=0.0, position_m=0.5, velocity_m_s=0.0
    )
    assert model.screw_force_n == 0.0
    _run(model, 0.0, 0.05, brake_engaged=True)
    assert model.position_m < 0.5  # the ram drops through the dead zone onto the flank


def _reference_state_hex() -> str:
    """Runs a short cut from a fixed state and returns the state's bytes in hex."""
    model = AxisModel(main_axis_params(), CuttingLoad(seed=3), position_m=0.145)
    _moving(model, 0.1, 84.0)
    for i in range(30):
        model.advance(84.0 + 0.5 * i, PERIOD_S)
    return model.state.tobytes().hex()


def test_kernels_run_without_jit() -> None:
    tests_dir = Path(__file__).resolve().parent
    script = (
        f"import sys; sys.path.insert(0, {str(tests_dir)!r}); "
        "from test_plant_axis import _reference_state_hex; print(_reference_state_hex())"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    result = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    jit_state = np.frombuffer(bytes.fromhex(_reference_state_hex()))
    python_state = np.frombuffer(bytes.fromhex(result.stdout.strip()))
    assert jit_state[kn.S_X] > 0.145 + 2e-3
    np.testing.assert_array_equal(python_state, jit_state)


def test_specialised_kernel_runs_the_dispatcher_s_code() -> None:
    """The kernel called without its dispatcher (the drive's loops call it so) integrates bit
    for bit as the dispatcher's call does, through a cut with its tooth forces."""
    model = AxisModel(main_axis_params(), CuttingLoad(seed=3), position_m=0.145)
    _moving(model, 0.1, 84.0)
    state, params, teeth, extra_n = model.kernel_inputs()
    by_dispatcher, direct = state.copy(), state.copy()
    step = kn.specialised(kn.advance_kernel, (direct, params, teeth, 84.0, 10, False, extra_n))
    assert step is not kn.advance_kernel
    for i in range(30):
        kn.advance_kernel(by_dispatcher, params, teeth, 84.0 + 0.5 * i, 10, False, extra_n)
        step(direct, params, teeth, 84.0 + 0.5 * i, 10, False, extra_n)
    assert by_dispatcher[kn.S_X] > 0.145 + 2e-3
    np.testing.assert_array_equal(direct, by_dispatcher)


def test_specialised_kernel_without_jit_is_the_python_function() -> None:
    script = ("import numpy as np; from drive_emulator.plant import kernel as kn; "
              "print(kn.specialised(kn.advance_kernel, (np.zeros(1),)) is kn.advance_kernel)")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    result = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                            text=True, check=True, timeout=120)
    assert result.stdout.strip() == "True"


@pytest.mark.parametrize(
    ("field_name", "value"),
    [
        ("gear_ratio", 0.0),
        ("lead_m", -0.025),
        ("stiffness_n_m", math.nan),
        ("screw_efficiency_driving", 1.2),
        ("static_torque_nm", 1.0),
        ("backlash_m", 30e-6),
        ("travel_max_m", -0.01),
        ("motor_side_inertia_kgm2", 0.01),
        ("name", ""),
        ("encoder_increments_per_rev", 0),
    ],
)
def test_axis_parameters_name_the_bad_field(field_name: str, value: Any) -> None:
    with pytest.raises(PlantParameterError, match=field_name) as error:
        dataclasses.replace(main_axis_params(), **{field_name: value})
    assert error.value.field_name == field_name


@pytest.mark.parametrize(
    ("field_name", "value"),
    [
        ("rotor_inertia_kgm2", 0.0),
        ("peak_torque_nm", 50.0),
        ("corner_speed_rad_s", 400.0),
        ("torque_at_max_speed_nm", 300.0),
        ("current_loop_tau_s", 0.0),
        ("brake_torque_nm", -1.0),
    ],
)
def test_motor_parameters_name_the_bad_field(field_name: str, value: float) -> None:
    with pytest.raises(PlantParameterError, match=field_name):
        dataclasses.replace(main_axis_params().motor, **{field_name: value})


def test_model_arguments_are_checked() -> None:
    params = main_axis_params()
    with pytest.raises(PlantParameterError, match="substep_s"):
        AxisModel(params, substep_s=2e-4)
    with pytest.raises(PlantParameterError, match="position_m"):
        AxisModel(params, position_m=1.3)
    model = AxisModel(params)
    with pytest.raises(PlantParameterError, match="duration_s"):
        model.advance(0.0, 1.5e-4)
    with pytest.raises(PlantParameterError, match="duration_s"):
        model.advance(0.0, 0.0)
    with pytest.raises(PlantParameterError, match="torque_command_nm"):
        model.advance(math.nan, PERIOD_S)
    assert isinstance(PlantParameterError("x", "y"), ValueError)
    assert MotorParams.__dataclass_params__.frozen  # type: ignore[attr-defined]
