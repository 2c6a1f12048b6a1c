"""The SDO server frame by frame: transfers, every abort code, the error history."""

from __future__ import annotations

import struct
from collections.abc import Iterator

import pytest
from drive_rig import DriveRig

from dbc.cia301 import FunctionCode, SdoAbortCode, SdoClientCommand, cob_id
from dbc.eds import product
from drive_emulator.config import MAIN_PRODUCT_CODE
from drive_emulator.errors import DriveConfigError
from drive_emulator.sdo import SdoServer
from drive_emulator.sdo_block import BlockDownload, crc16

SDO_TX_1 = cob_id(FunctionCode.SDO_TX, 1)


@pytest.fixture
def rig(channel: str) -> Iterator[DriveRig]:
    world = DriveRig(channel)
    yield world
    world.close()


def _request(command: int, index: int, subindex: int, data: bytes = b"") -> bytes:
    return struct.pack("<BHB", command, index, subindex) + data.ljust(4, b"\0")


def _abort(index: int, subindex: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, subindex, code)


DEVICE_NAME = product(MAIN_PRODUCT_CODE).name.encode()  # 0x1008, 23 bytes: four segments
CRC = 0x04  # cc: the client computes the CRC
SIZE = 0x02  # s: the size is in bytes 4-7


def _block_upload(command: int, *data: int) -> bytes:
    """A block upload request: the sub-command (0 initiate, 1 end, 2 ack, 3 start) and bytes."""
    return bytes([SdoClientCommand.BLOCK_UPLOAD << 5 | command, *data]).ljust(8, b"\0")


def _initiate_block_upload(index: int, subindex: int, block_size: int = 127) -> bytes:
    return _request(SdoClientCommand.BLOCK_UPLOAD << 5 | CRC, index, subindex,
                    bytes([block_size, 0]))


def _initiate_block_download(index: int, subindex: int, size: int) -> bytes:
    return _request(SdoClientCommand.BLOCK_DOWNLOAD << 5 | CRC | SIZE, index, subindex,
                    struct.pack("<I", size))


def _end_block_download(unused: int, crc: int) -> bytes:
    return struct.pack("<BH", SdoClientCommand.BLOCK_DOWNLOAD << 5 | unused << 2 | 1, crc).ljust(
        8, b"\0")


def _segment(seqno: int, data: bytes, last: bool = False) -> bytes:
    return bytes([(0x80 if last else 0) | seqno]) + data.ljust(7, b"\0")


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
    assert len(name) == size and name == DEVICE_NAME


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
        (_request(0xA0, 0x1000, 0), _abort(0x1000, 0, SdoAbortCode.BLOCK_SIZE)),  # blksize 0
        (_request(0xA0, 0x1000, 0, bytes([128])), _abort(0x1000, 0, SdoAbortCode.BLOCK_SIZE)),
        (_request(0xC6, 0x6041, 0, struct.pack("<I", 2)),  # block download, read-only
         _abort(0x6041, 0, SdoAbortCode.READ_ONLY)),
        (_request(0xC6, 0x6085, 0, struct.pack("<I", 2)),  # block download, 2 of 4 bytes
         _abort(0x6085, 0, SdoAbortCode.LENGTH_LOW)),
        (_request(0xA3, 0, 0), _abort(0, 0, SdoAbortCode.COMMAND)),  # upload start, no initiate
        (_request(0xC1, 0, 0), _abort(0, 0, SdoAbortCode.COMMAND)),  # download end, no initiate
        (bytes([0x60]) + bytes(7), _abort(0, 0, 0x05040001)),  # segment, no transfer
        (_request(0x21, 0x6085, 0, struct.pack("<I", 8)), _abort(0x6085, 0, 0x06070012)),
    ],
)
def test_abort_codes(rig: DriveRig, request_bytes: bytes, expected: bytes) -> None:
    assert rig.sdo(request_bytes) == expected


@pytest.mark.parametrize(
    ("request_bytes", "index", "subindex"),
    [
        (bytes([0x40, 0x18, 0x10, 0x01, 0, 0, 0]), 0x1018, 1),  # DLC 7
        (bytes([0x40, 0x00, 0x10]), 0x1000, 0),  # no sub-index byte: 0
        (bytes([0x40, 0x18]), 0x0018, 0),  # half an index: the missing byte is 0
        (bytes([0x40]), 0, 0),
        (b"", 0, 0),
    ],
)
def test_short_frame_is_answered_with_a_length_abort_naming_its_index(
        rig: DriveRig, request_bytes: bytes, index: int, subindex: int) -> None:
    assert rig.sdo(request_bytes) == _abort(index, subindex, 0x06070010)


def test_toggle_bit_error_aborts_the_upload(rig: DriveRig) -> None:
    rig.sdo(_request(0x40, 0x1008, 0))
    assert rig.sdo(bytes([0x70]) + bytes(7)) == _abort(0x1008, 0, 0x05030000)
    assert not rig.drive.sdo.busy


def test_segmented_transfer_left_hanging_times_out(rig: DriveRig) -> None:
    rig.sdo(_request(0x40, 0x1008, 0))
    assert rig.of(SDO_TX_1, rig.step(999, sync=False)) == []
    frames = rig.step(2, sync=False)
    assert rig.of(SDO_TX_1, frames) == [_abort(0x1008, 0, 0x05040000)]
    assert rig.sdo(bytes([0x60]) + bytes(7)) == _abort(0x1008, 0, 0x05040001)


def test_client_abort_ends_the_transfer_without_an_answer(rig: DriveRig) -> None:
    rig.sdo(_request(0x40, 0x1008, 0))
    rig.send(cob_id(FunctionCode.SDO_RX, 1), _abort(0x1008, 0, 0x05040000))
    assert rig.service() == []
    assert not rig.drive.sdo.busy


def test_error_history_newest_first_and_cleared_by_writing_zero(rig: DriveRig) -> None:
    for code in (0x8611, 0x2310, 0x8400):
        rig.drive.fault(code, "test")
        rig.drive.errors.reset()
    assert rig.read(0x1003, 0) == 3
    assert [rig.read(0x1003, sub) for sub in (1, 2, 3, 4)] == [0x8400, 0x2310, 0x8611, 0]
    rig.write_ok(0x1003, 0, 0, 1)
    assert rig.read(0x1003, 0) == 0 and rig.read(0x1003, 1) == 0


def test_history_keeps_the_newest_eight(rig: DriveRig) -> None:
    for code in range(0xFF10, 0xFF1A):
        rig.drive.fault(code, "test")
        rig.drive.errors.reset()
    assert rig.read(0x1003, 0) == 8
    assert rig.read(0x1003, 1) == 0xFF19 and rig.read(0x1003, 8) == 0xFF12


def test_write_only_counter_reset_clears_the_diagnostics(rig: DriveRig) -> None:
    rig.send(0x123, b"\x01")  # another node's traffic: the acceptance filter refuses it
    rig.send(cob_id(FunctionCode.RPDO1, rig.node), bytes(6))  # pre-operational: ignored
    rig.service()
    assert rig.read(0x2101) == 1
    rig.write_ok(0x2103, 0, 1, 1)
    assert rig.read(0x2101) == 0


def test_crc_is_crc16_ccitt_with_initial_value_zero() -> None:
    assert crc16(b"123456789") == 0x31C3  # the CRC-16/XMODEM check value
    assert crc16(b"") == 0


def test_block_upload_of_the_device_name_frame_by_frame(rig: DriveRig) -> None:
    answer = rig.sdo(_initiate_block_upload(0x1008, 0))
    assert answer == bytes.fromhex("c608100017000000")  # CRC and size given: 23 bytes
    segments = rig.sdo_frames(_block_upload(3))  # start: the whole sub-block at once
    assert segments == [b"\x01BROACH-", b"\x02SD14 se", b"\x03rvo dri",
                        b"\x84ve\0\0\0\0\0"]
    end = rig.sdo(_block_upload(2, 4, 127))  # all four acknowledged
    assert end == bytes([0xC1 | 5 << 2]) + struct.pack("<H", crc16(DEVICE_NAME)) + bytes(5)
    assert rig.sdo_frames(_block_upload(1)) == []  # the client's end needs no answer
    assert not rig.drive.sdo.busy


def test_block_upload_in_sub_blocks_of_the_clients_size_with_retransmission(
        rig: DriveRig) -> None:
    assert rig.sdo(_initiate_block_upload(0x1008, 0, block_size=2))[0] == 0xC6
    assert rig.sdo_frames(_block_upload(3)) == [b"\x01BROACH-", b"\x02SD14 se"]
    # segment 2 was lost: acknowledge 1, the server goes on from the one after it
    assert rig.sdo_frames(_block_upload(2, 1, 2)) == [b"\x01SD14 se", b"\x02rvo dri"]
    assert rig.sdo_frames(_block_upload(2, 2, 2)) == [b"\x81ve\0\0\0\0\0"]
    end = rig.sdo(_block_upload(2, 1, 2))
    assert end[0] == 0xC1 | 5 << 2 and struct.unpack_from("<H", end, 1)[0] == crc16(DEVICE_NAME)


def test_block_upload_of_a_short_object_names_the_unused_bytes(rig: DriveRig) -> None:
    rig.sdo(_initiate_block_upload(0x1000, 0))
    assert rig.sdo_frames(_block_upload(3)) == [bytes.fromhex("8192010200000000")]
    end = rig.sdo(_block_upload(2, 1, 127))
    payload = bytes.fromhex("92010200")
    assert end == bytes([0xC1 | 3 << 2]) + struct.pack("<H", crc16(payload)) + bytes(5)


def test_block_download_of_the_quick_stop_deceleration_frame_by_frame(rig: DriveRig) -> None:
    answer = rig.sdo(_initiate_block_download(0x6085, 0, 4))
    assert answer == bytes.fromhex("a4856000" "7f000000")  # CRC supported, blksize 127
    value = struct.pack("<I", 300_000_000)
    ack = rig.sdo(_segment(1, value, last=True))
    assert ack == bytes.fromhex("a2017f0000000000")  # segment 1 received, blksize 127
    assert rig.drive.store.get(0x6085) != 300_000_000  # written only at the end
    assert rig.sdo(_end_block_download(3, crc16(value))) == bytes.fromhex("a100000000000000")
    assert rig.read(0x6085) == 300_000_000
    assert rig.drive.quick_stop_rad_s2() == pytest.approx(300_000_000 / rig.drive.inc_per_rad)


def test_block_download_acknowledges_each_sub_block_once_at_its_end() -> None:
    download = BlockDownload(size_bytes=20, crc=True, block_size=2)
    data = bytes(range(20))
    assert download.segment(_segment(1, data[0:7])) is None  # mid sub-block: no answer
    assert download.segment(_segment(2, data[7:14])) == bytes.fromhex("a202020000000000")
    assert download.segment(_segment(1, data[14:20], last=True)) == bytes.fromhex(
        "a201020000000000")
    assert download.ending
    assert download.end(_end_block_download(1, crc16(data))) == data


def test_block_download_asks_again_for_a_lost_segment(rig: DriveRig) -> None:
    rig.sdo(_initiate_block_download(0x6085, 0, 4))
    value = struct.pack("<I", 250_000_000)
    # segment 1 never arrived: the sub-block ends with the last segment, nothing in order
    assert rig.sdo(_segment(2, b"junk", last=True)) == bytes.fromhex("a2007f0000000000")
    assert rig.sdo(_segment(1, value, last=True)) == bytes.fromhex("a2017f0000000000")
    assert rig.sdo(_end_block_download(3, crc16(value)))[0] == 0xA1
    assert rig.read(0x6085) == 250_000_000


def test_block_download_with_a_wrong_crc_is_aborted_and_writes_nothing(rig: DriveRig) -> None:
    before = rig.read(0x6085)
    rig.sdo(_initiate_block_download(0x6085, 0, 4))
    value = struct.pack("<I", 300_000_000)
    rig.sdo(_segment(1, value, last=True))
    answer = rig.sdo(_end_block_download(3, crc16(value) ^ 0x0001))
    assert answer == _abort(0x6085, 0, SdoAbortCode.CRC)
    assert rig.read(0x6085) == before
    assert not rig.drive.sdo.busy


def test_block_download_segment_zero_is_a_sequence_error(rig: DriveRig) -> None:
    rig.sdo(_initiate_block_download(0x6085, 0, 4))
    assert rig.sdo(_segment(0, b"\x01")) == _abort(0x6085, 0, SdoAbortCode.SEQUENCE)
    assert not rig.drive.sdo.busy


def test_block_download_end_with_fewer_bytes_than_announced_is_aborted(rig: DriveRig) -> None:
    rig.sdo(_initiate_block_download(0x6085, 0, 4))
    rig.sdo(_segment(1, b"\x01\x02", last=True))
    answer = rig.sdo(_end_block_download(5, crc16(b"\x01\x02")))
    assert answer == _abort(0x6085, 0, SdoAbortCode.LENGTH)


def test_block_upload_acknowledging_more_than_was_sent_is_a_sequence_error(
        rig: DriveRig) -> None:
    rig.sdo(_initiate_block_upload(0x1008, 0))
    sent = rig.sdo_frames(_block_upload(3))
    assert rig.sdo(_block_upload(2, len(sent) + 1, 127)) == _abort(0x1008, 0,
                                                                   SdoAbortCode.SEQUENCE)
    assert not rig.drive.sdo.busy


@pytest.mark.parametrize(("request_bytes", "code"), [
    (_block_upload(2, 3, 0), SdoAbortCode.BLOCK_SIZE),  # next sub-blocks of 0 segments
    (_block_upload(3), SdoAbortCode.COMMAND),  # started twice
    (_block_upload(1), SdoAbortCode.COMMAND),  # ended before the data was acknowledged
])
def test_block_upload_protocol_errors_are_aborted(rig: DriveRig, request_bytes: bytes,
                                                  code: SdoAbortCode) -> None:
    rig.sdo(_initiate_block_upload(0x1008, 0))
    rig.sdo_frames(_block_upload(3))
    assert rig.sdo(request_bytes) == _abort(0x1008, 0, code)


def test_client_abort_inside_a_sub_block_ends_the_block_download(rig: DriveRig) -> None:
    rig.sdo(_initiate_block_download(0x6085, 0, 4))
    assert rig.sdo_frames(_abort(0x6085, 0, SdoAbortCode.GENERAL)) == []
    assert not rig.drive.sdo.busy


def test_block_download_left_hanging_times_out(rig: DriveRig) -> None:
    rig.sdo(_initiate_block_download(0x6085, 0, 4))
    assert rig.of(SDO_TX_1, rig.step(999, sync=False)) == []
    frames = rig.step(2, sync=False)
    assert rig.of(SDO_TX_1, frames) == [_abort(0x6085, 0, SdoAbortCode.TIMEOUT)]
    assert not rig.drive.sdo.busy


@pytest.mark.parametrize("block_size", [0, 128])
def test_the_servers_block_size_must_be_1_to_127(rig: DriveRig, block_size: int) -> None:
    with pytest.raises(DriveConfigError, match="block size"):
        SdoServer(rig.drive.store, block_size=block_size)


def test_block_download_asks_for_the_servers_block_size(rig: DriveRig) -> None:
    rig.drive.sdo = SdoServer(rig.drive.store, block_size=5)
    assert rig.sdo(_initiate_block_download(0x6085, 0, 4))[4] == 5
    assert rig.sdo(_segment(6, b"\x01")) == _abort(0x6085, 0, SdoAbortCode.SEQUENCE)
