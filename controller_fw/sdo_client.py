"""A non-blocking expedited SDO client: requests queue up, answers arrive as frames.

The firmware never waits on the bus: it queues requests, feeds every SDO response frame to
:meth:`SdoClient.on_response` and polls :meth:`SdoClient.tick` once a cycle for timeouts.
Only expedited transfers (≤ 4 bytes) are needed to configure and check a drive.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field

from dbc.cia301 import (
    FunctionCode,
    SdoClientCommand,
    SdoServerCommand,
    abort_meaning,
    cob_id,
)

_HEADER = struct.Struct("<BHB")
_EXPEDITED, _SIZE_GIVEN = 0x02, 0x01


@dataclass
class SdoRequest:
    """One read (``size`` None on request, filled on answer) or write of an object."""

    index: int
    subindex: int
    write_value: int | None = None
    size: int = 4
    signed: bool = False
    result: int | None = None
    abort_code: int | None = None
    done: bool = False
    error: str | None = None
    sent_cycle: int = field(default=-1, repr=False)

    def describe(self) -> str:
        """``write 0x6060:00 = 10`` or ``read 0x1000:00``."""
        what = f"0x{self.index:04X}:{self.subindex:02X}"
        if self.write_value is None:
            return f"read {what}"
        value = (f"0x{self.write_value:08X}" if self.size == 4 and self.write_value >= 0
                 else str(self.write_value))
        return f"write {what} = {value}"


class SdoClient:
    """Client side of one drive's default SDO channel."""

    def __init__(self, node_id: int, timeout_cycles: int) -> None:
        self.node_id = node_id
        self.request_id = cob_id(FunctionCode.SDO_RX, node_id)
        self.timeout_cycles = timeout_cycles
        self.queue: deque[SdoRequest] = deque()
        self.active: SdoRequest | None = None
        self.cycle = 0

    @property
    def idle(self) -> bool:
        """Nothing queued and nothing in flight."""
        return self.active is None and not self.queue

    def read(self, index: int, subindex: int, signed: bool = False) -> SdoRequest:
        """Queue an expedited upload."""
        request = SdoRequest(index, subindex, signed=signed)
        self.queue.append(request)
        return request

    def write(self, index: int, subindex: int, value: int, size: int) -> SdoRequest:
        """Queue an expedited download of a ``size``-byte integer."""
        if size not in (1, 2, 4):
            raise ValueError(f"expedited SDO size must be 1, 2 or 4 bytes, got {size}")
        request = SdoRequest(index, subindex, write_value=value, size=size)
        self.queue.append(request)
        return request

    def tick(self) -> tuple[int, bytes] | None:
        """Advance one cycle; return (COB-ID, data) of a frame to send, if any."""
        self.cycle += 1
        active = self.active
        if active is not None:
            if self.cycle - active.sent_cycle > self.timeout_cycles:
                active.done = True
                active.error = f"no answer within {self.timeout_cycles} cycles"
                self.active = None
            else:
                return None
        if not self.queue:
            return None
        request = self.active = self.queue.popleft()
        request.sent_cycle = self.cycle
        if request.write_value is None:
            command = SdoClientCommand.INITIATE_UPLOAD << 5
            data = _HEADER.pack(command, request.index, request.subindex) + bytes(4)
        else:
            command = (SdoClientCommand.INITIATE_DOWNLOAD << 5 | _EXPEDITED | _SIZE_GIVEN
                       | (4 - request.size) << 2)
            signed = request.write_value < 0
            payload = request.write_value.to_bytes(request.size, "little", signed=signed)
            data = _HEADER.pack(command, request.index, request.subindex) + payload.ljust(4, b"\0")
        return self.request_id, data

    def on_response(self, data: bytes | bytearray) -> None:
        """Match a server frame to the request in flight."""
        request = self.active
        if request is None or len(data) != 8:
            return
        command, index, subindex = _HEADER.unpack_from(data)
        if (index, subindex) != (request.index, request.subindex):
            return
        scs = command >> 5
        if scs == SdoServerCommand.ABORT:
            code = request.abort_code = struct.unpack_from("<I", data, 4)[0]
            request.error = f"aborted with 0x{code:08X} ({abort_meaning(code)})"
        elif (request.write_value is None and scs == SdoServerCommand.INITIATE_UPLOAD
              and command & _EXPEDITED):
            size = 4 - ((command >> 2) & 0x03) if command & _SIZE_GIVEN else 4
            request.result = int.from_bytes(data[4 : 4 + size], "little", signed=request.signed)
        elif request.write_value is not None and scs == SdoServerCommand.INITIATE_DOWNLOAD:
            request.result = request.write_value
        else:
            request.error = f"unexpected answer 0x{command:02X}"
        request.done = True
        self.active = None
