"""`unixcan`: a cross-process CAN bus over Unix datagram sockets, for machines without kernel CAN.

Open it like any python-can interface::

    bus = can.Bus(interface="unixcan", channel="bench")

Every bus instance owns one ``AF_UNIX``/``SOCK_DGRAM`` socket bound to
``<directory>/<channel>/<pid>-<sender id>.sock``; the directory is the ``directory`` argument,
else ``$UNIXCAN_DIR``, else ``$XDG_RUNTIME_DIR/unixcan``, else ``/tmp/unixcan-<uid>``.
``send()`` broadcasts the frame to every other socket on the channel, like SocketCAN: never to
the sender itself unless ``receive_own_messages=True`` (own frames then arrive with
``is_rx=False``).

Semantics worth knowing:

- Timestamps of received frames are the sender's ``time.time()`` at ``send()``, in seconds, as
  SocketCAN's software timestamps would be on a hardware-less bus, so all receivers of one frame
  see the same value.
- ``send()`` never blocks and ignores its timeout. A peer whose queue is full loses the frame;
  that is counted in ``stats.send_dropped`` and, on the receiving side, as a sequence gap in
  ``stats.receive_gaps`` once a later frame from the same sender arrives.
- On Linux the per-socket queue is bounded by the sysctl ``net.unix.max_dgram_qlen`` (often 10,
  i.e. 11 queued frames per receiver) rather than by ``SO_RCVBUF``; a receiver must read at
  least that often. A larger value (set before the buses open) gives deeper queues.
- Peer discovery costs one memory read per ``send()``: every bus bumps a change counter in the
  memory-mapped file ``<channel>/.generation`` after it binds or removes a socket, and senders
  re-scan the directory only when the counter changed. A bus is therefore reached by every
  ``send()`` that starts after its constructor returned. The directory's mtime is also checked
  every 250 ms as a fallback.
- A socket file left behind by a dead process is removed by the first sender that is refused by
  it. A process is dead when no process has its pid, or it is a zombie.
- Error frames, remote frames and CAN FD frames travel like data frames; malformed datagrams are
  counted in ``stats.malformed_received`` and dropped.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import functools
import logging
import os
import select
import socket
import threading
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import can
from can.bus import BusState, CanProtocol
from can.typechecking import AutoDetectedConfig, CanFilters

from transports import unixcan_wire as wire
from transports.unixcan_wire import (
    ENV_DIRECTORY,
    UnixCanChannelError,
    UnixCanError,
    UnixCanFrameError,
    default_directory,
)

__all__ = [
    "ENV_DIRECTORY",
    "UnixCanBus",
    "UnixCanChannelError",
    "UnixCanError",
    "UnixCanFrameError",
    "UnixCanStats",
    "default_directory",
]

LOG = logging.getLogger(__name__)

_BUFFER_BYTES: Final = 8 * 1024 * 1024
_MIN_BUFFER_BYTES: Final = 64 * 1024
_AUDIT_PERIOD_NS: Final = 250_000_000
_QUEUE_FULL: Final = frozenset({errno.EAGAIN, errno.EWOULDBLOCK, errno.ENOBUFS})
_PEER_GONE: Final = frozenset({errno.ECONNREFUSED, errno.ENOENT})
_FD_SETSIZE: Final = 1024


@dataclass(frozen=True, slots=True)
class UnixCanStats:
    """Counters of one bus instance since it was opened.

    Attributes:
        frames_sent: Frames accepted by ``send()`` (each counted once, whatever the peer count).
        frames_received: Well-formed frames read from the socket, before filtering.
        send_dropped: Frame copies lost because a peer's queue was full.
        receive_gaps: Frames missing from received per-sender sequences.
        peers_now: Other bus instances on the channel that ``send()`` currently addresses.
        stale_peers_removed: Socket files of dead processes this instance removed.
        malformed_received: Datagrams ignored because of a wrong size, magic or field.
    """

    frames_sent: int
    frames_received: int
    send_dropped: int
    receive_gaps: int
    peers_now: int
    stale_peers_removed: int
    malformed_received: int


def _set_buffer(sock: socket.socket, option: int) -> None:
    size_bytes = _BUFFER_BYTES
    while size_bytes >= _MIN_BUFFER_BYTES:
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, size_bytes)  # Linux caps it silently
        except OSError:
            size_bytes //= 2  # the BSDs refuse sizes above their limit
        else:
            return


def _shutdown_at_exit(bus_ref: weakref.ref[UnixCanBus]) -> None:
    bus = bus_ref()
    if bus is not None:
        bus.shutdown()


class UnixCanBus(can.BusABC):
    """A CAN bus shared by all processes on this machine that open the same channel."""

    def __init__(
        self,
        channel: str | int | None = None,
        can_filters: CanFilters | None = None,
        receive_own_messages: bool = False,
        directory: str | os.PathLike[str] | None = None,
        **kwargs: Any,
    ) -> None:
        """Open the bus.

        Args:
            channel: Channel name, a plain file name such as ``"bench"``.
            can_filters: Software filters, as for every python-can bus.
            receive_own_messages: Also deliver this instance's own frames to it.
            directory: Parent directory of the channels; default `default_directory()`.
            **kwargs: Other python-can settings (bitrate, fd, ...), accepted and ignored.

        Raises:
            UnixCanChannelError: If the channel name is unusable.
            UnixCanError: If the directory or the socket cannot be set up.
        """
        base = Path(directory) if directory is not None else default_directory()
        self.channel = wire.validate_channel(channel, base)
        self.channel_info = f"unixcan channel {self.channel!r} in {base}"
        self._can_protocol = CanProtocol.CAN_FD
        self._receive_own = receive_own_messages
        self._owner_pid = os.getpid()
        self._send_lock = threading.Lock()
        self._sequence = 0
        self._last_sequence: dict[int, int] = {}
        self._frames_sent = self._frames_received = self._send_dropped = 0
        self._receive_gaps = self._stale_removed = self._malformed = 0
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._generation: wire.ChannelGeneration | None = None
        try:
            self._dir = wire.prepare_channel_directory(base, self.channel)
            self._sock.setblocking(False)
            _set_buffer(self._sock, socket.SO_RCVBUF)
            _set_buffer(self._sock, socket.SO_SNDBUF)
            self._bind()
            self._generation = wire.ChannelGeneration(self._dir / wire.GENERATION_FILE)
            self._generation.bump()
        except OSError as exc:
            self._close_resources()
            raise UnixCanError(f"cannot open {self.channel_info}: {exc}") from exc
        except BaseException:
            self._close_resources()
            raise
        self._fileno = self._sock.fileno()
        self._peers: list[bytes] = []
        self._targets: list[bytes] = []
        self._generation_seen = b""
        self._dir_mtime_ns = -1
        self._next_audit_ns = 0
        self._rescan()
        try:
            super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)
        except BaseException:
            self._close_resources()
            raise
        self._atexit_hook = functools.partial(_shutdown_at_exit, weakref.ref(self))
        atexit.register(self._atexit_hook)

    def _bind(self) -> None:
        while True:
            self._sender_id = int.from_bytes(os.urandom(8), "little")
            self._name = wire.socket_name(self._owner_pid, self._sender_id)
            self._path = os.fsencode(self._dir / self._name)
            try:
                self._sock.bind(self._path)
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE:
                    raise
            else:
                return

    @property
    def stats(self) -> UnixCanStats:
        """Snapshot of this instance's counters."""
        with self._send_lock:
            if not self._is_shutdown:
                self._refresh_peers()
            return UnixCanStats(
                frames_sent=self._frames_sent,
                frames_received=self._frames_received,
                send_dropped=self._send_dropped,
                receive_gaps=self._receive_gaps,
                peers_now=len(self._peers),
                stale_peers_removed=self._stale_removed,
                malformed_received=self._malformed,
            )

    @property
    def state(self) -> BusState:
        """``ACTIVE`` while open, ``ERROR`` after shutdown; it cannot be set."""
        return BusState.ERROR if self._is_shutdown else BusState.ACTIVE

    @state.setter
    def state(self, new_state: BusState) -> None:
        raise NotImplementedError(f"{self.channel_info}: the state cannot be set")

    def fileno(self) -> int:
        """File descriptor that becomes readable when a frame is queued."""
        return self._fileno

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Broadcast a frame to every other bus instance on the channel.

        Args:
            msg: Frame to send.
            timeout: Ignored: sending never blocks; full peer queues drop the frame.

        Raises:
            UnixCanFrameError: If the frame cannot exist on CAN (id, dlc, length, flags).
            can.CanOperationError: If the bus is shut down.
        """
        with self._send_lock:
            if self._is_shutdown:
                raise can.CanOperationError(f"{self.channel_info} is shut down")
            self._refresh_peers()
            datagram = wire.encode(msg, self._sender_id, self._sequence, time.time())
            self._sequence = (self._sequence + 1) % wire.SEQUENCE_MODULUS
            self._frames_sent += 1
            sendto = self._sock.sendto
            gone: list[tuple[bytes, int]] = []
            for path in self._targets:
                try:
                    sendto(datagram, path)
                except OSError as exc:
                    if exc.errno in _PEER_GONE:
                        gone.append((path, exc.errno))
                    else:
                        self._send_dropped += 1
                        if exc.errno not in _QUEUE_FULL:
                            LOG.debug("%s: sending to %r failed: %s", self, path, exc)
            if gone:
                self._forget(gone)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline_s = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._is_shutdown:
                raise can.CanOperationError(f"{self.channel_info} is shut down")
            try:
                datagram = self._sock.recv(wire.MAX_DATAGRAM_BYTES + 1)
            except BlockingIOError:
                remaining_s = None if deadline_s is None else deadline_s - time.monotonic()
                if remaining_s is not None and remaining_s <= 0:
                    return None, False
                self._wait_readable(remaining_s)
                continue
            except OSError as exc:
                raise can.CanOperationError(f"{self.channel_info}: receive failed: {exc}") from exc
            decoded = wire.decode(datagram, self.channel)
            if decoded is None:
                self._malformed += 1
                continue
            sender_id, sequence, msg = decoded
            self._frames_received += 1
            self._count_gap(sender_id, sequence)
            if sender_id == self._sender_id:
                msg.is_rx = False
            return msg, False

    def _wait_readable(self, timeout_s: float | None) -> None:
        if self._fileno < _FD_SETSIZE:  # select keeps sub-millisecond timeouts, poll does not
            select.select((self._fileno,), (), (), timeout_s)
        else:
            poller = select.poll()
            poller.register(self._fileno, select.POLLIN)
            poller.poll(None if timeout_s is None else timeout_s * 1000.0)

    def _count_gap(self, sender_id: int, sequence: int) -> None:
        last = self._last_sequence.get(sender_id)
        self._last_sequence[sender_id] = sequence
        if last is None:
            return
        step = (sequence - last) % wire.SEQUENCE_MODULUS
        if 0 < step < wire.SEQUENCE_MODULUS // 2:
            self._receive_gaps += step - 1

    def _refresh_peers(self) -> None:
        assert self._generation is not None
        if self._generation.snapshot() != self._generation_seen:
            self._rescan()
            return
        now_ns = time.monotonic_ns()
        if now_ns >= self._next_audit_ns:
            self._next_audit_ns = now_ns + _AUDIT_PERIOD_NS
            with contextlib.suppress(OSError):
                if os.stat(self._dir).st_mtime_ns != self._dir_mtime_ns:
                    self._rescan()

    def _rescan(self) -> None:
        assert self._generation is not None
        # Read both change marks before listing, so that a change during the listing
        # triggers another scan instead of being lost.
        self._generation_seen = self._generation.snapshot()
        try:
            self._dir_mtime_ns = os.stat(self._dir).st_mtime_ns
            with os.scandir(self._dir) as entries:
                names = sorted(
                    entry.name
                    for entry in entries
                    if entry.name.endswith(wire.SOCKET_SUFFIX) and entry.name != self._name
                )
        except OSError as exc:
            LOG.warning("%s: cannot list peers: %s", self, exc)
            return
        self._peers = [os.fsencode(self._dir / name) for name in names]
        self._targets = [*self._peers, self._path] if self._receive_own else self._peers

    def _forget(self, gone: list[tuple[bytes, int]]) -> None:
        removed = False
        for path, error in gone:
            if error == errno.ECONNREFUSED and path != self._path and wire.socket_owner_gone(path):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(path)
                    self._stale_removed += 1
                    removed = True
                    LOG.info("%s: removed stale socket %r", self, path)
        gone_paths = {path for path, _ in gone}
        self._peers = [path for path in self._peers if path not in gone_paths]
        self._targets = [path for path in self._targets if path not in gone_paths]
        if removed and self._generation is not None:
            self._generation.bump()

    def flush_tx_buffer(self) -> None:
        """Nothing to flush: frames are handed to the peers' queues at once."""

    def shutdown(self) -> None:
        """Close the socket and remove its file; safe to call more than once."""
        if self._is_shutdown:
            return
        super().shutdown()
        atexit.unregister(self._atexit_hook)
        with self._send_lock:
            self._close_resources()

    def _close_resources(self) -> None:
        self._sock.close()
        owner = os.getpid() == self._owner_pid  # a forked child must leave its parent's socket
        path = getattr(self, "_path", None)
        if owner and path is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
        if self._generation is not None:
            if owner:
                with contextlib.suppress(OSError):
                    self._generation.bump()
            self._generation.close()
            self._generation = None

    @staticmethod
    def _detect_available_configs() -> Sequence[AutoDetectedConfig]:
        """Channels that have at least one socket in the default directory."""
        base = default_directory()
        configs: list[AutoDetectedConfig] = []
        with contextlib.suppress(OSError), os.scandir(base) as channels:
            for entry in sorted(channels, key=lambda channel_entry: channel_entry.name):
                if entry.is_dir(follow_symlinks=False) and any(
                    name.endswith(wire.SOCKET_SUFFIX) for name in os.listdir(entry.path)
                ):
                    configs.append({"interface": "unixcan", "channel": entry.name})
        return configs
