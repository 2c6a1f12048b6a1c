"""Continuous (S1) torque–speed envelope beside the peak one, and I²t on the S1 torque."""

from __future__ import annotations

import dataclasses
import math

import pytest

from dbc import load_machine
from drive_emulator.config import main_drive_config
from drive_emulator.plant import AxisModel, lift_axis_params, main_axis_params
from drive_emulator.plant import kernel as kn

RPM = math.pi / 30.0


def test_s1_envelope_is_the_rated_torque_then_14_kw() -> None:
    motor = main_axis_params().motor
    assert motor.rated_power_w == 14_000.0  # P: the 14 kW main servo
    assert motor.rated_speed_rad_s == pytest.approx(14_000.0 / 75.0)  # 1783 rpm
    assert motor.continuous_torque_nm(0.0) == motor.rated_torque_nm == 75.0
    assert motor.continuous_torque_nm(-1500.0 * RPM) == 75.0
    assert motor.continuous_torque_nm(3000.0 * RPM) == pytest.approx(44.56, abs=0.01)
    for rpm in (0.0, 1000.0, 1783.0, 1784.0, 2400.0, 3000.0):
        speed = rpm * RPM
        s1 = motor.continuous_torque_nm(speed)
        assert s1 <= motor.torque_limit_nm(speed)  # beside, and under, the peak envelope
        assert s1 * speed <= 14_000.0 + 1e-9
        assert kn.continuous_torque_nm(speed, motor.rated_torque_nm, motor.rated_speed_rad_s,
                                       motor.rated_power_w) == s1


def test_0x6076_is_the_rated_torque_of_the_s1_envelope() -> None:
    config = main_drive_config()
    s1_nm = config.axis.motor.continuous_torque_nm(0.0)
    assert config.object_values()[(0x6076, 0)] == config.rated_torque_mnm == round(s1_nm * 1000)
    assert load_machine().axis("main").scaling.rated_torque_mnm == config.rated_torque_mnm


def test_i2t_is_filtered_on_the_s1_torque_above_the_rated_speed() -> None:
    # a fast thermal model, so that I²t follows (T/T_S1(ω))² within a few ms
    params = main_axis_params()
    params = dataclasses.replace(
        params, motor=dataclasses.replace(params.motor, thermal_time_constant_s=1e-3))
    r = params.screw_ratio_m_rad
    for speed_rad_s in (100.0, 250.0):
        model = AxisModel(params, position_m=0.3)
        torque_nm = 40.0
        model.set_state(motor_angle_rad=model.motor_angle_rad, motor_speed_rad_s=-speed_rad_s,
                        position_m=0.3, velocity_m_s=-speed_rad_s * r,
                        motor_torque_nm=-torque_nm)
        model.advance(-torque_nm, 0.01)
        s1 = params.motor.continuous_torque_nm(model.motor_speed_rad_s)
        assert model.i2t_load == pytest.approx((torque_nm / s1) ** 2, rel=0.03)
    assert s1 < 60.0  # 250 rad/s is past the rated speed: a rated-torque I²t would be 0.28
    assert model.i2t_load > 1.5 * (torque_nm / params.motor.rated_torque_nm) ** 2


def test_lift_s1_is_4_kw_and_no_rated_power_keeps_the_rated_torque() -> None:
    motor = lift_axis_params().motor
    assert motor.rated_speed_rad_s * motor.rated_torque_nm == pytest.approx(4_000.0)  # P
    flat = dataclasses.replace(motor, rated_power_w=0.0)
    assert math.isinf(flat.rated_speed_rad_s)
    assert flat.continuous_torque_nm(3000.0 * RPM) == flat.rated_torque_nm
