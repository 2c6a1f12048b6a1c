"""NMT slave, heartbeat producer and consumer, SYNC and RPDO watchdogs, EMCY, frame by frame."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest
from drive_rig import DriveRig

from dbc.cia402 import CMD_ENABLE_OPERATION, CMD_FAULT_RESET, PowerState
from drive_emulator.nmt import NmtState


@pytest.fixture
def rig(channel: str) -> Iterator[DriveRig]:
    world = DriveRig(channel)
    yield world
    world.close()


def test_boot_up_message_is_0x701_with_one_zero_byte(rig: DriveRig) -> None:
    assert [(m.arbitration_id, bytes(m.data)) for m in rig.frames] == [(0x701, b"\x00")]
    assert rig.nmt_state() is NmtState.PRE_OPERATIONAL
    assert rig.state() is PowerState.SWITCH_ON_DISABLED


def test_heartbeat_every_100_ms_carries_the_nmt_state(rig: DriveRig) -> None:
    rig.step(100, sync=False)
    assert rig.of(0x701) == [b"\x00", b"\x7f"]
    rig.nmt(0x01)
    rig.step(100, sync=False)
    assert rig.of(0x701)[-1] == b"\x05"
    rig.nmt(0x02)
    rig.step(100, sync=False)
    assert rig.of(0x701)[-1] == b"\x04"
    beats = [m.timestamp for m in rig.frames if m.arbitration_id == 0x701][1:]
    assert [round(b - a, 6) for a, b in itertools.pairwise(beats)] == [0.1, 0.1]


def test_heartbeat_period_follows_0x1017(rig: DriveRig) -> None:
    rig.write_ok(0x1017, 0, 20, 2)
    new = rig.step(100, sync=False)
    assert len(rig.of(0x701, new)) == 5
    rig.write_ok(0x1017, 0, 0, 2)
    assert rig.of(0x701, rig.step(300, sync=False)) == []


def test_pdos_only_in_operational(rig: DriveRig) -> None:
    assert rig.of(0x181, rig.step(5)) == []
    rig.nmt(0x01)
    assert len(rig.of(0x181, rig.step(5))) == 5
    rig.nmt(0x80)
    assert rig.of(0x181, rig.step(5)) == []
    rig.send(*rig.rpdo1(0x06))
    rig.step()
    assert rig.state() is PowerState.SWITCH_ON_DISABLED  # RPDO ignored


def test_sdo_is_not_answered_in_stopped_and_nmt_still_is(rig: DriveRig) -> None:
    rig.nmt(0x02)
    rig.send(0x601, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
    assert rig.service() == []
    rig.nmt(0x80)
    assert rig.read(0x1000) == 0x00020192


def test_nmt_for_another_node_is_ignored_and_broadcast_is_obeyed(rig: DriveRig) -> None:
    rig.nmt(0x01, node=5)
    assert rig.nmt_state() is NmtState.PRE_OPERATIONAL
    rig.nmt(0x01, node=0)
    assert rig.nmt_state() is NmtState.OPERATIONAL


def test_reset_node_restores_every_object_and_the_power_state(rig: DriveRig) -> None:
    rig.write_ok(0x6085, 0, 123_456, 4)
    rig.write_ok(0x1017, 0, 50, 2)
    rig.enable(10)
    frames = rig.nmt(0x81)
    assert rig.of(0x701, frames) == [b"\x00"]
    assert rig.read(0x6085) == 400_000_000
    assert rig.read(0x1017) == 100
    assert rig.state() is PowerState.SWITCH_ON_DISABLED
    assert rig.nmt_state() is NmtState.PRE_OPERATIONAL
    assert rig.braked()


def test_reset_communication_restores_only_the_communication_objects(rig: DriveRig) -> None:
    rig.write_ok(0x6085, 0, 123_456, 4)
    rig.write_ok(0x1017, 0, 50, 2)
    frames = rig.nmt(0x82)
    assert rig.of(0x701, frames) == [b"\x00"]
    assert rig.read(0x1017) == 100
    assert rig.read(0x6085) == 123_456


def _enabled_with_master(rig: DriveRig) -> None:
    rig.master_heartbeat_ms = 100
    rig.enable(10, cycles=200)
    rig.step(10, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))


def test_master_heartbeat_loss_sends_emcy_8130_and_brakes(rig: DriveRig) -> None:
    _enabled_with_master(rig)
    rig.master_heartbeat_ms = 0
    frames = rig.step(400, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))
    assert rig.of(0x81, frames) == [bytes([0x30, 0x81, 0x11, 0, 0, 0, 0, 0])]
    assert rig.state() is PowerState.FAULT
    assert rig.braked()
    assert rig.read(0x603F) == 0x8130
    assert rig.read(0x1001) == 0x11
    assert rig.read(0x1003, 0) == 1 and rig.read(0x1003, 1) == 0x8130


def test_fault_reset_is_refused_until_the_master_heartbeat_is_back(rig: DriveRig) -> None:
    _enabled_with_master(rig)
    rig.master_heartbeat_ms = 0
    rig.step(400)
    rig.write_ok(0x6040, 0, CMD_FAULT_RESET, 2)
    assert rig.state() is PowerState.FAULT
    rig.write_ok(0x6040, 0, 0, 2)
    rig.send(0x77F, b"\x05")
    rig.step()
    rig.write_ok(0x6040, 0, CMD_FAULT_RESET, 2)
    assert rig.state() is PowerState.SWITCH_ON_DISABLED
    assert rig.emcy()[-1] == (0x0000, 0x00)
    assert rig.read(0x603F) == 0 and rig.read(0x1001) == 0


def test_sync_loss_sends_emcy_8700_and_stops_with_the_quick_stop_ramp(rig: DriveRig) -> None:
    rig.enable(9)
    rig.step(300, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 2_000_000))
    assert rig.drive.model.velocity_m_s > 0.009
    frames = rig.step(2, sync=False)
    assert rig.emcy(frames) == []
    frames = rig.step(2, sync=False)
    assert rig.emcy(frames) == [(0x8700, 0x11)]
    assert rig.state() is PowerState.FAULT_REACTION_ACTIVE
    rig.step(100, sync=False)
    assert rig.state() is PowerState.FAULT
    assert abs(rig.drive.model.velocity_m_s) < 1e-4
    assert rig.braked()


def test_rpdo_deadline_from_the_event_timer_sends_emcy_8250(rig: DriveRig) -> None:
    rig.write_ok(0x1400, 5, 20, 2)
    rig.enable(10)
    frames = rig.step(15)
    assert rig.emcy(frames) == []  # not armed before the first RPDO
    rig.step(5, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))
    frames = rig.step(30)
    assert rig.emcy(frames) == [(0x8250, 0x11)]
    assert rig.state() in (PowerState.FAULT_REACTION_ACTIVE, PowerState.FAULT)


def test_abort_connection_option_quick_stop_keeps_the_error_a_warning(rig: DriveRig) -> None:
    rig.write_ok(0x6007, 0, 3, 2)
    rig.master_heartbeat_ms = 100
    rig.enable(10, cycles=150)
    rig.master_heartbeat_ms = 0
    rig.step(400)
    assert rig.state() is PowerState.SWITCH_ON_DISABLED  # quick stop, completed
    assert rig.emcy()[-1] == (0x8130, 0x11)
    rig.send(0x77F, b"\x05")
    rig.step()
    assert rig.emcy()[-1] == (0x0000, 0x00)


def test_short_rpdo_gets_emcy_8210_and_is_not_applied(rig: DriveRig) -> None:
    rig.nmt(0x01)
    rig.send(0x201, b"\x06")
    frames = rig.step()
    assert rig.emcy(frames) == [(0x8210, 0x11)]
    assert rig.state() is PowerState.SWITCH_ON_DISABLED
    rig.send(*rig.rpdo1(0x06))
    frames = rig.step()
    assert rig.emcy(frames) == [(0x0000, 0x00)]
    assert rig.state() is PowerState.READY_TO_SWITCH_ON


def test_emcy_cob_id_follows_0x1014_and_bit_31_silences_it(rig: DriveRig) -> None:
    rig.write_ok(0x1014, 0, 0x8000_0081, 4)
    rig.drive.raise_fault(0x8611, "test")
    assert rig.emcy(rig.service()) == []
    assert rig.read(0x603F) == 0x8611
