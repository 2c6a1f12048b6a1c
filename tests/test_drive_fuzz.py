"""Random frames at the drive: it never raises, and changes state only when a frame says so.

Besides the hypothesis tests (few frames, shrunk on failure), a seeded flood of 100,000 frames
of every kind (odd DLCs, remote, error, extended, FD, absurd timestamps) at a running pair of
drives checks that both keep their heartbeat and still answer SDO.
"""

from __future__ import annotations

import math
import random
import struct
import uuid
from collections.abc import Sequence
from typing import Final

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
from drive_emulator.config import lift_drive_config, main_drive_config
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
    """Any frame: standard or extended ID, 0-8 data bytes (FD: up to 64), a DLC that may
    disagree with them, remote, error or FD."""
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
    fd = not remote and draw(st.integers(0, 9)) == 0
    if fd and draw(st.booleans()):
        data = draw(st.binary(min_size=9, max_size=64))
    dlc = draw(st.integers(0, 15)) if draw(st.integers(0, 9)) == 0 else len(data)
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                       is_remote_frame=remote, is_error_frame=error, is_fd=fd,
                       data=b"" if remote else data, dlc=dlc, check=False)


def _plain(msg: can.Message) -> bool:
    """A classical 11-bit data frame: the only kind a drive answers."""
    return not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd)


def _is_nmt_command(msg: can.Message, nodes: tuple[int, ...] = (NODE,)) -> bool:
    return (msg.arbitration_id == NMT_ID and _plain(msg) and len(msg.data) == 2
            and msg.data[0] in NMT_NEXT and msg.data[1] in (BROADCAST_NODE_ID, *nodes))


def _may_command_the_drive(msg: can.Message, nmt: NmtState, block_transfer: bool = False
                           ) -> bool:
    """An SDO download (expedited, segmented or block: any SDO frame inside a block transfer
    may be a segment), or an RPDO while operational: could legitimately change the state."""
    if not _plain(msg):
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
            plain = _plain(msg)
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
    if len(request) != 8:  # the abort names what index and sub-index bytes it carried
        assert len(answers) == 1 and answers[0][0] == 0x80
        assert answers[0][1:4] == request[1:4].ljust(3, b"\0")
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
            if _plain(msg) and msg.arbitration_id in (SYNC_COB_ID, SDO_RX_ID):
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


# ----------------------------------------------------------------------- seeded flood
FLOOD_FRAMES: Final = 100_000
FLOOD_FRAMES_PER_PERIOD: Final = 50
FLOOD_SEED: Final = 13
PERIOD_NS: Final = 1_000_000
HEARTBEAT_MS: Final = 10
DEVICE_TYPE: Final = 0x0002_0192  # 0x1000 of a CiA 402 servo drive (the EDS)
ABSURD_TIMESTAMPS_S: Final = (math.nan, math.inf, -math.inf, 1e300, -1e300, -1.0, 0.0)
FD_DATA_BYTES: Final = (*range(9), 12, 16, 20, 24, 32, 48, 64)
# Objects whose legitimate writes silence a drive or its heartbeat (SYNC COB-ID, heartbeat,
# error behaviour, store/restore): a flood that must leave both talking does not write them.
SILENCING_OBJECTS: Final = frozenset({0x1005, 0x1010, 0x1011, 0x1016, 0x1017, 0x1029})


def node_ids(node: int) -> list[int]:
    """The COB-IDs a drive with node-ID ``node`` sends or takes."""
    codes = (FunctionCode.EMCY, FunctionCode.TPDO1, FunctionCode.RPDO1, FunctionCode.TPDO2,
             FunctionCode.RPDO2, FunctionCode.TPDO3, FunctionCode.RPDO3, FunctionCode.TPDO4,
             FunctionCode.RPDO4, FunctionCode.SDO_TX, FunctionCode.SDO_RX,
             FunctionCode.HEARTBEAT)
    return [cob_id(code, node) for code in codes]


def random_frame(rng: random.Random, ids: Sequence[int],
                 sdo_objects: Sequence[tuple[int, int]] = ()) -> can.Message:
    """One frame of any kind, most of them at ``ids``.

    Some are SDO-shaped (8 bytes naming one of ``sdo_objects``) so that the SDO server's
    transfers get past their first check; any may have a DLC that disagrees with its data,
    be remote, error, extended or FD, and carry an absurd timestamp.
    """
    draw = rng.random()
    extended = draw < 0.1
    if extended:
        arbitration_id = rng.getrandbits(29)
    elif draw < 0.7:
        arbitration_id = rng.choice(ids)
    else:
        arbitration_id = rng.getrandbits(11)
    fd = rng.random() < 0.05
    remote = not fd and rng.random() < 0.05
    error = rng.random() < 0.03
    if remote:
        data = b""
    elif sdo_objects and rng.random() < 0.3:
        index, subindex = rng.choice(sdo_objects)
        data = struct.pack("<BHB", rng.getrandbits(8), index, subindex) + rng.randbytes(4)
    else:
        data = rng.randbytes(rng.choice(FD_DATA_BYTES) if fd else rng.randint(0, 8))
    dlc = rng.randint(0, 15) if rng.random() < 0.1 else len(data)
    timestamp_s = rng.choice(ABSURD_TIMESTAMPS_S) if rng.random() < 0.2 else rng.random()
    return can.Message(timestamp=timestamp_s, arbitration_id=arbitration_id,
                       is_extended_id=extended, is_remote_frame=remote, is_error_frame=error,
                       is_fd=fd, dlc=dlc, data=data, check=False)


def silences_a_drive(msg: can.Message, nodes: tuple[int, ...]) -> bool:
    """A frame a drive must obey by falling silent: an NMT command to it, or an SDO request
    naming an object of ``SILENCING_OBJECTS``."""
    if _is_nmt_command(msg, nodes):
        return True
    sdo_ids = {cob_id(FunctionCode.SDO_RX, node) for node in nodes}
    return (_plain(msg) and msg.arbitration_id in sdo_ids and len(msg.data) >= 3
            and int.from_bytes(msg.data[1:3], "little") in SILENCING_OBJECTS)


def _sdo_upload(master: LockstepBus, drives: Sequence[ServoDrive], index: int
                ) -> dict[int, bytes]:
    """Ask every drive for ``index``:0; the answer of each, by node-ID."""
    for drive in drives:
        master.send(can.Message(arbitration_id=cob_id(FunctionCode.SDO_RX, drive.node_id),
                                data=struct.pack("<BHB", SdoClientCommand.INITIATE_UPLOAD << 5,
                                                 index, 0) + bytes(4), is_extended_id=False))
    for drive in drives:
        drive.service()
    answers: dict[int, bytes] = {}
    while (msg := master.recv(0.0)) is not None:
        for drive in drives:
            if msg.arbitration_id == cob_id(FunctionCode.SDO_TX, drive.node_id):
                answers[drive.node_id] = bytes(msg.data)
    return answers


def test_a_flood_of_random_frames_leaves_a_running_pair_of_drives_talking() -> None:
    """100,000 frames of every kind at two operational drives under SYNC: no exception, each
    sends its heartbeat on time all along and answers an SDO read of 0x1000 after it."""
    channel = f"flood-{uuid.uuid4().hex}"
    master = LockstepBus(channel=channel)
    buses = [LockstepBus(channel=channel) for _ in range(2)]
    clock = master.clock
    try:
        drives = [ServoDrive(buses[0], clock, main_drive_config(node_id=1)),
                  ServoDrive(buses[1], clock, lift_drive_config(node_id=2))]
        nodes = tuple(drive.node_id for drive in drives)
        heartbeat_ids = {cob_id(FunctionCode.HEARTBEAT, node): node for node in nodes}
        for drive in drives:  # as a master would: heartbeat on, then NMT start
            command = SdoClientCommand.INITIATE_DOWNLOAD << 5 | 0x0B  # expedited, 2 bytes
            master.send(can.Message(
                arbitration_id=cob_id(FunctionCode.SDO_RX, drive.node_id), is_extended_id=False,
                data=struct.pack("<BHBHH", command, 0x1017, 0, HEARTBEAT_MS, 0)))
            drive.service()
        master.send(can.Message(arbitration_id=NMT_ID, is_extended_id=False,
                                data=bytes([NmtCommand.START, BROADCAST_NODE_ID])))
        for drive in drives:
            drive.service()
            assert drive.nmt_state is NmtState.OPERATIONAL
        while master.recv(0.0) is not None:
            pass
        rng = random.Random(FLOOD_SEED)
        ids = [NMT_ID, SYNC_COB_ID, cob_id(FunctionCode.HEARTBEAT, 0x7F),
               *(cob_id_ for node in nodes for cob_id_ in node_ids(node))]
        sdo_objects = sorted(drives[0].store.values)
        last_heartbeat_ns = dict.fromkeys(nodes, clock.now_ns())
        heartbeats = dict.fromkeys(nodes, 0)
        frames_sent = periods = 0
        allowed_gap_ns = HEARTBEAT_MS * 1_000_000 + PERIOD_NS
        while frames_sent < FLOOD_FRAMES:
            clock.advance_ns(PERIOD_NS)
            periods += 1
            for _ in range(FLOOD_FRAMES_PER_PERIOD):
                msg = random_frame(rng, ids, sdo_objects)
                if not silences_a_drive(msg, nodes):
                    master.send(msg)
                    frames_sent += 1
            master.send(can.Message(arbitration_id=SYNC_COB_ID, is_extended_id=False))
            for drive in drives:
                drive.service()
            now_ns = clock.now_ns()
            while (out := master.recv(0.0)) is not None:
                node = heartbeat_ids.get(out.arbitration_id)
                if node is not None:
                    heartbeats[node] += 1
                    last_heartbeat_ns[node] = now_ns
            for node in nodes:
                assert now_ns - last_heartbeat_ns[node] <= allowed_gap_ns, (
                    f"node {node} sent no heartbeat for {now_ns - last_heartbeat_ns[node]} ns "
                    f"after {frames_sent} frames")
        assert frames_sent >= FLOOD_FRAMES
        for node in nodes:
            assert heartbeats[node] >= periods // HEARTBEAT_MS - 1
        answers = _sdo_upload(master, drives, 0x1000)
        expected = struct.pack("<BHBI", 0x43, 0x1000, 0, DEVICE_TYPE)
        assert answers == dict.fromkeys(nodes, expected)
    finally:
        master.shutdown()
        for bus in buses:
            bus.shutdown()
