"""Processes of a bench session: one process group, dying with their parent, no stale sockets.

- :class:`ProcessGroup` starts every child in one new process group (the first child leads
  it), so the whole session can be signalled at once and nothing survives the teardown;
- :func:`die_with_parent` makes a child end when the process that started it disappears
  (Linux ``PR_SET_PDEATHSIG``, plus a check that the parent is still the one expected);
- :func:`remove_unixcan_channel` removes a channel's socket files of dead processes and the
  channel directory once it is empty.

What a session changes on the host and keeps per user (the lock, the queue depth) is in
:mod:`rig.host_state`.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Final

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


# ------------------------------------------------------------------ per-user runtime directory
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
              env: dict[str, str] | None = None, own_group: bool = True,
              pipe_stdout: bool = False) -> subprocess.Popen[bytes]:
        """Start ``argv`` as child ``name``; its stdout and stderr go to ``output``.

        ``own_group=False`` keeps the child in this process's group (e.g. a terminal program
        that needs the keyboard); it is still signalled by :meth:`terminate`.
        ``pipe_stdout`` gives the caller the child's stdout (``child.stdout``; no ``output``).
        """
        if pipe_stdout and output is not None:
            raise ValueError("pipe_stdout and output exclude each other")
        if name in self.children:
            raise ValueError(f"a child called {name!r} exists already")
        stream: IO[bytes] | None = None
        if output is not None:
            stream = output.open("wb")
            self._outputs.append(stream)
        group = (self.pgid if self.pgid is not None else 0) if own_group else None
        child = subprocess.Popen(
            list(argv), stdin=subprocess.DEVNULL if own_group else None,
            stdout=subprocess.PIPE if pipe_stdout else stream,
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
