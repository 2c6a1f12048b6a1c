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

Who can send: whoever can write a socket file on the channel, i.e. who can enter its directory.
Channel directories are made 0700 and sockets and ``.generation`` 0600, whatever the umask, so a
channel is this user's alone; a directory that is not this user's, or that its group or
everyone may write, is refused (`UnixCanDirectoryError`), since whoever may write it could
send on its channels or take their names. ``shared_group=True`` (or ``UNIXCAN_SHARED_GROUP=1``)
shares the channels with the directory's group instead: 0770 and 0660, the group set to the
parent directory's, a group-writable directory (or one of a group member or root) accepted;
a world-writable one never is.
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
import stat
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
from transports.errors import (
    UnixCanChannelError,
    UnixCanDirectoryError,
    UnixCanError,
    UnixCanFrameError,
)
from transports.unixcan_wire import ENV_DIRECTORY, default_directory

__all__ = [
    "ENV_DIRECTORY",
    "ENV_SHARED_GROUP",
    "UnixCanBus",
    "UnixCanChannelError",
    "UnixCanDirectoryError",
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
ENV_SHARED_GROUP: Final = "UNIXCAN_SHARED_GROUP"
_YES: Final = frozenset({"1", "true", "yes", "on"})
_NO: Final = frozenset({"", "0", "false", "no", "off"})


@dataclass(frozen=True, slots=True)
class _Access:
    """Who may use the channels: this user only, or also the directory's group."""

    shared: bool

    @property
    def dir_mode(self) -> int:
        return 0o770 if self.shared else 0o700

    @property
    def file_mode(self) -> int:
        return 0o660 if self.shared else 0o600


def _shared_group(value: object) -> bool:
    """The ``shared_group`` argument, else ``$UNIXCAN_SHARED_GROUP``, as a yes/no."""
    source = "shared_group"
    if value is None:
        value, source = os.environ.get(ENV_SHARED_GROUP, ""), ENV_SHARED_GROUP
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _YES or text in _NO:
        return text in _YES
    raise UnixCanDirectoryError(
        f"unixcan {source}={value!r} is not a yes/no value: 1 shares the channels with the "
        f"directory's group, 0 (the default) keeps them yours alone"
    )


def _directory_problem(info: os.stat_result, access: _Access) -> str | None:
    """Why a directory with ``info`` must not hold this user's channels, or None."""
    if stat.S_ISLNK(info.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(info.st_mode):
        return "is not a directory"
    me = os.geteuid()
    mode = stat.S_IMODE(info.st_mode)
    if access.shared:
        trusted = info.st_uid in {me, 0} or info.st_gid in {os.getegid(), *os.getgroups()}
        if not trusted:
            return (f"is owned by uid {info.st_uid} and group {info.st_gid}, neither you "
                    f"(uid {me}) nor a group of yours")
    elif info.st_uid != me:
        return (f"is owned by uid {info.st_uid}, not by you (uid {me}): its owner could "
                f"send on every channel in it; use a directory of your own")
    if mode & stat.S_IWOTH:
        return (f"is writable by everyone (mode {mode:04o}): anyone could send on its channels "
                f"or take their names; chmod 700 it, or use a directory of your own")
    if mode & stat.S_IWGRP and not access.shared:
        return (f"is writable by its group (mode {mode:04o}): the group could send on its "
                f"channels; chmod 700 it, or set {ENV_SHARED_GROUP}=1 to share the channels "
                f"with that group on purpose")
    return None


def _make_directories(path: Path, access: _Access) -> None:
    """Create ``path`` and its missing parents with exactly ``access.dir_mode``."""
    missing: list[Path] = []
    probe = path
    while not os.path.lexists(probe) and probe != probe.parent:
        missing.append(probe)
        probe = probe.parent
    for directory in reversed(missing):
        try:
            os.mkdir(directory, access.dir_mode)
        except FileExistsError:
            continue  # made by another process meanwhile: checked like any other
        os.chmod(directory, access.dir_mode)  # the umask may have taken bits away


def _prepare_base(base: Path, source: str, access: _Access) -> os.stat_result:
    """Create the parent of the channels if needed and check that it is safe to use."""
    if not os.path.lexists(base):
        _make_directories(base, access)
    info = os.stat(base) if source != "the default directory" else os.lstat(base)
    problem = _directory_problem(info, access)
    if problem is not None:
        raise UnixCanDirectoryError(f"unixcan directory {base} ({source}) {problem}")
    return info


def _prepare_channel_directory(base: Path, base_info: os.stat_result, channel: str,
                               access: _Access) -> Path:
    """Create ``base/channel`` with the access mode, or check and adjust an existing one."""
    path = base / channel
    try:
        os.mkdir(path, access.dir_mode)
    except FileExistsError:
        pass
    else:
        os.chmod(path, access.dir_mode)
        if access.shared and base_info.st_gid != os.lstat(path).st_gid:
            with contextlib.suppress(PermissionError):  # not a member: the owner's group stays
                os.chown(path, -1, base_info.st_gid)
    info = os.lstat(path)
    problem = _directory_problem(info, access)
    if problem is not None:
        raise UnixCanDirectoryError(f"unixcan channel directory {path} {problem}")
    if info.st_uid == os.geteuid() and stat.S_IMODE(info.st_mode) != access.dir_mode:
        os.chmod(path, access.dir_mode)  # e.g. 0755 from an older version: nobody could write
    return path


def _prepare_generation_file(channel_dir: Path, access: _Access) -> None:
    """Create ``.generation`` with the access mode (or fix an own one's), refusing links."""
    path = channel_dir / wire.GENERATION_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC,
                     access.file_mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise UnixCanDirectoryError(f"unixcan file {path} is a symbolic link") from exc
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise UnixCanDirectoryError(f"unixcan file {path} is not a regular file")
        if info.st_uid == os.geteuid():
            if stat.S_IMODE(info.st_mode) != access.file_mode:
                os.fchmod(fd, access.file_mode)
            _share_with_directory_group(path, fd, channel_dir, access)
        elif not access.shared:
            raise UnixCanDirectoryError(f"unixcan file {path} is owned by uid {info.st_uid}, "
                                        f"not by you (uid {os.geteuid()})")
    finally:
        os.close(fd)


def _share_with_directory_group(path: Path, fd: int | None, channel_dir: Path,
                                access: _Access) -> None:
    if not access.shared:
        return
    gid = os.stat(channel_dir).st_gid
    with contextlib.suppress(PermissionError):
        if fd is not None:
            os.fchown(fd, -1, gid)
        else:
            os.chown(path, -1, gid)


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


def _connect(path: bytes) -> socket.socket | None:
    """A non-blocking datagram socket connected to the socket at ``path``, None if there is
    none to connect to."""
    link = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        link.setblocking(False)
        _set_buffer(link, socket.SO_SNDBUF)
        link.connect(path)
    except OSError:
        link.close()
        return None
    return link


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
        shared_group: bool | str | None = None,
        **kwargs: Any,
    ) -> None:
        """Open the bus.

        Args:
            channel: Channel name, a plain file name such as ``"bench"``.
            can_filters: Software filters, as for every python-can bus.
            receive_own_messages: Also deliver this instance's own frames to it.
            directory: Parent directory of the channels; default `default_directory()`.
            shared_group: Share the channels with the directory's group (0770/0660) instead of
                keeping them this user's (0700/0600); None: ``$UNIXCAN_SHARED_GROUP`` (``1``
                or ``0``, default ``0``).
            **kwargs: Other python-can settings (bitrate, fd, ...), accepted and ignored.

        Raises:
            UnixCanChannelError: If the channel name is unusable.
            UnixCanDirectoryError: If the directory is not this user's or may be written by
                others (see the module's trust model), or ``shared_group`` is not yes/no.
            UnixCanError: If the directory or the socket cannot be set up.
        """
        access = _Access(_shared_group(shared_group))
        if directory is not None:
            base, source = Path(directory), "the directory argument"
        elif os.environ.get(ENV_DIRECTORY):
            base, source = default_directory(), f"from {ENV_DIRECTORY}"
        else:
            base, source = default_directory(), "the default directory"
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
            base_info = _prepare_base(base, source, access)
            self._dir = _prepare_channel_directory(base, base_info, self.channel, access)
            _prepare_generation_file(self._dir, access)
            self._sock.setblocking(False)
            _set_buffer(self._sock, socket.SO_RCVBUF)
            _set_buffer(self._sock, socket.SO_SNDBUF)
            self._bind()
            os.chmod(self._path, access.file_mode)  # connecting needs write permission on it
            _share_with_directory_group(Path(os.fsdecode(self._path)), None, self._dir, access)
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
        self._links: dict[bytes, socket.socket | None] = {}
        self._sends: list[tuple[bytes, socket.socket | None]] = []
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
            for path, link in self._sends:
                try:
                    if link is None:
                        sendto(datagram, path)
                    else:
                        link.send(datagram)
                except OSError as exc:
                    if exc.errno in _PEER_GONE:
                        gone.append((path, exc.errno))
                    else:
                        self._send_dropped += 1
                        if exc.errno not in _QUEUE_FULL:
                            LOG.debug("%s: sending to %r failed: %s", self, path, exc)
            if gone:
                self._forget(gone)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Same as :meth:`can.BusABC.recv`; without filters set (every frame matches) it
        returns what the socket gives at once, without the generic loop's bookkeeping: the
        receive's own deadline is the only one."""
        if self._filters is not None:
            return super().recv(timeout)
        return self._recv_internal(timeout)[0]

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
        self._link([*self._peers, self._path] if self._receive_own else self._peers)

    def _link(self, targets: list[bytes]) -> None:
        """Send to ``targets`` from now on, each through a socket connected to it (kept for
        a target that stays): a connected socket's send skips the path lookup a ``sendto``
        makes, 2.1 instead of 3.5 µs a datagram here. A target that cannot be connected to
        (it went meanwhile) is sent to with ``sendto``, whose error then says what became of
        it."""
        old = self._links
        links: dict[bytes, socket.socket | None] = {}
        for path in targets:
            link = old.pop(path, None)
            links[path] = link if link is not None else _connect(path)
        for link in old.values():
            if link is not None:
                link.close()
        self._links = links
        self._sends = list(links.items())
        self._targets = targets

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
        self._link([path for path in self._targets if path not in gone_paths])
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
        for link in getattr(self, "_links", {}).values():
            if link is not None:
                link.close()
        self._links, self._sends = {}, []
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
