"""What processes on a `unixcan` channel agree on: the datagram format and the directory layout.

Each datagram carries one CAN or CAN FD frame: a 30-byte little-endian header, then the data.

| offset | type | field                                                       |
|-------:|------|-------------------------------------------------------------|
|      0 | 2s   | magic ``b"UC"``                                             |
|      2 | u8   | format version (1)                                          |
|      3 | u8   | flags: 1 extended, 2 remote, 4 error, 8 FD, 16 BRS, 32 ESI  |
|      4 | u64  | sender id (random, one per bus instance)                    |
|     12 | u32  | sequence number, per sender, wraps at 2**32                 |
|     16 | f64  | timestamp: the sender's ``time.time()`` at send, seconds    |
|     24 | u32  | arbitration id (11 or 29 bits)                              |
|     28 | u8   | dlc as python-can counts it: bytes, 0-15 classic, 0-64 FD   |
|     29 | u8   | number of data bytes that follow: 0-8 classic, 0-64 FD      |

``dlc`` and the data length travel separately so that remote frames (a dlc, no data) and
deliberately inconsistent frames used for fault injection survive the trip unchanged.
A receiver takes exactly what :func:`encode` can produce: a datagram with any other field
(a timestamp that is NaN, infinite or outside 0..``MAX_TIMESTAMP_S``, a dlc or id out of
range, BRS/ESI without FD, a remote frame with data) is malformed and dropped.

Channel directory layout: ``<directory>/<channel>/`` holds one socket per bus instance, named
``<pid>-<sender id as 16 hex digits>.sock``, and ``.generation``, an 8-byte little-endian
counter that every bus increments (under ``flock``) after it binds or removes a socket.
"""

from __future__ import annotations

import contextlib
import fcntl
import mmap
import os
import struct
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Final

import can

from transports.errors import UnixCanChannelError, UnixCanFrameError

MAGIC: Final = b"UC"
VERSION: Final = 1

FLAG_EXTENDED: Final = 0x01
FLAG_REMOTE: Final = 0x02
FLAG_ERROR: Final = 0x04
FLAG_FD: Final = 0x08
FLAG_BRS: Final = 0x10
FLAG_ESI: Final = 0x20
_KNOWN_FLAGS: Final = 0x3F

SEQUENCE_MODULUS: Final = 1 << 32
MAX_TIMESTAMP_S: Final = 1e10  # year 2286: later than any sender's time.time()
MAX_CLASSIC_DATA_BYTES: Final = 8
MAX_CLASSIC_DLC: Final = 15
MAX_FD_DATA_BYTES: Final = 64
MAX_STANDARD_ID: Final = 0x7FF
MAX_EXTENDED_ID: Final = 0x1FFF_FFFF

_HEADER: Final = struct.Struct("<2sBBQIdIBB")
HEADER_BYTES: Final = _HEADER.size
MAX_DATAGRAM_BYTES: Final = HEADER_BYTES + MAX_FD_DATA_BYTES


def encode(msg: can.Message, sender_id: int, sequence: int, timestamp_s: float) -> bytes:
    """Encode one message into a datagram.

    Args:
        msg: Frame to send; its own timestamp and channel are not transmitted.
        sender_id: 64-bit id of the sending bus instance.
        sequence: Per-sender sequence number, ``0 <= sequence < 2**32``.
        timestamp_s: Wall-clock send time (``time.time()``), seconds.

    Returns:
        The datagram bytes.

    Raises:
        UnixCanFrameError: If the id, dlc, data length or flag combination cannot exist on CAN.
    """
    data = msg.data
    data_bytes = len(data) if data is not None else 0
    dlc = msg.dlc
    arbitration_id = msg.arbitration_id
    flags = 0
    if msg.is_extended_id:
        flags |= FLAG_EXTENDED
    if msg.is_remote_frame:
        flags |= FLAG_REMOTE
    if msg.is_error_frame:
        flags |= FLAG_ERROR
    if msg.is_fd:
        flags |= FLAG_FD
        if msg.bitrate_switch:
            flags |= FLAG_BRS
        if msg.error_state_indicator:
            flags |= FLAG_ESI
    # Error frames carry error-class bits in a 29-bit id even when not marked extended.
    max_id = MAX_EXTENDED_ID if flags & (FLAG_EXTENDED | FLAG_ERROR) else MAX_STANDARD_ID
    if not 0 <= arbitration_id <= max_id:
        raise UnixCanFrameError(
            f"arbitration_id 0x{arbitration_id:X} does not fit in "
            f"{'29' if max_id == MAX_EXTENDED_ID else '11'} bits"
        )
    max_data = MAX_FD_DATA_BYTES if msg.is_fd else MAX_CLASSIC_DATA_BYTES
    max_dlc = MAX_FD_DATA_BYTES if msg.is_fd else MAX_CLASSIC_DLC
    if data_bytes > max_data:
        raise UnixCanFrameError(f"data has {data_bytes} bytes, more than {max_data}")
    if not 0 <= dlc <= max_dlc:
        raise UnixCanFrameError(f"dlc {dlc} is outside 0..{max_dlc}")
    if msg.is_remote_frame and (data_bytes or msg.is_fd):
        raise UnixCanFrameError("a remote frame carries no data and cannot be CAN FD")
    header = _HEADER.pack(
        MAGIC,
        VERSION,
        flags,
        sender_id,
        sequence,
        timestamp_s,
        arbitration_id,
        dlc,
        data_bytes,
    )
    return header + bytes(data) if data_bytes else header


def decode(datagram: bytes, channel: str) -> tuple[int, int, can.Message] | None:
    """Decode one datagram.

    Args:
        datagram: Bytes as received from the socket.
        channel: Channel name to put into the message.

    Returns:
        ``(sender_id, sequence, message)``, or None if the datagram is malformed: wrong size,
        magic or version, unknown flags, a timestamp that is not a number in
        0..``MAX_TIMESTAMP_S``, or an id, dlc, data length or flag combination that
        :func:`encode` refuses.
    """
    if len(datagram) < HEADER_BYTES:
        return None
    magic, version, flags, sender_id, sequence, timestamp_s, arbitration_id, dlc, data_bytes = (
        _HEADER.unpack_from(datagram)
    )
    if not flags:  # a classical data frame with an 11-bit id: nearly every frame on the bus
        if (
            dlc > MAX_CLASSIC_DLC
            or data_bytes > MAX_CLASSIC_DATA_BYTES
            or magic != MAGIC
            or version != VERSION
            or len(datagram) != HEADER_BYTES + data_bytes
            or arbitration_id > MAX_STANDARD_ID
            or not 0.0 <= timestamp_s <= MAX_TIMESTAMP_S  # also refuses NaN
        ):
            return None
        # positional: timestamp, arbitration_id, is_extended_id, is_remote_frame,
        # is_error_frame, channel, dlc, data (the other fields keep their defaults)
        return sender_id, sequence, can.Message(timestamp_s, arbitration_id, False, False, False,
                                                channel, dlc, datagram[HEADER_BYTES:])
    is_fd = bool(flags & FLAG_FD)
    if is_fd:  # an FD frame is never remote; BRS and ESI exist only in FD frames
        impossible = (
            dlc > MAX_FD_DATA_BYTES or data_bytes > MAX_FD_DATA_BYTES or flags & FLAG_REMOTE
        )
    else:
        impossible = (
            dlc > MAX_CLASSIC_DLC
            or data_bytes > MAX_CLASSIC_DATA_BYTES
            or flags & (FLAG_BRS | FLAG_ESI)
            or (flags & FLAG_REMOTE and data_bytes)
        )
    max_id = MAX_EXTENDED_ID if flags & (FLAG_EXTENDED | FLAG_ERROR) else MAX_STANDARD_ID
    if (
        impossible
        or magic != MAGIC
        or version != VERSION
        or flags & ~_KNOWN_FLAGS
        or len(datagram) != HEADER_BYTES + data_bytes
        or arbitration_id > max_id
        or not 0.0 <= timestamp_s <= MAX_TIMESTAMP_S  # also refuses NaN
    ):
        return None
    msg = can.Message(
        timestamp=timestamp_s,
        arbitration_id=arbitration_id,
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=bool(flags & FLAG_REMOTE),
        is_error_frame=bool(flags & FLAG_ERROR),
        channel=channel,
        dlc=dlc,
        data=datagram[HEADER_BYTES:],
        is_fd=is_fd,
        bitrate_switch=bool(flags & FLAG_BRS),
        error_state_indicator=bool(flags & FLAG_ESI),
    )
    return sender_id, sequence, msg


ENV_DIRECTORY: Final = "UNIXCAN_DIR"
SOCKET_SUFFIX: Final = ".sock"
GENERATION_FILE: Final = ".generation"
_GENERATION: Final = struct.Struct("<Q")
_LONGEST_SOCKET_NAME: Final = f"{2**32 - 1}-{2**64 - 1:016x}{SOCKET_SUFFIX}"
# sun_path holds 108 bytes on Linux and 104 on the BSDs/macOS, terminating NUL included.
MAX_SOCKET_PATH_BYTES: Final = 107 if sys.platform.startswith("linux") else 103


def default_directory() -> Path:
    """Parent of the channel directories: ``$UNIXCAN_DIR``, ``$XDG_RUNTIME_DIR/unixcan``, or
    ``/tmp/unixcan-<uid>``."""
    configured = os.environ.get(ENV_DIRECTORY)
    if configured:
        return Path(configured)
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime:
        return Path(runtime) / "unixcan"
    return _tmp_directory()


def _tmp_directory() -> Path:
    return Path("/tmp") / f"unixcan-{os.getuid()}"


def validate_channel(channel: object, directory: Path) -> str:
    """Check a channel name and return it as a string.

    Raises:
        UnixCanChannelError: If it is missing, empty, not a plain file name, or so long that its
            socket paths would not fit in ``sockaddr_un``.
    """
    if channel is None:
        raise UnixCanChannelError("unixcan needs a channel name, e.g. channel='bench'")
    if isinstance(channel, int) and not isinstance(channel, bool):
        channel = str(channel)
    if not isinstance(channel, str):
        raise UnixCanChannelError(f"unixcan channel {channel!r} must be a string")
    if not channel:
        raise UnixCanChannelError("unixcan channel '' is empty; give it a name such as 'bench'")
    if "/" in channel or "\0" in channel or channel in {".", ".."}:
        raise UnixCanChannelError(
            f"unixcan channel {channel!r} must be a plain name: no '/', no NUL, not '.' or '..'"
        )
    longest_bytes = len(os.fsencode(directory / channel / _LONGEST_SOCKET_NAME))
    if longest_bytes > MAX_SOCKET_PATH_BYTES:
        raise UnixCanChannelError(
            f"unixcan channel {channel!r} is too long: its socket paths under {directory} "
            f"would take {longest_bytes} bytes, AF_UNIX allows {MAX_SOCKET_PATH_BYTES}; "
            f"shorten the name or point {ENV_DIRECTORY} at a shorter directory"
        )
    return channel


def socket_name(pid: int, sender_id: int) -> str:
    """File name of the socket of one bus instance."""
    return f"{pid}-{sender_id:016x}{SOCKET_SUFFIX}"


def socket_owner_gone(socket_path: bytes) -> bool:
    """Tell whether the process named in a socket file name no longer runs (zombies count)."""
    pid_text = os.path.basename(socket_path).partition(b"-")[0]
    if not pid_text.isdigit() or int(pid_text) <= 0:
        return True
    pid = int(pid_text)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:
        proc_stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    fields = proc_stat.rpartition(")")[2].split()
    return bool(fields) and fields[0] in {"Z", "X"}


class ChannelGeneration:
    """Change counter of a channel, shared by all processes through an 8-byte mapped file."""

    def __init__(self, path: Path) -> None:
        """Open (creating if needed) and map the counter file."""
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            with self._locked():
                if os.fstat(self._fd).st_size < _GENERATION.size:
                    os.ftruncate(self._fd, _GENERATION.size)
            self._map = mmap.mmap(self._fd, _GENERATION.size)
        except OSError:
            os.close(self._fd)
            raise

    def snapshot(self) -> bytes:
        """Current counter bytes; a memory read, no system call."""
        return self._map[: _GENERATION.size]

    def bump(self) -> None:
        """Tell every bus on the channel that the set of sockets changed."""
        with self._locked():
            (count,) = _GENERATION.unpack_from(self._map)
            _GENERATION.pack_into(self._map, 0, (count + 1) % 2**64)

    def close(self) -> None:
        """Unmap and close the counter file."""
        self._map.close()
        os.close(self._fd)

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
