"""Processes of a bench session: one process group, dying with their parent, no stale sockets.

- :class:`ProcessGroup` starts every child in one new process group (the first child leads
  it), so the whole session can be signalled at once and nothing survives the teardown;
- :func:`die_with_parent` makes a child end when the process that started it disappears
  (Linux ``PR_SET_PDEATHSIG``, plus a check that the parent is still the one expected);
- :func:`raise_unix_dgram_qlen` deepens the per-socket queue of Unix datagram sockets where
  permitted (root on Linux), so a ``unixcan`` receiver may stall longer without losing frames;
- :func:`remove_unixcan_channel` removes a channel's socket files of dead processes and the
  channel directory once it is empty;
- :class:`MachineLock` lets one real-time session at a time run on the machine: two would
  compete for the same CPUs at real-time priority and spoil each other's timing.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Final

QLEN_PATH: Final = Path("/proc/sys/net/unix/max_dgram_qlen")
LOCK_PATH: Final = Path(tempfile.gettempdir()) / "broach-realtime.lock"
LOCK_POLL_S: Final = 0.1
VCAN0_PATH: Final = Path("/sys/class/net/vcan0")
PR_SET_PDEATHSIG: Final = 1


def vcan0_present() -> bool:
    """The SocketCAN interface vcan0 exists on this machine."""
    return VCAN0_PATH.exists()


def die_with_parent(parent_pid: int) -> None:
    """End this process with SIGTERM when ``parent_pid`` (its parent) ends; Linux only."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent is gone already
        os.kill(os.getpid(), signal.SIGTERM)


@dataclass
class QlenChange:
    """What :func:`raise_unix_dgram_qlen` did; :meth:`restore` undoes it."""

    before: int | None
    after: int | None
    note: str

    def restore(self) -> None:
        """Put the old value back, unless someone else changed it since."""
        if self.before is None or self.after is None or self.before == self.after:
            return
        with contextlib.suppress(OSError, ValueError):
            if int(QLEN_PATH.read_text()) == self.after:
                QLEN_PATH.write_text(f"{self.before}\n")

    def as_dict(self) -> dict[str, object]:
        """JSON-ready values."""
        return {"before": self.before, "during_session": self.after, "note": self.note}


def raise_unix_dgram_qlen(min_qlen: int) -> QlenChange:
    """Set ``net.unix.max_dgram_qlen`` to at least ``min_qlen`` when permitted.

    The value applies to sockets created afterwards; existing sockets keep theirs.
    """
    try:
        before = int(QLEN_PATH.read_text())
    except (OSError, ValueError):
        return QlenChange(None, None, f"{QLEN_PATH} not readable: queue depth unknown")
    if before >= min_qlen:
        return QlenChange(before, before, f"net.unix.max_dgram_qlen already {before}")
    try:
        QLEN_PATH.write_text(f"{min_qlen}\n")
    except OSError as exc:
        return QlenChange(before, before, f"net.unix.max_dgram_qlen stays {before} (cannot "
                          f"raise it to {min_qlen}: {exc.strerror}); a receiver that stalls "
                          f"for more than about {before} frames loses frames")
    return QlenChange(before, min_qlen, f"net.unix.max_dgram_qlen raised from {before} to "
                      f"{min_qlen} for the session")


def remove_unixcan_channel(directory: Path, channel: str) -> list[str]:
    """Remove socket files of dead processes on a channel, then the directory if empty.

    Returns:
        The names of the socket files removed.
    """
    from transports.unixcan_wire import GENERATION_FILE, SOCKET_SUFFIX, socket_owner_gone

    channel_dir = directory / channel
    removed: list[str] = []
    with contextlib.suppress(OSError):
        for entry in os.scandir(channel_dir):
            if entry.name.endswith(SOCKET_SUFFIX) and socket_owner_gone(os.fsencode(entry.path)):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(entry.path)
                    removed.append(entry.name)
        if os.listdir(channel_dir) == [GENERATION_FILE]:
            os.unlink(channel_dir / GENERATION_FILE)
            channel_dir.rmdir()
    return removed


class MachineLock:
    """An exclusive ``flock`` on a lock file; the kernel releases it if the holder dies."""

    def __init__(self, path: Path = LOCK_PATH) -> None:
        self.path = path
        self._fd: int | None = None

    def acquire(self, timeout_s: float, stop: threading.Event | None = None) -> float:
        """Take the lock, waiting up to ``timeout_s``; return how long it waited, s.

        Raises:
            TimeoutError: Another session held it all that time (or ``stop`` was set).
        """
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        waiter = stop or threading.Event()
        started_s = time.monotonic()
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                waited_s = time.monotonic() - started_s
                if waited_s >= timeout_s or waiter.wait(LOCK_POLL_S):
                    os.close(fd)
                    raise TimeoutError(f"another real-time session held {self.path} for "
                                       f"{waited_s:.0f} s") from None
                continue
            self._fd = fd
            return time.monotonic() - started_s

    def release(self) -> None:
        """Let the next session run; safe to call twice."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def group_members(pgid: int) -> list[int]:
    """Processes of process group ``pgid`` still alive (from ``/proc``; empty elsewhere)."""
    members: list[int] = []
    with contextlib.suppress(OSError):
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit():
                continue
            with contextlib.suppress(OSError, ValueError, IndexError):
                stat = Path(entry.path, "stat").read_text()
                fields = stat[stat.rindex(")") + 2:].split()
                if int(fields[2]) == pgid and fields[0] != "Z":
                    members.append(int(entry.name))
    return members


class ProcessGroup:
    """Children of one session, all in one process group led by the first."""

    def __init__(self) -> None:
        self.pgid: int | None = None
        self.children: dict[str, subprocess.Popen[bytes]] = {}
        self._outputs: list[IO[bytes]] = []

    def spawn(self, name: str, argv: Sequence[str], output: Path | None = None,
              env: dict[str, str] | None = None, own_group: bool = True) -> subprocess.Popen[bytes]:
        """Start ``argv`` as child ``name``; its stdout and stderr go to ``output``.

        ``own_group=False`` keeps the child in this process's group (e.g. a terminal program
        that needs the keyboard); it is still signalled by :meth:`terminate`.
        """
        if name in self.children:
            raise ValueError(f"a child called {name!r} exists already")
        stream: IO[bytes] | None = None
        if output is not None:
            stream = output.open("wb")
            self._outputs.append(stream)
        group = (self.pgid if self.pgid is not None else 0) if own_group else None
        child = subprocess.Popen(
            list(argv), stdin=subprocess.DEVNULL if own_group else None, stdout=stream,
            stderr=subprocess.STDOUT if stream is not None else None, env=env,
            process_group=group,
        )
        if own_group and self.pgid is None:
            self.pgid = child.pid
        self.children[name] = child
        return child

    def alive(self, name: str) -> bool:
        """Child ``name`` is still running."""
        child = self.children.get(name)
        return child is not None and child.poll() is None

    def signal(self, name: str, sig: int) -> None:
        """Send ``sig`` to child ``name`` if it still runs."""
        child = self.children.get(name)
        if child is not None and child.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                child.send_signal(sig)

    def terminate(self, name: str, timeout_s: float) -> int | None:
        """SIGTERM child ``name``, SIGKILL it after ``timeout_s``; return its exit code."""
        child = self.children.get(name)
        if child is None:
            return None
        self.signal(name, signal.SIGTERM)
        try:
            return child.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.signal(name, signal.SIGKILL)
            return child.wait(timeout_s)

    def close(self, timeout_s: float) -> None:
        """Terminate every child still running, then anything left in the process group."""
        for name in list(self.children):
            self.terminate(name, timeout_s)
        if self.pgid is not None:
            for pid in group_members(self.pgid):
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, signal.SIGKILL)
        for stream in self._outputs:
            stream.close()
        self._outputs.clear()

    def pids(self) -> dict[str, int]:
        """Process ID of every child."""
        return {name: child.pid for name, child in self.children.items()}

    def exit_codes(self) -> dict[str, int | None]:
        """Exit code of every child (negative: killed by that signal; None: running)."""
        return {name: child.poll() for name, child in self.children.items()}
