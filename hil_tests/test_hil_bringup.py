"""Bring-up, seen only on the bus: boot, identity, configuration, NMT, CiA 402, homing."""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

import can
import pytest

from dbc import load_contract
from dbc.cia402 import PowerState, state_from_statusword
from hil_tests.rig import Rig
from tools.bench import BenchOptions
from tools.dashboard_types import DriveView

NODES = (1, 2)
CONTRACT = load_contract()
TPDO1 = {node: CONTRACT.pdo("TPDO1", node) for node in NODES}
RUNNING_STEPS = {2, 3, 4, 5, 6, 7, 8, 9}  # CTRL_STATUS: clamp .. lift_up


def _running(rig: Rig) -> bool:
    step = rig.model.step
    return step is not None and step in RUNNING_STEPS


@dataclass
class Boot:
    """What the bus showed from power-on until the machine cycle started."""

    first_frames: list[can.Message]
    drives: dict[int, DriveView]


_BOOT: dict[str, Boot] = {}


@pytest.fixture
def booted(open_rig: Callable[..., Rig]) -> Boot:
    """One bring-up per module (the realtime rig takes real time), shared by its tests."""
    if "boot" not in _BOOT:
        rig = open_rig(BenchOptions(machine_cycle=True, cycles=1))
        assert rig.run_until(_running, timeout_s=15.0), "the machine cycle never started"
        _BOOT["boot"] = Boot(list(rig.first_frames), {n: rig.drive(n) for n in NODES})
    return _BOOT["boot"]


def _frames(boot: Boot, cob_id: int) -> list[can.Message]:
    return [m for m in boot.first_frames if m.arbitration_id == cob_id]


def _index(boot: Boot, cob_id: int, data: bytes, after: int = -1) -> int:
    for i, msg in enumerate(boot.first_frames):
        if i > after and msg.arbitration_id == cob_id and bytes(msg.data) == data:
            return i
    raise AssertionError(f"no frame {cob_id:03X}#{data.hex()} on the bus")


@pytest.mark.parametrize("node", NODES)
def test_reset_communication_then_boot_up(booted: Boot, node: int) -> None:
    reset = _index(booted, 0x000, bytes([0x82, node]))
    _index(booted, 0x700 + node, b"\x00", after=reset)  # raises if no boot-up follows


@pytest.mark.parametrize("node", NODES)
def test_device_type_and_identity_are_read_and_right(booted: Boot, node: int) -> None:
    answers = {}
    for msg in _frames(booted, 0x580 + node):
        command, index, sub = struct.unpack_from("<BHB", msg.data)
        if command & 0xE0 == 0x40:  # expedited upload response
            answers[(index, sub)] = struct.unpack_from("<I", msg.data, 4)[0]
    assert answers[(0x1000, 0)] == 0x00020192
    assert answers[(0x1018, 1)] == 0x42524348


@pytest.mark.parametrize("node", NODES)
def test_every_configuration_write_is_acknowledged(booted: Boot, node: int) -> None:
    requests = [m for m in _frames(booted, 0x600 + node) if m.data[0] & 0xE0 == 0x20]
    answers = _frames(booted, 0x580 + node)
    assert requests, "no SDO download during configuration"
    assert not [m for m in answers if m.data[0] == 0x80], "an SDO transfer was aborted"
    acknowledged = {bytes(m.data[1:4]) for m in answers if m.data[0] == 0x60}
    assert {bytes(m.data[1:4]) for m in requests} <= acknowledged


@pytest.mark.parametrize("node", NODES)
def test_nmt_start_makes_the_drive_operational(booted: Boot, node: int) -> None:
    start = _index(booted, 0x000, bytes([0x01, node]))
    beats = [m.data[0] for m in _frames(booted, 0x700 + node)]
    assert 5 in beats
    first_tpdo = next(i for i, m in enumerate(booted.first_frames)
                      if m.arbitration_id == TPDO1[node].frame_id)
    assert first_tpdo > start
    assert booted.drives[node].nmt == "operational"


@pytest.mark.parametrize("node", NODES)
def test_cia402_states_are_walked_in_order_to_operation_enabled(booted: Boot, node: int) -> None:
    states = [state_from_statusword(int(TPDO1[node].decode(m.data)[0]))
              for m in _frames(booted, TPDO1[node].frame_id)]
    walked = [s for i, s in enumerate(states) if i == 0 or states[i - 1] is not s]
    assert walked[:4] == [PowerState.SWITCH_ON_DISABLED, PowerState.READY_TO_SWITCH_ON,
                          PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED]
    assert booted.drives[node].state == "operation enabled"


@pytest.mark.parametrize("node", NODES)
def test_homing_is_attained_before_the_cycle(booted: Boot, node: int) -> None:
    words = [int(TPDO1[node].decode(m.data)[0]) for m in _frames(booted, TPDO1[node].frame_id)]
    attained = [w for w in words if w & (1 << 12) and w & (1 << 10) and not w & (1 << 13)]
    assert attained, "statusword never showed homing attained (bits 12 and 10)"
    mode = "CST" if node == 1 else "CSP"
    assert booted.drives[node].mode == mode
