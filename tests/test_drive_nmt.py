"""NMT slave, heartbeat producer and consumer, SYNC and RPDO watchdogs, EMCY, frame by frame."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest
from drive_rig import MASTER_HEARTBEAT_ID, DriveRig

from dbc.cia301 import (
    BROADCAST_NODE_ID,
    COB_ID_INVALID,
    FunctionCode,
    NmtCommand,
    NmtState,
    SdoAbortCode,
    cob_id,
)
from dbc.cia402 import CMD_ENABLE_OPERATION, CMD_FAULT_RESET, PowerState

HEARTBEAT_1 = cob_id(FunctionCode.HEARTBEAT, 1)
TPDO1_1 = cob_id(FunctionCode.TPDO1, 1)
EMCY_1 = cob_id(FunctionCode.EMCY, 1)
SDO_RX_1 = cob_id(FunctionCode.SDO_RX, 1)
BOOT_UP = bytes([NmtState.INITIALISING])


@pytest.fixture
def rig(channel: str) -> Iterator[DriveRig]:
    world = DriveRig(channel)
    yield world
    world.close()


def test_boot_up_message_is_0x701_with_one_zero_byte(rig: DriveRig) -> None:
    assert [(m.arbitration_id, bytes(m.data)) for m in rig.frames] == [(HEARTBEAT_1, BOOT_UP)]
    assert rig.nmt_state() is NmtState.PRE_OPERATIONAL
    assert rig.state() is PowerState.SWITCH_ON_DISABLED


def test_no_heartbeat_nor_watchdog_until_configured(rig: DriveRig) -> None:
    assert (rig.read(0x1017), rig.read(0x1016, 1), rig.read(0x1006)) == (0, 0, 0)
    rig.nmt(NmtCommand.START)
    rig.step(500, sync=False)
    assert rig.of(HEARTBEAT_1) == [BOOT_UP]  # the boot-up only
    assert rig.emcy() == [] and rig.nmt_state() is NmtState.OPERATIONAL


def test_heartbeat_every_100_ms_carries_the_nmt_state(rig: DriveRig) -> None:
    rig.configure()
    rig.step(100, sync=False)
    assert rig.of(HEARTBEAT_1) == [BOOT_UP, bytes([NmtState.PRE_OPERATIONAL])]
    rig.nmt(NmtCommand.START)
    rig.step(100, sync=False)
    assert rig.of(HEARTBEAT_1)[-1] == bytes([NmtState.OPERATIONAL])
    rig.nmt(NmtCommand.STOP)
    rig.step(100, sync=False)
    assert rig.of(HEARTBEAT_1)[-1] == bytes([NmtState.STOPPED])
    beats = [m.timestamp for m in rig.frames if m.arbitration_id == HEARTBEAT_1][1:]
    assert [round(b - a, 6) for a, b in itertools.pairwise(beats)] == [0.1, 0.1]


def test_heartbeat_period_follows_0x1017(rig: DriveRig) -> None:
    rig.write_ok(0x1017, 0, 20, 2)
    new = rig.step(100, sync=False)
    assert len(rig.of(HEARTBEAT_1, new)) == 5
    rig.write_ok(0x1017, 0, 0, 2)
    assert rig.of(HEARTBEAT_1, rig.step(300, sync=False)) == []


def test_pdos_only_in_operational(rig: DriveRig) -> None:
    rig.configure()  # TPDO1 on every SYNC, RPDO1 controlword + target torque
    assert rig.of(TPDO1_1, rig.step(5)) == []
    rig.nmt(NmtCommand.START)
    assert len(rig.of(TPDO1_1, rig.step(5))) == 5
    rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    assert rig.of(TPDO1_1, rig.step(5)) == []
    rig.send(*rig.rpdo1(0x06))
    rig.step()
    assert rig.state() is PowerState.SWITCH_ON_DISABLED  # RPDO ignored


def test_sdo_is_not_answered_in_stopped_and_nmt_still_is(rig: DriveRig) -> None:
    rig.nmt(NmtCommand.STOP)
    rig.send(SDO_RX_1, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
    assert rig.service() == []
    rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    assert rig.read(0x1000) == 0x00020192


def test_nmt_for_another_node_is_ignored_and_broadcast_is_obeyed(rig: DriveRig) -> None:
    rig.nmt(NmtCommand.START, node=5)
    assert rig.nmt_state() is NmtState.PRE_OPERATIONAL
    rig.nmt(NmtCommand.START, node=BROADCAST_NODE_ID)
    assert rig.nmt_state() is NmtState.OPERATIONAL


def test_reset_node_restores_every_object_and_the_power_state(rig: DriveRig) -> None:
    rig.write_ok(0x6085, 0, 123_456, 4)
    rig.write_ok(0x1017, 0, 50, 2)
    rig.enable(10)
    frames = rig.nmt(NmtCommand.RESET_NODE)
    assert rig.of(HEARTBEAT_1, frames) == [BOOT_UP]
    assert rig.read(0x6085) == 400_000_000  # the drive's power-on value for its axis
    assert rig.read(0x1017) == 0  # the factory value
    assert rig.state() is PowerState.SWITCH_ON_DISABLED
    assert rig.nmt_state() is NmtState.PRE_OPERATIONAL
    assert rig.braked()


def test_reset_communication_restores_only_the_communication_objects(rig: DriveRig) -> None:
    rig.write_ok(0x6085, 0, 123_456, 4)
    rig.write_ok(0x1017, 0, 50, 2)
    frames = rig.nmt(NmtCommand.RESET_COMMUNICATION)
    assert rig.of(HEARTBEAT_1, frames) == [BOOT_UP]
    assert rig.read(0x1017) == 0  # the factory value
    assert rig.read(0x6085) == 123_456


def _enabled_with_master(rig: DriveRig) -> None:
    """Enabled in CST, consuming the rig's heartbeat (:meth:`DriveRig.configure` first)."""
    rig.master_heartbeat_ms = 100
    rig.enable(10, cycles=200)
    rig.step(10, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))


def test_master_heartbeat_loss_sends_emcy_8130_and_brakes(rig: DriveRig) -> None:
    rig.configure()
    _enabled_with_master(rig)
    rig.master_heartbeat_ms = 0
    frames = rig.step(400, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))
    assert rig.of(EMCY_1, frames) == [bytes([0x30, 0x81, 0x11, 0, 0, 0, 0, 0])]
    assert rig.state() is PowerState.FAULT
    assert rig.braked()
    assert rig.read(0x603F) == 0x8130
    assert rig.read(0x1001) == 0x11
    assert rig.read(0x1003, 0) == 1 and rig.read(0x1003, 1) == 0x8130


def test_fault_reset_is_refused_until_the_master_heartbeat_is_back(rig: DriveRig) -> None:
    rig.configure()
    _enabled_with_master(rig)
    rig.master_heartbeat_ms = 0
    rig.step(400)
    rig.write_ok(0x6040, 0, CMD_FAULT_RESET, 2)
    assert rig.state() is PowerState.FAULT
    rig.write_ok(0x6040, 0, 0, 2)
    rig.send(MASTER_HEARTBEAT_ID, bytes([NmtState.OPERATIONAL]))
    rig.step()
    rig.write_ok(0x6040, 0, CMD_FAULT_RESET, 2)
    assert rig.state() is PowerState.SWITCH_ON_DISABLED
    assert rig.emcy()[-1] == (0x0000, 0x00)
    assert rig.read(0x603F) == 0 and rig.read(0x1001) == 0


def test_sync_loss_sends_emcy_8700_and_stops_with_the_quick_stop_ramp(rig: DriveRig) -> None:
    rig.configure()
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
    rig.configure()
    rig.write_ok(0x1400, 5, 20, 2)
    rig.enable(10)
    frames = rig.step(15)
    assert rig.emcy(frames) == []  # not armed before the first RPDO
    rig.step(5, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))
    frames = rig.step(30)
    assert rig.emcy(frames) == [(0x8250, 0x11)]
    assert rig.state() in (PowerState.FAULT_REACTION_ACTIVE, PowerState.FAULT)


def test_abort_connection_option_quick_stop_keeps_the_error_a_warning(rig: DriveRig) -> None:
    rig.configure()
    rig.write_ok(0x6007, 0, 3, 2)
    rig.master_heartbeat_ms = 100
    rig.enable(10, cycles=150)
    rig.master_heartbeat_ms = 0
    rig.step(400)
    assert rig.state() is PowerState.SWITCH_ON_DISABLED  # quick stop, completed
    assert rig.emcy()[-1] == (0x8130, 0x11)
    rig.send(MASTER_HEARTBEAT_ID, bytes([NmtState.OPERATIONAL]))
    rig.step()
    assert rig.emcy()[-1] == (0x0000, 0x00)


def test_short_rpdo_gets_emcy_8210_and_is_not_applied(rig: DriveRig) -> None:
    rig.nmt(NmtCommand.START)
    rig.send(cob_id(FunctionCode.RPDO1, 1), b"\x06")
    frames = rig.step()
    assert rig.emcy(frames) == [(0x8210, 0x11)]
    assert rig.state() is PowerState.SWITCH_ON_DISABLED
    rig.send(*rig.rpdo1(0x06))
    frames = rig.step()
    assert rig.emcy(frames) == [(0x0000, 0x00)]
    assert rig.state() is PowerState.READY_TO_SWITCH_ON


def test_emcy_cob_id_follows_0x1014_and_bit_31_silences_it(rig: DriveRig) -> None:
    rig.write_ok(0x1014, 0, COB_ID_INVALID | EMCY_1, 4)
    rig.drive.fault(0x8611, "test")
    assert rig.emcy(rig.service()) == []
    assert rig.read(0x603F) == 0x8611


# ------------------------------------------------------------- 0x1029 error behaviour
PRE_OPERATIONAL_ON_ERROR, NO_CHANGE_ON_ERROR, STOPPED_ON_ERROR = 0, 1, 2


def test_error_behaviour_defaults_to_pre_operational(rig: DriveRig) -> None:
    assert rig.read(0x1029, 0) == 1 and rig.read(0x1029, 1) == PRE_OPERATIONAL_ON_ERROR
    rig.configure(error_behaviour=None)
    _enabled_with_master(rig)
    rig.master_heartbeat_ms = 0
    frames = rig.step(400, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))
    assert rig.emcy(frames) == [(0x8130, 0x11)]
    assert rig.nmt_state() is NmtState.PRE_OPERATIONAL
    assert rig.of(TPDO1_1, rig.step(2)) == []  # the PDOs stop


def test_error_behaviour_no_change_keeps_the_pdos_going(rig: DriveRig) -> None:
    rig.configure(error_behaviour=NO_CHANGE_ON_ERROR)
    assert rig.read(0x1029, 1) == NO_CHANGE_ON_ERROR
    _enabled_with_master(rig)
    rig.master_heartbeat_ms = 0
    frames = rig.step(400, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))
    assert rig.emcy(frames) == [(0x8130, 0x11)]
    assert rig.nmt_state() is NmtState.OPERATIONAL
    assert rig.of(TPDO1_1, rig.step(2))  # the PDOs go on


@pytest.mark.parametrize(("behaviour", "expected"), [
    (PRE_OPERATIONAL_ON_ERROR, NmtState.PRE_OPERATIONAL),
    (STOPPED_ON_ERROR, NmtState.STOPPED),
])
def test_heartbeat_loss_changes_the_nmt_state_as_0x1029_says(
        rig: DriveRig, behaviour: int, expected: NmtState) -> None:
    rig.configure()
    rig.write_ok(0x1029, 1, behaviour, 1)
    _enabled_with_master(rig)
    rig.master_heartbeat_ms = 0
    frames = rig.step(400, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))
    assert rig.emcy(frames) == [(0x8130, 0x11)]  # sent before the state changes
    assert rig.nmt_state() is expected
    assert rig.state() is PowerState.FAULT  # 0x6007 still reacts
    frames = rig.step(100)
    assert rig.of(TPDO1_1, frames) == []
    assert rig.of(HEARTBEAT_1, frames) == [bytes([expected])]


def test_sync_loss_enters_pre_operational_when_0x1029_asks(rig: DriveRig) -> None:
    rig.configure()
    rig.write_ok(0x1029, 1, PRE_OPERATIONAL_ON_ERROR, 1)
    rig.enable(9)
    frames = rig.step(4, sync=False)
    assert rig.emcy(frames) == [(0x8700, 0x11)]
    assert rig.nmt_state() is NmtState.PRE_OPERATIONAL
    assert rig.read(0x1029, 1) == PRE_OPERATIONAL_ON_ERROR  # SDO still answered


def test_rpdo_deadline_stops_the_node_when_0x1029_asks(rig: DriveRig) -> None:
    rig.configure()
    rig.write_ok(0x1029, 1, STOPPED_ON_ERROR, 1)
    rig.write_ok(0x1400, 5, 20, 2)
    rig.enable(10)
    rig.step(5, rpdo=rig.rpdo1(CMD_ENABLE_OPERATION, 0))
    frames = rig.step(30)
    assert rig.emcy(frames) == [(0x8250, 0x11)]
    assert rig.nmt_state() is NmtState.STOPPED
    rig.send(SDO_RX_1, bytes([0x40, 0x29, 0x10, 1, 0, 0, 0, 0]))
    assert rig.of(cob_id(FunctionCode.SDO_TX, 1), rig.service()) == []  # stopped: SDO not answered


def test_pre_operational_on_error_applies_only_in_operational(rig: DriveRig) -> None:
    rig.configure()
    rig.write_ok(0x1029, 1, PRE_OPERATIONAL_ON_ERROR, 1)
    rig.master_heartbeat_ms = 100
    rig.step(150)
    rig.nmt(NmtCommand.STOP)
    rig.master_heartbeat_ms = 0
    rig.step(400)
    assert rig.nmt_state() is NmtState.STOPPED


def test_error_behaviour_out_of_range_is_refused(rig: DriveRig) -> None:
    answer = rig.write(0x1029, 1, 3, 1)
    assert answer[0] == 0x80 and answer[4:] == SdoAbortCode.VALUE_HIGH.to_bytes(4, "little")
