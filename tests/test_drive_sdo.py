"""The SDO server frame by frame: transfers, every abort code, the error history."""

from __future__ import annotations

import struct
from collections.abc import Iterator

import pytest
from drive_rig import DriveRig


@pytest.fixture
def rig(channel: str) -> Iterator[DriveRig]:
    world = DriveRig(channel)
    yield world
    world.close()


def _request(command: int, index: int, subindex: int, data: bytes = b"") -> bytes:
    return struct.pack("<BHB", command, index, subindex) + data.ljust(4, b"\0")


def _abort(index: int, subindex: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, subindex, code)


def test_expedited_upload_of_the_device_type(rig: DriveRig) -> None:
    assert rig.sdo(_request(0x40, 0x1000, 0)) == bytes.fromhex("4300100092010200")


def test_expedited_download_answers_with_the_index(rig: DriveRig) -> None:
    assert rig.sdo(_request(0x2B, 0x1017, 0, b"\x32\x00")) == bytes.fromhex("6017100000000000")
    assert rig.read(0x1017) == 50


def test_expedited_download_without_size_takes_the_objects_size(rig: DriveRig) -> None:
    assert rig.sdo(_request(0x22, 0x6060, 0, b"\x09\xff\xff\xff"))[0] == 0x60
    assert rig.read(0x6060) == 9


def test_segmented_upload_of_the_device_name(rig: DriveRig) -> None:
    first = rig.sdo(_request(0x40, 0x1008, 0))
    assert first[:4] == bytes.fromhex("41081000")
    size = struct.unpack_from("<I", first, 4)[0]
    name, toggle = b"", 0
    while True:
        segment = rig.sdo(bytes([0x60 | (toggle << 4)]) + bytes(7))
        assert (segment[0] >> 4) & 1 == toggle
        name += segment[1 : 8 - ((segment[0] >> 1) & 7)]
        toggle ^= 1
        if segment[0] & 1:
            break
    assert len(name) == size and name == b"BROACH-SD servo drive"


def test_segmented_download_of_a_32_bit_object(rig: DriveRig) -> None:
    assert rig.sdo(_request(0x21, 0x6085, 0, struct.pack("<I", 4)))[:4] == bytes.fromhex(
        "60856000")
    answer = rig.sdo(bytes([0x00 | (3 << 1) | 1]) + struct.pack("<I", 300_000_000) + bytes(3))
    assert answer == bytes.fromhex("2000000000000000")
    assert rig.read(0x6085) == 300_000_000


@pytest.mark.parametrize(
    ("request_bytes", "expected"),
    [
        (_request(0x40, 0x1234, 0), _abort(0x1234, 0, 0x06020000)),  # object missing
        (_request(0x40, 0x1018, 9), _abort(0x1018, 9, 0x06090011)),  # sub-index missing
        (_request(0x2B, 0x6041, 0, b"\x01\x00"), _abort(0x6041, 0, 0x06010002)),  # read-only
        (_request(0x40, 0x2103, 0), _abort(0x2103, 0, 0x06010001)),  # write-only
        (_request(0x2F, 0x605A, 0, b"\x09"), _abort(0x605A, 0, 0x06070013)),  # too short
        (_request(0x23, 0x6060, 0, b"\x09\0\0\0"), _abort(0x6060, 0, 0x06070012)),  # too long
        (_request(0x2B, 0x605A, 0, b"\x09\x00"), _abort(0x605A, 0, 0x06090031)),  # too high
        (_request(0x2B, 0x605A, 0, b"\xff\xff"), _abort(0x605A, 0, 0x06090032)),  # too low
        (_request(0x2F, 0x6060, 0, b"\x01"), _abort(0x6060, 0, 0x06090030)),  # mode 1 no
        (_request(0x2F, 0x1003, 0, b"\x03"), _abort(0x1003, 0, 0x06090030)),  # only 0 clears
        (_request(0x2F, 0x1600, 0, b"\x01"), _abort(0x1600, 0, 0x08000022)),  # PDO valid
        (_request(0xE0, 0x1000, 0), _abort(0x1000, 0, 0x05040001)),  # unknown command
        (_request(0xA0, 0x1000, 0), _abort(0x1000, 0, 0x05040001)),  # block upload
        (bytes([0x60]) + bytes(7), _abort(0, 0, 0x05040001)),  # segment, no transfer
        (_request(0x21, 0x6085, 0, struct.pack("<I", 8)), _abort(0x6085, 0, 0x06070012)),
    ],
)
def test_abort_codes(rig: DriveRig, request_bytes: bytes, expected: bytes) -> None:
    assert rig.sdo(request_bytes) == expected


def test_short_frame_is_answered_with_a_length_abort(rig: DriveRig) -> None:
    assert rig.sdo(bytes([0x40, 0x00, 0x10])) == _abort(0, 0, 0x06070010)


def test_toggle_bit_error_aborts_the_upload(rig: DriveRig) -> None:
    rig.sdo(_request(0x40, 0x1008, 0))
    assert rig.sdo(bytes([0x70]) + bytes(7)) == _abort(0x1008, 0, 0x05030000)
    assert not rig.drive.sdo.busy


def test_segmented_transfer_left_hanging_times_out(rig: DriveRig) -> None:
    rig.sdo(_request(0x40, 0x1008, 0))
    assert rig.of(0x581, rig.step(999, sync=False)) == []
    frames = rig.step(2, sync=False)
    assert rig.of(0x581, frames) == [_abort(0x1008, 0, 0x05040000)]
    assert rig.sdo(bytes([0x60]) + bytes(7)) == _abort(0x1008, 0, 0x05040001)


def test_client_abort_ends_the_transfer_without_an_answer(rig: DriveRig) -> None:
    rig.sdo(_request(0x40, 0x1008, 0))
    rig.send(0x601, _abort(0x1008, 0, 0x05040000))
    assert rig.service() == []
    assert not rig.drive.sdo.busy


def test_error_history_newest_first_and_cleared_by_writing_zero(rig: DriveRig) -> None:
    for code in (0x8611, 0x2310, 0x8400):
        rig.drive.raise_fault(code, "test")
        rig.drive.clear_fault()
    assert rig.read(0x1003, 0) == 3
    assert [rig.read(0x1003, sub) for sub in (1, 2, 3, 4)] == [0x8400, 0x2310, 0x8611, 0]
    rig.write_ok(0x1003, 0, 0, 1)
    assert rig.read(0x1003, 0) == 0 and rig.read(0x1003, 1) == 0


def test_history_keeps_the_newest_eight(rig: DriveRig) -> None:
    for code in range(0xFF10, 0xFF1A):
        rig.drive.raise_fault(code, "test")
        rig.drive.clear_fault()
    assert rig.read(0x1003, 0) == 8
    assert rig.read(0x1003, 1) == 0xFF19 and rig.read(0x1003, 8) == 0xFF12


def test_write_only_counter_reset_clears_the_diagnostics(rig: DriveRig) -> None:
    rig.send(0x123, b"\x01")  # another node's traffic: the acceptance filter refuses it
    rig.send(0x200 + rig.node, bytes(6))  # its own RPDO1, but pre-operational: ignored
    rig.service()
    assert rig.read(0x2101) == 1
    rig.write_ok(0x2103, 0, 1, 1)
    assert rig.read(0x2101) == 0
