"""PDO mapping and communication parameters over SDO, and every transmission type."""

from __future__ import annotations

import itertools
import struct
from collections.abc import Iterator

import pytest
from drive_rig import DriveRig

from dbc.cia402 import CMD_SHUTDOWN, PowerState


@pytest.fixture
def rig(channel: str) -> Iterator[DriveRig]:
    world = DriveRig(channel)
    yield world
    world.close()


def _abort_code(answer: bytes) -> int:
    assert answer[0] == 0x80, answer.hex()
    return int(struct.unpack_from("<I", answer, 4)[0])


def _remap_tpdo1(rig: DriveRig, entries: list[int], cob_id: int = 0x181) -> None:
    rig.write_ok(0x1800, 1, 0x8000_0000 | cob_id, 4)
    rig.write_ok(0x1A00, 0, 0, 1)
    for sub, entry in enumerate(entries, start=1):
        rig.write_ok(0x1A00, sub, entry, 4)
    rig.write_ok(0x1A00, 0, len(entries), 1)
    rig.write_ok(0x1800, 1, cob_id, 4)


def test_tpdo_remapped_by_the_cia_301_procedure(rig: DriveRig) -> None:
    _remap_tpdo1(rig, [0x60410010, 0x60610008, 0x606C0020])
    rig.nmt(0x01)
    data = rig.of(0x181, rig.step())[0]
    assert len(data) == 7
    statusword, mode, velocity = struct.unpack("<Hbi", data)
    assert statusword & 0x4F == 0x40 and mode == 10 and velocity == 0


def test_mapping_is_refused_while_the_pdo_is_valid(rig: DriveRig) -> None:
    assert _abort_code(rig.write(0x1A00, 0, 0, 1)) == 0x08000022
    assert _abort_code(rig.write(0x1A00, 1, 0x60410010, 4)) == 0x08000022
    assert _abort_code(rig.write(0x1800, 6, 3, 1)) == 0x08000022


def test_entries_need_count_zero_first(rig: DriveRig) -> None:
    rig.write_ok(0x1800, 1, 0x8000_0181, 4)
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
    rig.write_ok(0x1800, 1, 0x8000_0181, 4)
    rig.write_ok(0x1A00, 0, 0, 1)
    answer = rig.write(0x1A00, 1, entry, 4)
    if code:
        assert _abort_code(answer) == code
    else:
        assert answer[0] == 0x60


def test_rpdo_cannot_map_a_read_only_object(rig: DriveRig) -> None:
    rig.write_ok(0x1400, 1, 0x8000_0201, 4)
    rig.write_ok(0x1600, 0, 0, 1)
    assert _abort_code(rig.write(0x1600, 1, 0x60410010, 4)) == 0x06040041


def test_more_than_64_bits_is_refused_with_0x06040042(rig: DriveRig) -> None:
    rig.write_ok(0x1800, 1, 0x8000_0181, 4)
    rig.write_ok(0x1A00, 0, 0, 1)
    for sub in (1, 2, 3):
        rig.write_ok(0x1A00, sub, 0x60640020, 4)
    assert _abort_code(rig.write(0x1A00, 0, 3, 1)) == 0x06040042
    rig.write_ok(0x1A00, 0, 2, 1)


def test_cob_id_cannot_change_while_valid_or_take_a_restricted_id(rig: DriveRig) -> None:
    assert _abort_code(rig.write(0x1800, 1, 0x191, 4)) == 0x06090030
    rig.write_ok(0x1800, 1, 0x8000_0181, 4)
    assert _abort_code(rig.write(0x1800, 1, 0x701, 4)) == 0x06090030
    rig.write_ok(0x1800, 1, 0x191, 4)
    rig.nmt(0x01)
    assert rig.of(0x191, rig.step()) and rig.of(0x181) == []


def test_transmission_type_every_nth_sync(rig: DriveRig) -> None:
    rig.write_ok(0x1800, 2, 4, 1)
    rig.nmt(0x01)
    new = rig.step(12)
    stamps = [round(m.timestamp * 1e3) for m in new if m.arbitration_id == 0x181]
    assert stamps == [4, 8, 12]
    assert _abort_code(rig.write(0x1800, 2, 241, 1)) == 0x06090030


def test_sync_start_value_waits_for_the_sync_counter(rig: DriveRig) -> None:
    rig.write_ok(0x1800, 1, 0x8000_0181, 4)
    rig.write_ok(0x1800, 6, 3, 1)
    rig.write_ok(0x1800, 2, 2, 1)
    rig.write_ok(0x1800, 1, 0x181, 4)
    rig.nmt(0x01)
    sent = []
    for counter in range(1, 9):
        rig.clock.advance_ns(1_000_000)
        rig.send(0x080, bytes([counter]))
        if rig.of(0x181, rig.service()):
            sent.append(counter)
    assert sent == [4, 6, 8]


def test_event_driven_tpdo_with_inhibit_time_and_event_timer(rig: DriveRig) -> None:
    rig.write_ok(0x1801, 1, 0x8000_0281, 4)
    rig.write_ok(0x1801, 2, 255, 1)
    rig.write_ok(0x1801, 3, 50, 2)  # 5 ms inhibit
    rig.write_ok(0x1801, 5, 20, 2)  # 20 ms event timer
    rig.write_ok(0x1801, 1, 0x281, 4)
    rig.nmt(0x01)
    new = rig.step(60, sync=False)
    stamps = [round(m.timestamp * 1e3) for m in new if m.arbitration_id == 0x281]
    assert stamps == [1, 21, 41]  # nothing changes: the event timer only
    rig.write_ok(0x60FE, 1, 1 << 16, 4)  # clamp valve: 0x60FD bit 16 follows 150 ms later
    new = rig.step(200, sync=False)
    stamps = [round(m.timestamp * 1e3) for m in new if m.arbitration_id == 0x281]
    assert 210 in stamps and 201 in stamps and 230 in stamps  # sensor closed at 210 ms


def test_inhibit_time_spaces_changing_data(rig: DriveRig) -> None:
    rig.write_ok(0x1800, 1, 0x8000_0181, 4)
    rig.write_ok(0x1800, 2, 254, 1)
    rig.write_ok(0x1800, 3, 30, 2)  # 3 ms
    rig.write_ok(0x1800, 1, 0x181, 4)
    rig.enable(9, cycles=0)
    rig.step(100, rpdo=rig.rpdo3(0x0F, 1_000_000))
    stamps = [m.timestamp for m in rig.frames if m.arbitration_id == 0x181]
    gaps = [round((b - a) * 1e3) for a, b in itertools.pairwise(stamps)]
    assert gaps and min(gaps) >= 3


def test_event_rpdo_is_applied_on_reception_sync_rpdo_on_the_sync(rig: DriveRig) -> None:
    rig.nmt(0x01)
    rig.send(*rig.rpdo1(CMD_SHUTDOWN))
    rig.service()
    assert rig.state() is PowerState.SWITCH_ON_DISABLED
    rig.send(0x080)
    rig.service()
    assert rig.state() is PowerState.READY_TO_SWITCH_ON
    rig.send(0x501, struct.pack("<I", 1 << 16))
    rig.service()
    assert rig.read(0x60FE, 1) == 1 << 16 | 1  # valve on, brake set by the drive


def test_rpdo_remapped_to_event_driven_with_the_mode(rig: DriveRig) -> None:
    rig.write_ok(0x1400, 1, 0x8000_0201, 4)
    rig.write_ok(0x1400, 2, 255, 1)
    rig.write_ok(0x1600, 0, 0, 1)
    rig.write_ok(0x1600, 1, 0x60400010, 4)
    rig.write_ok(0x1600, 2, 0x60600008, 4)
    rig.write_ok(0x1600, 0, 2, 1)
    rig.write_ok(0x1400, 1, 0x201, 4)
    rig.nmt(0x01)
    rig.send(0x201, struct.pack("<Hb", CMD_SHUTDOWN, 9))
    rig.service()
    assert rig.state() is PowerState.READY_TO_SWITCH_ON
    rig.step()
    assert rig.read(0x6061) == 9
