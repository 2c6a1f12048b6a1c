"""SDO server of the drive: expedited and segmented upload and download (CiA 301 7.2.4).

Each request frame yields the response frame's 8 bytes; every refusal is an abort frame with
the CiA 301 code, never an exception out of the server. A segmented transfer left without its
next segment for longer than the timeout is aborted by :meth:`SdoServer.poll` (0x05040000).
Block transfers are not supported and are refused as an unknown command.
"""

from __future__ import annotations

import struct

from drive_emulator.objects import (
    ABORT_COMMAND,
    ABORT_GENERAL,
    ABORT_LENGTH,
    ABORT_LENGTH_HIGH,
    ABORT_LENGTH_LOW,
    ABORT_READ_ONLY,
    ABORT_TIMEOUT,
    ABORT_TOGGLE,
    ObjectStore,
    SdoAbort,
)

_HEADER = struct.Struct("<BHB")
_CCS_DOWNLOAD_SEGMENT, _CCS_DOWNLOAD, _CCS_UPLOAD, _CCS_UPLOAD_SEGMENT, _CCS_ABORT = 0, 1, 2, 3, 4


def abort_frame(index: int, subindex: int, code: int) -> bytes:
    """The 8 bytes of an SDO abort transfer."""
    return _HEADER.pack(0x80, index, subindex) + struct.pack("<I", code)


class SdoServer:
    """One SDO server channel over an :class:`ObjectStore`.

    Args:
        store: the objects served.
        timeout_ns: how long a segmented transfer may wait for its next segment.
    """

    def __init__(self, store: ObjectStore, timeout_ns: int = 1_000_000_000) -> None:
        self.store = store
        self.timeout_ns = timeout_ns
        self._upload: bytes | None = None
        self._download: bytearray | None = None
        self._expected_size: int | None = None
        self._key = (0, 0)
        self._toggle = 0
        self._last_ns = 0
        self.aborts_sent = 0

    def reset(self) -> None:
        """Drop any transfer in progress (NMT reset, SDO timeout)."""
        self._upload = None
        self._download = None
        self._expected_size = None
        self._toggle = 0

    @property
    def busy(self) -> bool:
        """A segmented transfer is in progress."""
        return self._upload is not None or self._download is not None

    def poll(self, now_ns: int) -> bytes | None:
        """The abort frame of a segmented transfer that timed out, else None."""
        if self.busy and now_ns - self._last_ns > self.timeout_ns:
            return self._abort(*self._key, ABORT_TIMEOUT)
        return None

    def handle(self, data: bytes, now_ns: int = 0) -> bytes | None:
        """Answer one request; None for a received abort (no answer is due)."""
        self._last_ns = now_ns
        if len(data) != 8:
            index, subindex = self._key if len(data) < 4 else _HEADER.unpack_from(data)[1:]
            return self._abort(index, subindex, ABORT_LENGTH)
        command = data[0]
        ccs = command >> 5
        try:
            if ccs == _CCS_ABORT:
                self.reset()
                return None
            if ccs == _CCS_DOWNLOAD:
                return self._initiate_download(data)
            if ccs == _CCS_UPLOAD:
                return self._initiate_upload(data)
            if ccs == _CCS_UPLOAD_SEGMENT:
                return self._upload_segment(command)
            if ccs == _CCS_DOWNLOAD_SEGMENT:
                return self._download_segment(data)
            raise SdoAbort(ABORT_COMMAND, f"command specifier {ccs} is not supported")
        except SdoAbort as abort:
            index, subindex = self._key
            if ccs in (_CCS_DOWNLOAD, _CCS_UPLOAD) or ccs > _CCS_ABORT:
                index, subindex = _HEADER.unpack_from(data)[1:]
            return self._abort(index, subindex, abort.code)
        except Exception:  # a defect in a hook must not take the server down
            index, subindex = self._key
            return self._abort(index, subindex, ABORT_GENERAL)

    def _abort(self, index: int, subindex: int, code: int) -> bytes:
        self.reset()
        self.aborts_sent += 1
        return abort_frame(index, subindex, code)

    def _initiate_download(self, data: bytes) -> bytes:
        _, index, subindex = _HEADER.unpack_from(data)
        self.reset()
        self._key = (index, subindex)
        command = data[0]
        expedited, size_given = bool(command & 0x02), bool(command & 0x01)
        var = self.store.definition(index, subindex)
        size = self.store.size_of(index, subindex)
        if expedited:
            if size_given:
                length = 4 - ((command >> 2) & 0x03)
            else:  # size not indicated: the object's own size (CiA 301)
                length = size if size is not None and size <= 4 else 4
            self.store.write_bytes(index, subindex, data[4 : 4 + length])
        else:
            if not var.writable:
                raise SdoAbort(ABORT_READ_ONLY, f"0x{index:04X}:{subindex} is read-only")
            announced = struct.unpack_from("<I", data, 4)[0] if size_given else None
            if announced is not None and size is not None and announced != size:
                code = ABORT_LENGTH_HIGH if announced > size else ABORT_LENGTH_LOW
                raise SdoAbort(code, f"0x{index:04X}:{subindex} takes {size} bytes")
            self._download = bytearray()
            self._expected_size = announced
        return _HEADER.pack(0x60, index, subindex) + bytes(4)

    def _download_segment(self, data: bytes) -> bytes:
        if self._download is None:
            raise SdoAbort(ABORT_COMMAND, "download segment without an initiate")
        command = data[0]
        toggle = (command >> 4) & 1
        if toggle != self._toggle:
            raise SdoAbort(ABORT_TOGGLE, "toggle bit not alternated")
        unused = (command >> 1) & 0x07
        self._download += data[1 : 8 - unused]
        response = bytes([0x20 | (toggle << 4)]) + bytes(7)
        self._toggle ^= 1
        if self._expected_size is not None and len(self._download) > self._expected_size:
            raise SdoAbort(ABORT_LENGTH_HIGH, "segments exceed the announced size")
        if command & 0x01:
            payload = bytes(self._download)
            if self._expected_size is not None and len(payload) != self._expected_size:
                raise SdoAbort(ABORT_LENGTH, "segments do not add up to the announced size")
            self.reset()
            self.store.write_bytes(*self._key, payload)
        return response

    def _initiate_upload(self, data: bytes) -> bytes:
        _, index, subindex = _HEADER.unpack_from(data)
        self.reset()
        self._key = (index, subindex)
        payload = self.store.read_bytes(index, subindex)
        if len(payload) <= 4:
            command = 0x43 | ((4 - len(payload)) << 2)
            return _HEADER.pack(command, index, subindex) + payload.ljust(4, b"\0")
        self._upload = payload
        return _HEADER.pack(0x41, index, subindex) + struct.pack("<I", len(payload))

    def _upload_segment(self, command: int) -> bytes:
        if self._upload is None:
            raise SdoAbort(ABORT_COMMAND, "upload segment without an initiate")
        toggle = (command >> 4) & 1
        if toggle != self._toggle:
            raise SdoAbort(ABORT_TOGGLE, "toggle bit not alternated")
        chunk, rest = self._upload[:7], self._upload[7:]
        last = not rest
        response = bytes([(toggle << 4) | ((7 - len(chunk)) << 1) | int(last)])
        self._toggle ^= 1
        if last:
            self.reset()
        else:
            self._upload = rest
        return response + chunk.ljust(7, b"\0")
