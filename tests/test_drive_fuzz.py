"""Random frames at the drive: it never raises, and changes state only when a frame says so."""

from __future__ import annotations

import uuid

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc.cia301 import (
    BROADCAST_NODE_ID,
    SYNC_COB_ID,
    FunctionCode,
    NmtCommand,
    NmtState,
    SdoAbortCode,
    SdoClientCommand,
    cob_id,
)
from dbc.cia402 import PowerState
from drive_emulator.config import main_drive_config
from drive_emulator.drive import ServoDrive
from transports.lockstep import LockstepBus

NODE = 1
NMT_ID = int(FunctionCode.NMT)
RPDO1_ID = cob_id(FunctionCode.RPDO1, NODE)
RPDO_IDS = tuple(cob_id(code, NODE) for code in (
    FunctionCode.RPDO1, FunctionCode.RPDO2, FunctionCode.RPDO3, FunctionCode.RPDO4))
SDO_RX_ID = cob_id(FunctionCode.SDO_RX, NODE)
SDO_TX_ID = cob_id(FunctionCode.SDO_TX, NODE)
DOWNLOADS = (SdoClientCommand.DOWNLOAD_SEGMENT, SdoClientCommand.INITIATE_DOWNLOAD,
             SdoClientCommand.BLOCK_DOWNLOAD)
NMT_NEXT: dict[int, NmtState] = {
    NmtCommand.START: NmtState.OPERATIONAL, NmtCommand.STOP: NmtState.STOPPED,
    NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL,
    NmtCommand.RESET_NODE: NmtState.PRE_OPERATIONAL,
    NmtCommand.RESET_COMMUNICATION: NmtState.PRE_OPERATIONAL}
INTERESTING_IDS = [NMT_ID, SYNC_COB_ID, cob_id(FunctionCode.EMCY, NODE),
                   cob_id(FunctionCode.TPDO1, NODE), *RPDO_IDS, SDO_TX_ID, SDO_RX_ID,
                   cob_id(FunctionCode.SDO_RX, 2), cob_id(FunctionCode.HEARTBEAT, NODE),
                   cob_id(FunctionCode.HEARTBEAT, 0x7F)]


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    """Any classical frame: standard or extended ID, DLC 0-8, data, remote or error."""
    extended = draw(st.booleans())
    if extended:
        arbitration_id = draw(st.integers(0, 0x1FFF_FFFF))
    else:
        arbitration_id = draw(st.one_of(st.sampled_from(INTERESTING_IDS),
                                        st.integers(0, 0x7FF)))
    data = draw(st.binary(min_size=0, max_size=8))
    if arbitration_id == NMT_ID and not extended and draw(st.booleans()):
        data = bytes([draw(st.sampled_from([*NMT_NEXT, 0x03, 0x7F])),
                      draw(st.sampled_from([0, NODE, 2, 0x7F]))])
    remote = draw(st.booleans()) if draw(st.integers(0, 9)) == 0 else False
    error = draw(st.booleans()) if draw(st.integers(0, 9)) == 0 else False
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                       is_remote_frame=remote, is_error_frame=error,
                       data=b"" if remote else data, dlc=len(data), check=False)


def _is_nmt_command(msg: can.Message) -> bool:
    return (msg.arbitration_id == NMT_ID and not msg.is_extended_id and not msg.is_remote_frame
            and not msg.is_error_frame and len(msg.data) == 2 and msg.data[0] in NMT_NEXT
            and msg.data[1] in (BROADCAST_NODE_ID, NODE))


def _may_command_the_drive(msg: can.Message, nmt: NmtState, block_transfer: bool = False
                           ) -> bool:
    """An SDO download (expedited, segmented or block: any SDO frame inside a block transfer
    may be a segment), or an RPDO while operational: could legitimately change the state."""
    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
        return False
    if msg.arbitration_id == SDO_RX_ID:
        return len(msg.data) == 8 and (block_transfer or msg.data[0] >> 5 in DOWNLOADS)
    return nmt is NmtState.OPERATIONAL and msg.arbitration_id in RPDO_IDS


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames(), min_size=1, max_size=25))
def test_random_frames_never_raise_nor_change_state_without_a_command(
        sequence: list[can.Message]) -> None:
    channel = f"fuzz-{uuid.uuid4().hex}"
    master = LockstepBus(channel=channel)
    bus = LockstepBus(channel=channel)
    try:
        drive = ServoDrive(bus, master.clock, main_drive_config())
        expected_nmt = drive.nmt_state
        commanded = False
        while master.recv(0.0) is not None:
            pass
        for msg in sequence:
            nmt_before = drive.nmt_state
            block_before = drive.sdo.block_transfer
            commanded = commanded or _may_command_the_drive(msg, nmt_before, block_before)
            if _is_nmt_command(msg):
                expected_nmt = NMT_NEXT[msg.data[0]]
            master.send(msg)
            drive.service()
            assert drive.nmt_state is expected_nmt
            if not commanded:
                assert drive.device.state is PowerState.SWITCH_ON_DISABLED
            answers = []
            while (out := master.recv(0.0)) is not None:
                if out.arbitration_id == SDO_TX_ID:
                    answers.append(bytes(out.data))
            plain = not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame)
            if plain and msg.arbitration_id == SDO_RX_ID and nmt_before is not (
                    NmtState.STOPPED):
                _check_sdo_answer(bytes(msg.data), answers, block_before)
            elif not (plain and msg.arbitration_id == SDO_RX_ID):
                assert answers == []
    finally:
        master.shutdown()
        bus.shutdown()


def _check_sdo_answer(request: bytes, answers: list[bytes], block_transfer: bool) -> None:
    """Malformed requests get the right abort; outside a block transfer every request but a
    client abort gets one answer (inside one, a segment may get none, a start a sub-block)."""
    if len(request) != 8:
        assert len(answers) == 1 and answers[0][0] == 0x80
        assert answers[0][4:] == SdoAbortCode.LENGTH.to_bytes(4, "little")
        return
    ccs = request[0] >> 5
    if block_transfer:
        assert len(answers) <= 127 and all(len(answer) == 8 for answer in answers)
        return
    if ccs == SdoClientCommand.ABORT:
        assert answers == []
        return
    assert len(answers) == 1
    if ccs > SdoClientCommand.BLOCK_DOWNLOAD:
        assert answers[0][0] == 0x80
        assert answers[0][4:] == SdoAbortCode.COMMAND.to_bytes(4, "little")
        assert answers[0][1:4] == request[1:4]


@settings(max_examples=60, deadline=None)
@given(st.lists(frames(), min_size=1, max_size=15))
def test_random_frames_between_syncs_keep_an_enabled_drive_running(
        sequence: list[can.Message]) -> None:
    """Frames that are neither commands nor NMT never disturb an enabled, operational drive."""
    channel = f"fuzz-{uuid.uuid4().hex}"
    master = LockstepBus(channel=channel)
    bus = LockstepBus(channel=channel)
    try:
        drive = ServoDrive(bus, master.clock, main_drive_config())
        master.send(can.Message(arbitration_id=NMT_ID, data=bytes([NmtCommand.START, NODE]),
                                is_extended_id=False))
        for command in (0x06, 0x07, 0x0F):
            master.send(can.Message(arbitration_id=RPDO1_ID, data=command.to_bytes(2, "little")
                                    + bytes(2), is_extended_id=False))
            master.clock.advance_ns(1_000_000)
            master.send(can.Message(arbitration_id=SYNC_COB_ID, is_extended_id=False))
            drive.service()
        assert drive.device.state is PowerState.OPERATION_ENABLED
        for msg in sequence:
            if _is_nmt_command(msg) or _may_command_the_drive(msg, NmtState.OPERATIONAL):
                continue
            if not msg.is_extended_id and msg.arbitration_id in (SYNC_COB_ID, SDO_RX_ID):
                continue  # SYNC and SDO are exercised above
            master.send(msg)
            master.clock.advance_ns(1_000_000)
            master.send(can.Message(arbitration_id=RPDO1_ID, data=bytes([0x0F, 0, 0, 0]),
                                    is_extended_id=False))
            master.send(can.Message(arbitration_id=SYNC_COB_ID, is_extended_id=False))
            drive.service()
            assert drive.device.state is PowerState.OPERATION_ENABLED
            assert drive.nmt_state is NmtState.OPERATIONAL
    finally:
        master.shutdown()
        bus.shutdown()
