"""PDO mapping and communication parameters over SDO, and every transmission type."""

from __future__ import annotations

import itertools
import struct
from collections.abc import Iterator

import pytest
from drive_rig import DriveRig

from dbc.cia301 import (
    COB_ID_INVALID,
    SYNC_COB_ID,
    FunctionCode,
    NmtCommand,
    SdoAbortCode,
    cob_id,
    pdo_cob_id,
)
from dbc.cia402 import CMD_SHUTDOWN, PowerState

TPDO1_1 = cob_id(FunctionCode.TPDO1, 1)
TPDO2_1 = cob_id(FunctionCode.TPDO2, 1)
TPDO3_1 = cob_id(FunctionCode.TPDO3, 1)


@pytest.fixture
def rig(channel: str) -> Iterator[DriveRig]:
    world = DriveRig(channel)
    yield world
    world.close()


def _abort_code(answer: bytes) -> int:
    assert answer[0] == 0x80, answer.hex()
    return int(struct.unpack_from("<I", answer, 4)[0])


def test_factory_pdos_are_the_cia_402_predefined_set_and_event_driven(rig: DriveRig) -> None:
    def mapping(index: int) -> list[int]:
        return [rig.read(index, sub) for sub in range(1, rig.read(index, 0) + 1)]

    assert [mapping(0x1600 + n) for n in range(4)] == [
        [0x60400010], [0x60400010, 0x607A0020], [0x60400010, 0x60FF0020],
        [0x60400010, 0x60710010]]
    assert [mapping(0x1A00 + n) for n in range(3)] == [
        [0x60410010], [0x60410010, 0x60640020], [0x60410010, 0x606C0020]]
    assert [rig.read(0x1400 + n, 1) for n in range(4)] == [
        pdo_cob_id(False, number, 1) for number in (1, 2, 3, 4)]
    assert [rig.read(0x1800 + n, 1) for n in range(3)] == [
        TPDO1_1, COB_ID_INVALID | TPDO2_1, COB_ID_INVALID | TPDO3_1]
    types = [rig.read(0x1400 + n, 2) for n in range(4)] + [rig.read(0x1800 + n, 2)
                                                            for n in range(3)]
    assert types == [255] * 7
    rig.nmt(NmtCommand.START)
    rig.step(5)
    assert len(rig.of(TPDO1_1)) == 1  # event-driven: the statusword once, not on every SYNC
    assert rig.of(TPDO2_1) == rig.of(TPDO3_1) == []


def test_configured_like_the_firmware_the_tpdos_follow_the_machine_description(
        rig: DriveRig) -> None:
    rig.configure()
    rig.nmt(NmtCommand.START)
    frames = rig.step(100)
    assert [len(data) for data in rig.of(TPDO1_1, frames)] == [8] * 100  # every SYNC
    assert [len(data) for data in rig.of(TPDO2_1, frames)] == [8] * 10  # every 10th
    assert [len(data) for data in rig.of(TPDO3_1, frames)] == [8]  # every 100th


def test_tpdo_remapped_by_the_cia_301_procedure(rig: DriveRig) -> None:
    rig.map_pdo(True, 1, [0x60410010, 0x60610008, 0x606C0020])
    rig.nmt(NmtCommand.START)
    data = rig.of(TPDO1_1, rig.step())[0]
    assert len(data) == 7
    statusword, mode, velocity = struct.unpack("<Hbi", data)
    assert statusword & 0x4F == 0x40 and mode == 10 and velocity == 0


def test_mapping_is_refused_while_the_pdo_is_valid(rig: DriveRig) -> None:
    assert _abort_code(rig.write(0x1A00, 0, 0, 1)) == 0x08000022
    assert _abort_code(rig.write(0x1A00, 1, 0x60410010, 4)) == 0x08000022
    assert _abort_code(rig.write(0x1800, 6, 3, 1)) == 0x08000022


def test_entries_need_count_zero_first(rig: DriveRig) -> None:
    rig.write_ok(0x1800, 1, COB_ID_INVALID | TPDO1_1, 4)
    assert _abort_code(rig.write(0x1A00, 1, 0x60410010, 4)) == 0x08000022


@pytest.mark.parametrize(
    ("entry", "code"),
    [
        (0x12340010, 0x06040041),  # no such object
        (0x60850020, 0x06040041),  # not mappable
        (0x60410020, 0x06040041),  # wrong length
        (0x60400010, 0x06040041 - 0x06040041),  # 0x6040 is readable (rww): accepted
    ],
)
def test_tpdo_entries_are_checked(rig: DriveRig, entry: int, code: int) -> None:
    rig.write_ok(0x1800, 1, COB_ID_INVALID | TPDO1_1, 4)
    rig.write_ok(0x1A00, 0, 0, 1)
    answer = rig.write(0x1A00, 1, entry, 4)
    if code:
        assert _abort_code(answer) == code
    else:
        assert answer[0] == 0x60


def test_rpdo_cannot_map_a_read_only_object(rig: DriveRig) -> None:
    rig.write_ok(0x1400, 1, COB_ID_INVALID | cob_id(FunctionCode.RPDO1, 1), 4)
    rig.write_ok(0x1600, 0, 0, 1)
    assert _abort_code(rig.write(0x1600, 1, 0x60410010, 4)) == 0x06040041


def test_more_than_64_bits_is_refused_with_0x06040042(rig: DriveRig) -> None:
    rig.write_ok(0x1800, 1, COB_ID_INVALID | TPDO1_1, 4)
    rig.write_ok(0x1A00, 0, 0, 1)
    for sub in (1, 2, 3):
        rig.write_ok(0x1A00, sub, 0x60640020, 4)
    assert _abort_code(rig.write(0x1A00, 0, 3, 1)) == 0x06040042
    rig.write_ok(0x1A00, 0, 2, 1)


def test_cob_id_cannot_change_while_valid_or_take_a_restricted_id(rig: DriveRig) -> None:
    assert _abort_code(rig.write(0x1800, 1, 0x191, 4)) == 0x06090030
    rig.write_ok(0x1800, 1, COB_ID_INVALID | TPDO1_1, 4)
    assert _abort_code(rig.write(0x1800, 1, cob_id(FunctionCode.HEARTBEAT, 1), 4)) == 0x06090030
    rig.write_ok(0x1800, 1, 0x191, 4)
    rig.nmt(NmtCommand.START)
    assert rig.of(0x191, rig.step()) and rig.of(TPDO1_1) == []


def test_transmission_type_every_nth_sync(rig: DriveRig) -> None:
    rig.write_ok(0x1800, 2, 4, 1)
    rig.nmt(NmtCommand.START)
    new = rig.step(12)
    stamps = [round(m.timestamp * 1e3) for m in new if m.arbitration_id == TPDO1_1]
    assert stamps == [4, 8, 12]
    assert _abort_code(rig.write(0x1800, 2, 241, 1)) == 0x06090030


def test_sync_start_value_waits_for_the_sync_counter(rig: DriveRig) -> None:
    rig.write_ok(0x1006, 0, 0, 4)  # 0x1019 changes only while the cycle period is 0
    rig.write_ok(0x1019, 0, 8, 1)  # SYNC carries a counter 1..8
    rig.write_ok(0x1800, 1, COB_ID_INVALID | TPDO1_1, 4)
    rig.write_ok(0x1800, 6, 3, 1)
    rig.write_ok(0x1800, 2, 2, 1)
    rig.write_ok(0x1800, 1, TPDO1_1, 4)
    rig.nmt(NmtCommand.START)
    sent = []
    for counter in range(1, 9):
        rig.clock.advance_ns(1_000_000)
        rig.send(SYNC_COB_ID, bytes([counter]))
        if rig.of(TPDO1_1, rig.service()):
            sent.append(counter)
    assert sent == [4, 6, 8]


def test_sync_counter_overflow_changes_only_while_the_cycle_period_is_zero(
        rig: DriveRig) -> None:
    rig.configure()
    assert rig.read(0x1006) == 1000 and rig.read(0x1019) == 0
    assert _abort_code(rig.write(0x1019, 0, 8, 1)) == SdoAbortCode.STATE
    rig.write_ok(0x1006, 0, 0, 4)
    assert _abort_code(rig.write(0x1019, 0, 1, 1)) == SdoAbortCode.VALUE_RANGE  # reserved
    assert _abort_code(rig.write(0x1019, 0, 241, 1)) == SdoAbortCode.VALUE_HIGH
    rig.write_ok(0x1019, 0, 240, 1)
    rig.write_ok(0x1006, 0, 1000, 4)
    assert rig.read(0x1019) == 240


@pytest.mark.parametrize(("overflow", "sync", "accepted"), [
    (0, b"", True),
    (0, b"\x01", False),  # a counter the drive was not told about
    (4, b"\x01", True),
    (4, b"", False),  # the counter is missing
    (4, b"\x01\x02", False),
])
def test_sync_length_follows_the_counter_overflow_value(
        rig: DriveRig, overflow: int, sync: bytes, accepted: bool) -> None:
    rig.configure()
    rig.write_ok(0x1006, 0, 0, 4)
    rig.write_ok(0x1019, 0, overflow, 1)
    rig.nmt(NmtCommand.START)
    rig.clock.advance_ns(1_000_000)
    rig.send(SYNC_COB_ID, sync)
    frames = rig.service()
    assert bool(rig.of(TPDO1_1, frames)) is accepted  # TPDO1 is synchronous (type 1)
    assert (0x8240 in [code for code, _ in rig.emcy(frames)]) is not accepted


def test_event_driven_tpdo_with_inhibit_time_and_event_timer(rig: DriveRig) -> None:
    rig.configure()  # TPDO2: velocity actual, digital inputs
    rig.write_ok(0x1801, 1, COB_ID_INVALID | TPDO2_1, 4)
    rig.write_ok(0x1801, 2, 255, 1)
    rig.write_ok(0x1801, 3, 50, 2)  # 5 ms inhibit
    rig.write_ok(0x1801, 5, 20, 2)  # 20 ms event timer
    rig.write_ok(0x1801, 1, TPDO2_1, 4)
    rig.nmt(NmtCommand.START)
    new = rig.step(60, sync=False)
    stamps = [round(m.timestamp * 1e3) for m in new if m.arbitration_id == TPDO2_1]
    assert stamps == [1, 21, 41]  # nothing changes: the event timer only
    rig.write_ok(0x60FE, 1, 1 << 16, 4)  # clamp valve: 0x60FD bit 16 follows 150 ms later
    new = rig.step(200, sync=False)
    stamps = [round(m.timestamp * 1e3) for m in new if m.arbitration_id == TPDO2_1]
    assert 210 in stamps and 201 in stamps and 230 in stamps  # sensor closed at 210 ms


def test_inhibit_time_spaces_changing_data(rig: DriveRig) -> None:
    rig.configure()  # TPDO1: statusword, position actual, torque actual
    rig.write_ok(0x1800, 1, COB_ID_INVALID | TPDO1_1, 4)
    rig.write_ok(0x1800, 2, 254, 1)
    rig.write_ok(0x1800, 3, 30, 2)  # 3 ms
    rig.write_ok(0x1800, 1, TPDO1_1, 4)
    rig.enable(9, cycles=0)
    rig.step(100, rpdo=rig.rpdo3(0x0F, 1_000_000))
    stamps = [m.timestamp for m in rig.frames if m.arbitration_id == TPDO1_1]
    gaps = [round((b - a) * 1e3) for a, b in itertools.pairwise(stamps)]
    assert gaps and min(gaps) >= 3


def test_event_rpdo_is_applied_on_reception_sync_rpdo_on_the_sync(rig: DriveRig) -> None:
    rig.configure()  # RPDO1 synchronous (type 1), RPDO4 the digital outputs, event-driven
    rig.nmt(NmtCommand.START)
    rig.send(*rig.rpdo1(CMD_SHUTDOWN))
    rig.service()
    assert rig.state() is PowerState.SWITCH_ON_DISABLED
    rig.send(SYNC_COB_ID)
    rig.service()
    assert rig.state() is PowerState.READY_TO_SWITCH_ON
    rig.send(cob_id(FunctionCode.RPDO4, 1), struct.pack("<I", 1 << 16))
    rig.service()
    assert rig.read(0x60FE, 1) == 1 << 16 | 1  # valve on, brake set by the drive


def test_rpdo_remapped_to_event_driven_with_the_mode(rig: DriveRig) -> None:
    rig.configure()  # RPDO1 synchronous
    rig.map_pdo(False, 1, [0x60400010, 0x60600008], transmission_type=255)
    rig.nmt(NmtCommand.START)
    rig.send(cob_id(FunctionCode.RPDO1, 1), struct.pack("<Hb", CMD_SHUTDOWN, 9))
    rig.service()
    assert rig.state() is PowerState.READY_TO_SWITCH_ON
    rig.step()
    assert rig.read(0x6061) == 9
