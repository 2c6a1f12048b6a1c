"""Homing mode: methods 35/37, the limit switches (17/18) and the home switches (19-22)."""

from __future__ import annotations

from dataclasses import replace

import pytest
from drive_rig import DriveRig

from dbc.cia402 import CMD_ENABLE_OPERATION, CW_HALT, PowerState
from drive_emulator.config import DriveConfig, lift_drive_config, main_drive_config

CW_START = 1 << 4
IN_PROGRESS, NOT_STARTED, ATTAINED, COMPLETED = 0x0000, 0x0400, 0x1000, 0x1400
ERROR_MOVING, ERROR_STOPPED = 0x2000, 0x2400


def _home(channel: str, config: DriveConfig, method: int, home_offset: int = 0,
          max_ms: int = 8000, controlword: int = CMD_ENABLE_OPERATION | CW_START
          ) -> tuple[DriveRig, list[tuple[int, int]]]:
    """Run homing; the rig and the homing bits (10, 12, 13) each time they changed."""
    rig = DriveRig(channel, config)
    rig.write_ok(0x6098, 0, method, 1, signed=True)
    rig.write_ok(0x607C, 0, home_offset, 4, signed=True)
    rig.enable(6)
    rig.step(2, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION))
    changes: list[tuple[int, int]] = [(rig.cycles, rig.statusword() & 0x3400)]
    for _ in range(max_ms):
        rig.step(rpdo=rig.rpdo1(controlword))
        bits = rig.statusword() & 0x3400
        if bits != changes[-1][1]:
            changes.append((rig.cycles, bits))
        if bits in (COMPLETED, ERROR_STOPPED):
            break
    return rig, changes


@pytest.mark.parametrize("method", [35, 37])
def test_current_position_methods_home_at_once(channel: str, method: int) -> None:
    rig, changes = _home(channel, main_drive_config(), method, home_offset=1_000_000)
    try:
        assert [bits for _, bits in changes] == [NOT_STARTED, COMPLETED]
        assert changes[1][0] - changes[0][0] <= 2
        assert rig.drive.position_increments() == pytest.approx(1_000_000, abs=1000)
        assert rig.drive.homing.homed
    finally:
        rig.close()


@pytest.mark.parametrize(("method", "edge_mm"), [(21, 10.0), (22, 10.0), (17, -3.5)])
def test_main_axis_switch_methods_home_at_the_switch_edge(channel: str, method: int,
                                                          edge_mm: float) -> None:
    rig, changes = _home(channel, main_drive_config(), method, home_offset=-500)
    try:
        assert [bits for _, bits in changes] == [NOT_STARTED, IN_PROGRESS, ATTAINED, COMPLETED]
        # the position reads the home offset where the switch changed state
        home_inc = rig.drive.position_increments()
        load_mm = rig.drive.model.position_m * 1e3
        assert load_mm == pytest.approx(edge_mm, abs=0.01)
        assert home_inc - (-500) == pytest.approx((load_mm - edge_mm) * 200_000, abs=3000)
        assert rig.state() is PowerState.OPERATION_ENABLED
    finally:
        rig.close()


def test_positive_limit_switch_method_18(channel: str) -> None:
    config = replace(main_drive_config(), start_position_m=1.225)
    rig, changes = _home(channel, config, 18)
    try:
        assert changes[-1][1] == COMPLETED
        assert rig.drive.model.position_m == pytest.approx(1.2385, abs=1e-5)
        assert rig.drive.position_increments() == pytest.approx(0, abs=3000)
    finally:
        rig.close()


@pytest.mark.parametrize("method", [19, 20])
def test_lift_homes_on_its_positive_home_switch(channel: str, method: int) -> None:
    config = replace(lift_drive_config(), start_position_m=0.66)
    rig, changes = _home(channel, config, method)
    try:
        assert changes[-1][1] == COMPLETED
        assert rig.drive.model.position_m == pytest.approx(0.690, abs=1e-5)
    finally:
        rig.close()


def test_wrong_switch_method_ends_in_homing_error_at_the_limit_switch(channel: str) -> None:
    rig, changes = _home(channel, main_drive_config(), 19)  # main has a negative home switch
    try:
        assert [bits for _, bits in changes][-2:] == [ERROR_MOVING, ERROR_STOPPED]
        assert rig.drive.model.position_m > rig.drive.config.axis.travel_min_m
        assert not rig.drive.homing.homed
    finally:
        rig.close()


def test_halt_interrupts_homing(channel: str) -> None:
    rig, _ = _home(channel, main_drive_config(), 21, max_ms=200)
    try:
        rig.step(300, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION | CW_START | CW_HALT))
        assert rig.statusword() & 0x3400 == NOT_STARTED  # interrupted
        assert abs(rig.drive.model.velocity_m_s) < 1e-4
    finally:
        rig.close()


def test_unsupported_method_is_refused(channel: str) -> None:
    rig = DriveRig(channel)
    try:
        answer = rig.write(0x6098, 0, 1, 1)
        assert answer[0] == 0x80 and answer[4:] == (0x06090030).to_bytes(4, "little")
    finally:
        rig.close()
