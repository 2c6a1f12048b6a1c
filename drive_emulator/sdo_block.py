"""SDO block transfer (CiA 301 7.2.4.3.9-15): the server's side of block upload and download.

A block transfer moves the data in sub-blocks of up to 127 segments of 7 bytes. Each segment
carries its sequence number 1..blksize in bits 0-6 of its first byte (bit 7 marks the last
segment of the whole transfer), and the receiver acknowledges a sub-block once, at its end,
with the number of the last segment it received in order (``ackseq``): the sender goes on
from the segment after it, so a lost segment is sent again instead of failing the transfer.
The receiver states the block size: the server for a download (in its initiate answer and in
every acknowledgement), the client for an upload (in its initiate request and in every
acknowledgement). When both ends support it, the end frame carries a CRC over the data:
CRC-16-CCITT, polynomial 0x1021, initial value 0 (``binascii.crc_hqx``, as canopen computes it).

The classes here hold the protocol only: they take request frames, return answer frames and
raise :class:`~drive_emulator.objects.SdoAbort` for every error (the server turns it into the
abort frame). Reading and writing the object stays with :class:`~drive_emulator.sdo.SdoServer`.
"""

from __future__ import annotations

import binascii
import struct
from enum import IntEnum
from typing import Final

from dbc.cia301 import SdoAbortCode, SdoClientCommand, SdoServerCommand
from drive_emulator.objects import SdoAbort

__all__ = [
    "CRC_SUPPORTED",
    "LAST_SEGMENT",
    "MAX_BLOCK_SIZE",
    "SEGMENT_BYTES",
    "SIZE_INDICATED",
    "BlockDownload",
    "BlockSubcommand",
    "BlockUpload",
    "crc16",
]

HEADER: Final = struct.Struct("<BHB")  # command, index, sub-index
MAX_BLOCK_SIZE: Final = 127  # segments per sub-block
SEGMENT_BYTES: Final = 7
CRC_SUPPORTED: Final = 0x04  # cc / sc: this end computes the CRC
SIZE_INDICATED: Final = 0x02  # s: bytes 4-7 hold the data size
LAST_SEGMENT: Final = 0x80  # c: no more segments follow
SEQUENCE_MASK: Final = 0x7F
DOWNLOAD_SUBCOMMAND_MASK: Final = 0x01  # a client's block download: bit 0 only
UPLOAD_SUBCOMMAND_MASK: Final = 0x03


class BlockSubcommand(IntEnum):
    """The sub-command (``cs``/``ss``) in the low bits of a block transfer's command byte."""

    INITIATE = 0
    END = 1
    ACK = 2  # the receiver's sub-block acknowledgement (server in a download, client in upload)
    START = 3  # upload only: the client asks for the first sub-block


def crc16(data: bytes) -> int:
    """CRC-16-CCITT of ``data`` as CiA 301 specifies it (polynomial 0x1021, initial 0)."""
    return binascii.crc_hqx(data, 0)


def _command(command: SdoServerCommand, subcommand: BlockSubcommand, flags: int = 0) -> int:
    return int(command) << 5 | flags | int(subcommand)


def _segments(size_bytes: int) -> int:
    """Segments a transfer of ``size_bytes`` takes (at least one, which may carry nothing)."""
    return max(1, -(-size_bytes // SEGMENT_BYTES))


class BlockDownload:
    """A block download in progress: segments in, one acknowledgement per sub-block, the end.

    Args:
        size_bytes: the size the client announced, None if it did not.
        crc: the client computes the CRC (the server always does: both ends then check it).
        block_size: segments per sub-block the server asks for, 1..127.
    """

    def __init__(self, size_bytes: int | None, crc: bool, block_size: int) -> None:
        self.size_bytes = size_bytes
        self.crc = crc
        self.block_size = block_size
        self.data = bytearray()
        self.ending = False  # the last segment is acknowledged: the end request comes next
        self._seqno = 0  # the last segment of this sub-block received in order
        self._last_received = False

    @property
    def receiving(self) -> bool:
        """Segments are expected: every request frame is one (a client abort excepted)."""
        return not self.ending

    def initiate_answer(self, index: int, subindex: int) -> bytes:
        """The server's initiate answer: CRC supported, the block size it asks for."""
        command = _command(SdoServerCommand.BLOCK_DOWNLOAD, BlockSubcommand.INITIATE,
                           CRC_SUPPORTED)
        return HEADER.pack(command, index, subindex) + bytes([self.block_size, 0, 0, 0])

    def segment(self, frame: bytes) -> bytes | None:
        """Take one segment; the acknowledgement when it ends a sub-block, else None.

        A segment out of order (lost or repeated one before it) is dropped; the sub-block's
        acknowledgement then names the last one received in order, and the client sends the
        rest again. A sequence number outside 1..blksize is a protocol error.
        """
        seqno = frame[0] & SEQUENCE_MASK
        last = bool(frame[0] & LAST_SEGMENT)
        if not 1 <= seqno <= self.block_size:
            raise SdoAbort(SdoAbortCode.SEQUENCE,
                           f"segment {seqno} outside the block size 1..{self.block_size}")
        if seqno == self._seqno + 1 and not self._last_received:
            self._seqno = seqno
            self.data += frame[1:8]
            self._last_received = last
            size = self.size_bytes
            if size is not None and len(self.data) > _segments(size) * SEGMENT_BYTES:
                raise SdoAbort(SdoAbortCode.LENGTH_HIGH,
                               f"segments exceed the announced {size} bytes")
        if seqno < self.block_size and not last:
            return None
        ackseq, self._seqno = self._seqno, 0
        self.ending = self._last_received
        command = _command(SdoServerCommand.BLOCK_DOWNLOAD, BlockSubcommand.ACK)
        return bytes([command, ackseq, self.block_size]) + bytes(5)

    def end(self, frame: bytes) -> bytes:
        """The client's end request: the data, its size and CRC checked."""
        command = frame[0]
        if (command >> 5 != SdoClientCommand.BLOCK_DOWNLOAD
                or command & DOWNLOAD_SUBCOMMAND_MASK != BlockSubcommand.END):
            raise SdoAbort(SdoAbortCode.COMMAND, "expected the end of the block download")
        unused = (command >> 2) & 0x07
        payload = bytes(self.data[: len(self.data) - unused])
        if self.size_bytes is not None and len(payload) != self.size_bytes:
            raise SdoAbort(SdoAbortCode.LENGTH,
                           f"{len(payload)} bytes received, {self.size_bytes} announced")
        if self.crc:
            (client_crc,) = struct.unpack_from("<H", frame, 1)
            if client_crc != crc16(payload):
                raise SdoAbort(SdoAbortCode.CRC, f"CRC 0x{client_crc:04X} does not match "
                               f"the data's 0x{crc16(payload):04X}")
        return payload

    @staticmethod
    def end_answer() -> bytes:
        """The server's answer to a successful end: the value is written."""
        return bytes([_command(SdoServerCommand.BLOCK_DOWNLOAD, BlockSubcommand.END)]) + bytes(7)


class BlockUpload:
    """A block upload in progress: a whole sub-block of segments in answer to one request.

    Args:
        payload: the object's encoded value.
        crc: the client computes the CRC (the server always can: it sends it with the end).
        block_size: segments per sub-block the client asked for, 1..127.
    """

    def __init__(self, payload: bytes, crc: bool, block_size: int) -> None:
        self.payload = payload
        self.crc = crc
        self.block_size = block_size
        self.done = False  # the client ended the transfer
        self._total = _segments(len(payload))
        self._confirmed = 0  # segments the client acknowledged
        self._sent = 0  # segments of the present sub-block
        self._started = False
        self._ending = False  # every segment is acknowledged: the end frame went out

    def initiate_answer(self, index: int, subindex: int) -> bytes:
        """The server's initiate answer: the size, and CRC support."""
        flags = SIZE_INDICATED | (CRC_SUPPORTED if self.crc else 0)
        command = _command(SdoServerCommand.BLOCK_UPLOAD, BlockSubcommand.INITIATE, flags)
        return HEADER.pack(command, index, subindex) + struct.pack("<I", len(self.payload))

    def request(self, frame: bytes) -> list[bytes]:
        """The client's start, acknowledgement or end; the frames that answer it."""
        subcommand = frame[0] & UPLOAD_SUBCOMMAND_MASK
        if not self._started:
            if subcommand != BlockSubcommand.START:
                raise SdoAbort(SdoAbortCode.COMMAND, "expected the start of the block upload")
            self._started = True
            return self._sub_block()
        if self._ending:
            if subcommand != BlockSubcommand.END:
                raise SdoAbort(SdoAbortCode.COMMAND, "expected the end of the block upload")
            self.done = True
            return []
        if subcommand != BlockSubcommand.ACK:
            raise SdoAbort(SdoAbortCode.COMMAND, "expected a sub-block acknowledgement")
        ackseq, block_size = frame[1], frame[2]
        if not 1 <= block_size <= MAX_BLOCK_SIZE:
            raise SdoAbort(SdoAbortCode.BLOCK_SIZE, f"block size {block_size} outside 1..127")
        if ackseq > self._sent:
            raise SdoAbort(SdoAbortCode.SEQUENCE,
                           f"segment {ackseq} acknowledged, {self._sent} were sent")
        self._confirmed += ackseq
        self.block_size = block_size
        if self._confirmed < self._total:
            return self._sub_block()  # the rest, from the segment after the last one received
        self._ending = True
        unused = self._total * SEGMENT_BYTES - len(self.payload)
        command = _command(SdoServerCommand.BLOCK_UPLOAD, BlockSubcommand.END, unused << 2)
        crc = crc16(self.payload) if self.crc else 0
        return [struct.pack("<BH", command, crc) + bytes(5)]

    def _sub_block(self) -> list[bytes]:
        first = self._confirmed
        count = min(self.block_size, self._total - first)
        frames = []
        for seqno in range(1, count + 1):
            segment = first + seqno - 1
            chunk = self.payload[segment * SEGMENT_BYTES : (segment + 1) * SEGMENT_BYTES]
            last = LAST_SEGMENT if segment == self._total - 1 else 0
            frames.append(bytes([last | seqno]) + chunk.ljust(SEGMENT_BYTES, b"\0"))
        self._sent = count
        return frames
