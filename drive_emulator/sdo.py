"""SDO server of the drive: expedited, segmented and block upload and download (CiA 301 7.2.4).

Each request frame yields zero or more answer frames: none for a client's abort and for the
segments inside a block download's sub-block (the server acknowledges a sub-block once, at its
end), one for most requests, a whole sub-block of segments for a block upload's start or
acknowledgement. Every refusal is an abort frame with the CiA 301 code, never an exception out
of the server. A transfer left without its next request for longer than the timeout is aborted
by :meth:`SdoServer.poll` (0x05040000). The block protocol itself is in
:mod:`drive_emulator.sdo_block`; a block upload is always a block upload (the protocol switch
threshold a client may give is ignored: CiA 301 lets the server keep the block protocol).
"""

from __future__ import annotations

import struct
from typing import Final

from dbc.cia301 import SdoAbortCode, SdoClientCommand, SdoServerCommand
from drive_emulator.errors import DriveConfigError
from drive_emulator.objects import ObjectStore, SdoAbort
from drive_emulator.sdo_block import (
    CRC_SUPPORTED,
    DOWNLOAD_SUBCOMMAND_MASK,
    MAX_BLOCK_SIZE,
    SIZE_INDICATED,
    UPLOAD_SUBCOMMAND_MASK,
    BlockDownload,
    BlockSubcommand,
    BlockUpload,
)

_HEADER = struct.Struct("<BHB")
_EXPEDITED: Final = 0x02  # e: the data is in bytes 4-7
_SIZE_GIVEN: Final = 0x01  # s: the size is given (in n, or in bytes 4-7)
_LAST: Final = 0x01  # c of a segment: no more segments follow
_CLIENT_ABORT: Final = int(SdoClientCommand.ABORT) << 5  # also seqno 0 + c: never a segment
_INITIATES: Final = (SdoClientCommand.INITIATE_DOWNLOAD, SdoClientCommand.INITIATE_UPLOAD)


def abort_frame(index: int, subindex: int, code: int) -> bytes:
    """The 8 bytes of an SDO abort transfer."""
    return _HEADER.pack(int(SdoServerCommand.ABORT) << 5, index, subindex) + struct.pack(
        "<I", code)


def _answer(command: SdoServerCommand, flags: int = 0) -> int:
    return int(command) << 5 | flags


class SdoServer:
    """One SDO server channel over an :class:`ObjectStore`.

    Args:
        store: the objects served.
        timeout_ns: how long a segmented or block transfer may wait for its next request.
        block_size: segments per sub-block the server asks for in block downloads, 1..127.
    """

    def __init__(self, store: ObjectStore, timeout_ns: int = 1_000_000_000,
                 block_size: int = MAX_BLOCK_SIZE) -> None:
        if not 1 <= block_size <= MAX_BLOCK_SIZE:
            raise DriveConfigError(f"SDO block size must be 1..{MAX_BLOCK_SIZE}, got {block_size}")
        self.store = store
        self.timeout_ns = timeout_ns
        self.block_size = block_size
        self._upload: bytes | None = None
        self._download: bytearray | None = None
        self._block: BlockDownload | BlockUpload | None = None
        self._expected_size: int | None = None
        self.busy = False  # a segmented or block transfer is in progress: kept by handle()
        self._key = (0, 0)
        self._toggle = 0
        self._last_ns = 0
        self.aborts_sent = 0
        self.downloads = 0  # values written: the drive refreshes what it derives from them

    def reset(self) -> None:
        """Drop any transfer in progress (NMT reset, SDO timeout)."""
        self._upload = None
        self._download = None
        self._block = None
        self.busy = False  # a segmented or block transfer is in progress
        self._expected_size = None
        self._toggle = 0

    @property
    def block_transfer(self) -> bool:
        """A block transfer is in progress."""
        return self._block is not None

    def poll(self, now_ns: int) -> bytes | None:
        """The abort frame of a transfer that timed out, else None."""
        if self.busy and now_ns - self._last_ns > self.timeout_ns:
            return self._abort(*self._key, SdoAbortCode.TIMEOUT)
        return None

    def handle(self, data: bytes, now_ns: int = 0) -> list[bytes]:
        """Answer one request frame with the frames due (none, one or a sub-block)."""
        frames = self._answer(data, now_ns)
        self.busy = (self._upload is not None or self._download is not None
                     or self._block is not None)
        return frames

    def _answer(self, data: bytes, now_ns: int) -> list[bytes]:
        self._last_ns = now_ns
        if len(data) != 8:  # the index and sub-index it carries, 0 in the bytes it lacks
            _, index, subindex = _HEADER.unpack_from(data[:4].ljust(4, b"\0"))
            return [self._abort(index, subindex, SdoAbortCode.LENGTH)]
        command = data[0]
        ccs = command >> 5
        block = self._block
        sub_block = block if isinstance(block, BlockDownload) and block.receiving else None
        try:
            if sub_block is not None and command != _CLIENT_ABORT:
                ack = sub_block.segment(data)
                return [] if ack is None else [ack]
            if ccs == SdoClientCommand.ABORT:
                self.reset()
                return []
            if ccs == SdoClientCommand.INITIATE_DOWNLOAD:
                return [self._initiate_download(data)]
            if ccs == SdoClientCommand.INITIATE_UPLOAD:
                return [self._initiate_upload(data)]
            if ccs == SdoClientCommand.UPLOAD_SEGMENT:
                return [self._upload_segment(command)]
            if ccs == SdoClientCommand.DOWNLOAD_SEGMENT:
                return [self._download_segment(data)]
            if ccs == SdoClientCommand.BLOCK_UPLOAD:
                return self._block_upload(data)
            if ccs == SdoClientCommand.BLOCK_DOWNLOAD:
                return [self._block_download(data)]
            raise SdoAbort(SdoAbortCode.COMMAND, f"command specifier {ccs} is not supported")
        except SdoAbort as abort:
            index, subindex = self._key
            if sub_block is None and _names_object(command):
                index, subindex = _HEADER.unpack_from(data)[1:]
            return [self._abort(index, subindex, abort.code)]
        except Exception:  # a defect in a hook must not take the server down
            index, subindex = self._key
            return [self._abort(index, subindex, SdoAbortCode.GENERAL)]

    def _abort(self, index: int, subindex: int, code: int) -> bytes:
        self.reset()
        self.aborts_sent += 1
        return abort_frame(index, subindex, code)

    def _write(self, payload: bytes) -> None:
        self.store.write_bytes(*self._key, payload)
        self.downloads += 1

    def _begin(self, data: bytes) -> tuple[int, int]:
        """A new transfer: the previous one is dropped; (index, sub-index) of the request."""
        _, index, subindex = _HEADER.unpack_from(data)
        self.reset()
        self._key = (index, subindex)
        return index, subindex

    def _check_download(self, index: int, subindex: int, announced: int | None) -> None:
        """A segmented or block download may start: the object is writable, the size fits."""
        if not self.store.definition(index, subindex).writable:
            raise SdoAbort(SdoAbortCode.READ_ONLY, f"0x{index:04X}:{subindex} is read-only")
        size = self.store.size_of(index, subindex)
        if announced is not None and size is not None and announced != size:
            code = SdoAbortCode.LENGTH_HIGH if announced > size else SdoAbortCode.LENGTH_LOW
            raise SdoAbort(code, f"0x{index:04X}:{subindex} takes {size} bytes")

    # ------------------------------------------------------------------ expedited, segmented
    def _initiate_download(self, data: bytes) -> bytes:
        index, subindex = self._begin(data)
        command = data[0]
        expedited, size_given = bool(command & _EXPEDITED), bool(command & _SIZE_GIVEN)
        size = self.store.size_of(index, subindex)
        if expedited:
            if size_given:
                length = 4 - ((command >> 2) & 0x03)
            else:  # size not indicated: the object's own size (CiA 301)
                length = size if size is not None and size <= 4 else 4
            self._write(data[4 : 4 + length])
        else:
            announced = struct.unpack_from("<I", data, 4)[0] if size_given else None
            self._check_download(index, subindex, announced)
            self._download = bytearray()
            self._expected_size = announced
        return _HEADER.pack(_answer(SdoServerCommand.INITIATE_DOWNLOAD), index, subindex) + bytes(4)

    def _download_segment(self, data: bytes) -> bytes:
        if self._download is None:
            raise SdoAbort(SdoAbortCode.COMMAND, "download segment without an initiate")
        command = data[0]
        toggle = (command >> 4) & 1
        if toggle != self._toggle:
            raise SdoAbort(SdoAbortCode.TOGGLE, "toggle bit not alternated")
        unused = (command >> 1) & 0x07
        self._download += data[1 : 8 - unused]
        response = bytes([_answer(SdoServerCommand.DOWNLOAD_SEGMENT, toggle << 4)]) + bytes(7)
        self._toggle ^= 1
        if self._expected_size is not None and len(self._download) > self._expected_size:
            raise SdoAbort(SdoAbortCode.LENGTH_HIGH, "segments exceed the announced size")
        if command & _LAST:
            payload = bytes(self._download)
            if self._expected_size is not None and len(payload) != self._expected_size:
                raise SdoAbort(SdoAbortCode.LENGTH, "segments do not add up to the announced size")
            self.reset()
            self._write(payload)
        return response

    def _initiate_upload(self, data: bytes) -> bytes:
        index, subindex = self._begin(data)
        payload = self.store.read_bytes(index, subindex)
        if len(payload) <= 4:
            flags = _EXPEDITED | _SIZE_GIVEN | (4 - len(payload)) << 2
            command = _answer(SdoServerCommand.INITIATE_UPLOAD, flags)
            return _HEADER.pack(command, index, subindex) + payload.ljust(4, b"\0")
        self._upload = payload
        command = _answer(SdoServerCommand.INITIATE_UPLOAD, _SIZE_GIVEN)
        return _HEADER.pack(command, index, subindex) + struct.pack("<I", len(payload))

    def _upload_segment(self, command: int) -> bytes:
        if self._upload is None:
            raise SdoAbort(SdoAbortCode.COMMAND, "upload segment without an initiate")
        toggle = (command >> 4) & 1
        if toggle != self._toggle:
            raise SdoAbort(SdoAbortCode.TOGGLE, "toggle bit not alternated")
        chunk, rest = self._upload[:7], self._upload[7:]
        last = not rest
        flags = (toggle << 4) | ((7 - len(chunk)) << 1) | (_LAST if last else 0)
        response = bytes([_answer(SdoServerCommand.UPLOAD_SEGMENT, flags)])
        self._toggle ^= 1
        if last:
            self.reset()
        else:
            self._upload = rest
        return response + chunk.ljust(7, b"\0")

    # -------------------------------------------------------------------------------- block
    def _block_upload(self, data: bytes) -> list[bytes]:
        if data[0] & UPLOAD_SUBCOMMAND_MASK == BlockSubcommand.INITIATE:
            index, subindex = self._begin(data)
            block_size = data[4]  # byte 5, the protocol switch threshold, is not used
            if not 1 <= block_size <= MAX_BLOCK_SIZE:
                raise SdoAbort(SdoAbortCode.BLOCK_SIZE, f"block size {block_size} outside 1..127")
            upload = BlockUpload(self.store.read_bytes(index, subindex),
                                 bool(data[0] & CRC_SUPPORTED), block_size)
            self._block = upload
            return [upload.initiate_answer(index, subindex)]
        block = self._block
        if not isinstance(block, BlockUpload):
            raise SdoAbort(SdoAbortCode.COMMAND, "block upload request without an initiate")
        frames = block.request(data)
        if block.done:
            self.reset()
        return frames

    def _block_download(self, data: bytes) -> bytes:
        command = data[0]
        if command & DOWNLOAD_SUBCOMMAND_MASK == BlockSubcommand.INITIATE:
            index, subindex = self._begin(data)
            announced = struct.unpack_from("<I", data, 4)[0] if command & SIZE_INDICATED else None
            self._check_download(index, subindex, announced)
            download = BlockDownload(announced, bool(command & CRC_SUPPORTED), self.block_size)
            self._block = download
            return download.initiate_answer(index, subindex)
        block = self._block
        if not isinstance(block, BlockDownload):
            raise SdoAbort(SdoAbortCode.COMMAND, "end of a block download without an initiate")
        payload = block.end(data)
        self.reset()
        self._write(payload)
        return block.end_answer()


def _names_object(command: int) -> bool:
    """The request carries an index and sub-index (an initiate, or an unknown command)."""
    ccs = command >> 5
    if ccs in _INITIATES or ccs > SdoClientCommand.BLOCK_DOWNLOAD:
        return True
    if ccs == SdoClientCommand.BLOCK_UPLOAD:
        return command & UPLOAD_SUBCOMMAND_MASK == BlockSubcommand.INITIATE
    if ccs == SdoClientCommand.BLOCK_DOWNLOAD:
        return command & DOWNLOAD_SUBCOMMAND_MASK == BlockSubcommand.INITIATE
    return False
