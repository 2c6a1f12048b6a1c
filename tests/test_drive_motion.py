"""CiA 402 modes, stops, brake and limits of the drive, in lockstep against its plant."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace

import pytest
from drive_rig import DriveRig

from dbc.cia301 import NmtCommand
from dbc.cia402 import (
    CMD_ENABLE_OPERATION,
    CMD_QUICK_STOP,
    CMD_SHUTDOWN,
    CW_HALT,
    SW_INTERNAL_LIMIT,
    SW_OP_MODE_12,
    SW_OP_MODE_13,
    SW_TARGET_REACHED,
    SW_WARNING,
    PowerState,
    state_from_statusword,
)
from drive_emulator.brake import Stage
from drive_emulator.config import lift_drive_config, main_drive_config

INC_PER_MM = 200_000  # main axis: 5e-9 m per increment


@pytest.fixture
def rig(channel: str) -> Iterator[DriveRig]:
    """The main drive configured like the firmware does (RPDO1 controlword + target torque)."""
    world = DriveRig(channel, replace(main_drive_config(), start_position_m=0.5))
    world.configure()
    yield world
    world.close()


def _hold_csp(rig: DriveRig, cycles: int) -> int:
    target = rig.drive.position_increments()
    rig.step(cycles, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    return target


def test_cst_applies_the_target_torque_and_limits_it_to_0x6072(rig: DriveRig) -> None:
    rig.enable(10)
    rig.step(5, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 200))
    assert rig.drive.model.motor_torque_nm == pytest.approx(15.0, rel=1e-3)
    assert rig.statusword() & (SW_OP_MODE_12 | SW_INTERNAL_LIMIT) == SW_OP_MODE_12
    rig.write_ok(0x6072, 0, 150, 2)
    rig.step(5, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 200))
    assert rig.drive.model.motor_torque_nm == pytest.approx(11.25, rel=1e-3)
    assert rig.statusword() & SW_INTERNAL_LIMIT


def test_csv_reaches_the_target_velocity(rig: DriveRig) -> None:
    rig.enable(9)
    rig.step(300, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 4_000_000))  # 20 mm/s
    assert rig.read(0x606C, signed=True) == pytest.approx(4_000_000, rel=0.01)
    assert rig.drive.model.velocity_m_s == pytest.approx(0.020, rel=0.01)


def test_csp_tracks_a_1_khz_setpoint_stream(rig: DriveRig) -> None:
    rig.enable(8, cycles=0)
    start = _hold_csp(rig, 150)
    worst_mm, previous = 0.0, start
    for k in range(2000):  # 20 mm amplitude, 1 Hz: 126 mm/s, 0.79 m/s²
        target = start + round(20 * INC_PER_MM * (1 - math.cos(2 * math.pi * k / 1000)))
        rig.step(rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
        if k > 100:  # actual at this SYNC against the setpoint latched one SYNC before
            worst_mm = max(worst_mm, abs(previous - rig.drive.position_increments()) / INC_PER_MM)
        previous = target
        assert not rig.statusword() & SW_OP_MODE_13
    assert worst_mm < 0.03
    assert rig.state() is PowerState.OPERATION_ENABLED


def test_csp_following_error_faults_with_emcy_8611_and_brakes(rig: DriveRig) -> None:
    rig.enable(8, cycles=0)
    start = _hold_csp(rig, 150)
    rig.write_ok(0x6072, 0, 300, 2)  # too weak to follow the jump
    frames = rig.step(40, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, start + 3 * INC_PER_MM))
    assert rig.emcy(frames) == [(0x8611, 0x21)]
    statusword = rig.statusword()
    assert statusword & SW_OP_MODE_13
    assert state_from_statusword(statusword) in (PowerState.FAULT_REACTION_ACTIVE,
                                                 PowerState.FAULT)
    rig.step(300)
    assert rig.state() is PowerState.FAULT
    assert rig.braked() and rig.drive.stage.stage is Stage.OFF


def test_brake_opens_only_after_the_release_delay(rig: DriveRig) -> None:
    rig.write_ok(0x6060, 0, 10, 1)
    rig.nmt(NmtCommand.START)
    rig.step(rpdo=rig.rpdo1(CMD_SHUTDOWN))
    rig.step(2, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 500))  # 37.5 N·m asked at once
    enabled_at = rig.cycles
    brake_open_at = None
    for _ in range(100):
        rig.step(rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 500))
        if not rig.braked() and brake_open_at is None:
            brake_open_at = rig.cycles
            break
        assert not rig.statusword() & SW_OP_MODE_12  # command not followed yet
        assert abs(rig.drive.model.velocity_m_s) < 1e-4
    assert brake_open_at is not None
    assert 59 <= brake_open_at - enabled_at <= 62
    assert rig.read(0x60FE, 1) & 1 == 0


def test_disable_engages_the_brake_and_holds_torque_during_the_engage_delay(rig: DriveRig
                                                                            ) -> None:
    rig.enable(8, cycles=0)
    _hold_csp(rig, 200)
    hold_nm = rig.drive.model.motor_torque_nm
    assert hold_nm > 5.0  # carrying the ram
    rig.step(rpdo=rig.rpdo2(CMD_SHUTDOWN, 0))
    rig.step()
    assert rig.read(0x60FE, 1) & 1  # brake commanded at once
    for _ in range(35):
        rig.step(rpdo=rig.rpdo2(CMD_SHUTDOWN, 0))
        assert not rig.braked()
        assert rig.drive.model.motor_torque_nm == pytest.approx(hold_nm, abs=2.0)
    rig.step(10)
    assert rig.braked() and rig.drive.stage.stage is Stage.OFF
    position = rig.drive.model.position_m
    rig.step(200)
    assert rig.drive.model.position_m == pytest.approx(position, abs=1e-6)


@pytest.mark.parametrize(("option", "end_state"), [
    (2, PowerState.SWITCH_ON_DISABLED), (6, PowerState.QUICK_STOP_ACTIVE),
    (1, PowerState.SWITCH_ON_DISABLED), (3, PowerState.SWITCH_ON_DISABLED),
])
def test_quick_stop_options(rig: DriveRig, option: int, end_state: PowerState) -> None:
    rig.write_ok(0x605A, 0, option, 2)
    rig.enable(9)
    rig.step(300, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 20_000_000))  # 100 mm/s
    speed = rig.drive.model.velocity_m_s
    rig.step(rpdo=rig.rpdo3(CMD_QUICK_STOP, 0))
    rig.step()
    assert rig.state() is PowerState.QUICK_STOP_ACTIVE
    cycles = 0
    while rig.drive.model.velocity_m_s > 5e-4 and cycles < 500:
        rig.step(rpdo=rig.rpdo3(CMD_QUICK_STOP, 0))
        cycles += 1
    deceleration = {1: 1.0, 2: 2.0, 6: 2.0}.get(option)
    if deceleration is not None:
        assert cycles / 1e3 == pytest.approx(speed / deceleration, rel=0.15)
    else:
        assert cycles < 30  # at the torque limit: about 20 ms
    rig.step(100, rpdo=rig.rpdo3(CMD_QUICK_STOP, 0))
    assert rig.state() is end_state
    if end_state is PowerState.QUICK_STOP_ACTIVE:
        assert rig.statusword() & SW_TARGET_REACHED
        rig.step(3, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 0))
        assert rig.state() is PowerState.OPERATION_ENABLED  # transition 16
    else:
        assert rig.braked()


def test_halt_stops_on_the_slow_down_ramp_and_reports_target_reached(rig: DriveRig) -> None:
    rig.enable(9)
    rig.step(300, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 10_000_000))
    rig.step(200, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION | CW_HALT, 10_000_000))
    assert abs(rig.drive.model.velocity_m_s) < 1e-4
    statusword = rig.statusword()
    assert statusword & SW_TARGET_REACHED and not statusword & SW_OP_MODE_12
    assert rig.state() is PowerState.OPERATION_ENABLED


def test_csv_stops_at_the_software_limit(rig: DriveRig) -> None:
    rig.write_ok(0x607D, 2, 110_000_000, 4, signed=True)  # 550 mm
    rig.enable(9)
    rig.step(3000, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 20_000_000))
    position = rig.drive.position_increments()
    assert 109_900_000 < position <= 110_000_000 + 20_000
    assert rig.statusword() & SW_INTERNAL_LIMIT
    rig.step(300, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, -4_000_000))
    assert rig.drive.position_increments() < position - 500_000  # away from it: allowed


def test_csp_target_beyond_the_software_limit_is_clamped(rig: DriveRig) -> None:
    rig.write_ok(0x607D, 2, 101_000_000, 4, signed=True)  # 505 mm
    rig.enable(8, cycles=0)
    start = _hold_csp(rig, 150)
    for k in range(1, 1500):  # ramp at 10 mm/s through the limit
        rig.step(rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, start + 2000 * k))
    assert rig.drive.position_increments() <= 101_000_000 + 2000
    assert rig.statusword() & SW_INTERNAL_LIMIT
    assert rig.state() is PowerState.OPERATION_ENABLED


def test_cst_push_past_the_software_limit_is_held(rig: DriveRig) -> None:
    rig.write_ok(0x607D, 2, 101_000_000, 4, signed=True)  # 505 mm
    rig.enable(10)
    rig.step(600, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 160))  # 12 N·m: up against gravity
    assert rig.drive.position_increments() < 101_000_000 + 200_000  # within 1 mm
    assert abs(rig.drive.model.velocity_m_s) < 1e-3
    assert rig.statusword() & SW_INTERNAL_LIMIT
    rig.step(100, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))  # no torque: gravity pulls down
    assert rig.drive.model.velocity_m_s < -1e-3


def test_limit_switch_stops_motion_past_it(channel: str) -> None:
    rig = DriveRig(channel, replace(main_drive_config(), start_position_m=0.002))
    try:
        rig.write_ok(0x607D, 1, 0, 4, signed=True)
        rig.write_ok(0x607D, 2, 0, 4, signed=True)  # software limits off
        rig.enable(9)
        rig.step(1500, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, -1_000_000))  # 5 mm/s down
        assert rig.read(0x60FD) & 1  # negative limit switch
        assert -0.0037 < rig.drive.model.position_m <= -0.0035
        assert rig.statusword() & SW_INTERNAL_LIMIT
    finally:
        rig.close()


def test_overspeed_faults_with_emcy_8400(rig: DriveRig) -> None:
    rig.write_ok(0x6080, 0, 200, 4)  # 200 rpm
    rig.enable(9)
    frames = rig.step(300, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 20_000_000))  # 1200 rpm
    assert (0x8400, 0x21) in rig.emcy(frames)
    assert rig.state() in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE)


def test_i2t_warning_bit(rig: DriveRig) -> None:
    rig.nmt(NmtCommand.START)
    rig.drive.model.set_i2t_load(0.95)
    rig.step()
    assert rig.statusword() & SW_WARNING
    assert rig.read(0x2100) == 95
    rig.drive.model.set_i2t_load(0.5)
    rig.step()
    assert not rig.statusword() & SW_WARNING


def test_clamp_sensor_follows_the_valve_after_150_ms(rig: DriveRig) -> None:
    rig.write_ok(0x60FE, 1, 1 << 16, 4)
    rig.step(149, sync=False)
    assert not rig.read(0x60FD) & (1 << 16)
    rig.step(2, sync=False)
    assert rig.read(0x60FD) & (1 << 16)
    rig.write_ok(0x60FE, 1, 0, 4)
    rig.step(151, sync=False)
    assert not rig.read(0x60FD) & (1 << 16)


def test_master_can_apply_the_brake_through_0x60fe(rig: DriveRig) -> None:
    rig.enable(8, cycles=0)
    _hold_csp(rig, 150)
    assert not rig.braked()
    rig.write_ok(0x60FE, 1, 1, 4)
    rig.step()
    assert rig.braked() and rig.read(0x60FE, 1) & 1
    rig.write_ok(0x60FE, 2, 1 << 16, 4)  # the master may no longer drive the brake
    rig.step()
    assert not rig.braked()


def test_lift_axis_objects_gravity_and_brake(channel: str) -> None:
    rig = DriveRig(channel, replace(lift_drive_config(), start_position_m=0.35))
    try:
        assert rig.read(0x6076) == 22_000
        assert (rig.read(0x6091, 1), rig.read(0x6091, 2)) == (1, 1)
        assert (rig.read(0x6092, 1), rig.read(0x6092, 2)) == (20_000, 1)
        assert rig.read(0x6072) == 2045
        assert rig.read(0x607D, 2, signed=True) == 35_100_000
        assert rig.read(0x1018, 2) == 0x0004_0001
        position = rig.drive.model.position_m
        rig.step(500)
        assert rig.drive.model.position_m == pytest.approx(position, abs=1e-6)  # brake holds
        rig.enable(8, cycles=0)
        start = _hold_csp(rig, 300)
        assert rig.drive.model.motor_torque_nm > 4.0  # holding 150 kg against gravity
        for k in range(1, 501):  # 10 mm up in 0.5 s
            rig.step(rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, start + 1000 * k))
        rig.step(100, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, start + 500_000))
        assert rig.drive.model.position_m == pytest.approx(0.36, abs=5e-5)
        assert rig.state() is PowerState.OPERATION_ENABLED
    finally:
        rig.close()


def test_disable_operation_stops_on_the_slow_down_ramp_before_the_brake(rig: DriveRig) -> None:
    assert rig.read(0x605C) == 1  # disable operation: slow down, then disable
    rig.enable(9)
    rig.step(300, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 10_000_000))  # 50 mm/s
    rig.step(rpdo=rig.rpdo3(0x07, 0))  # switch on: transition 5
    rig.step()
    assert rig.state() is PowerState.SWITCHED_ON
    cycles = 0
    while rig.drive.model.velocity_m_s > 5e-4 and cycles < 200:
        assert not rig.braked()
        rig.step(rpdo=rig.rpdo3(0x07, 0))
        cycles += 1
    assert cycles / 1e3 == pytest.approx(0.05 / 1.0, rel=0.2)  # 0x6084: 1 m/s²
    rig.step(100, rpdo=rig.rpdo3(0x07, 0))
    assert rig.braked() and rig.drive.stage.stage is Stage.OFF
