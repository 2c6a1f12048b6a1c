"""What a bench session keeps per user and changes on the host, and how it puts it back.

- :func:`runtime_directory` is this user's private directory for session state (the lock,
  the queue-depth record), created 0700 and checked for owner and mode;
- :class:`MachineLock` lets one real-time session of this user at a time run on the machine:
  two would compete for the same CPUs at real-time priority and spoil each other's timing. It
  lives in :func:`runtime_directory`, so no other user can take it, and says who holds it;
- :func:`raise_unix_dgram_qlen` deepens the per-socket queue of Unix datagram sockets where
  permitted (root on Linux), so a ``unixcan`` receiver may stall longer without losing frames;
  the host's value is recorded first and put back by the last session to end, or, after a
  session that was killed, by the next one to start (:func:`session_queue_depth` wraps it
  around opening a session's bus).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import stat
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

from rig.errors import RigError

QLEN_PATH: Final = Path("/proc/sys/net/unix/max_dgram_qlen")
SESSION_QLEN: Final = 4096
"""Queue depth every session asks for on ``unixcan``, frames per receiving socket."""
RUNTIME_SUBDIR: Final = "broach"
FALLBACK_RUNTIME_PARENT: Final = Path("/tmp")
LOCK_FILE: Final = "realtime.lock"
QLEN_RECORD_FILE: Final = "max_dgram_qlen.json"
QLEN_MUTEX_FILE: Final = "max_dgram_qlen.lock"
QLEN_SESSIONS_FILE: Final = "max_dgram_qlen.sessions"
PRIVATE_DIR_MODE: Final = 0o700
PRIVATE_FILE_MODE: Final = 0o600
LOCK_POLL_S: Final = 0.1
HOLDER_MAX_BYTES: Final = 4096
_OPEN_PRIVATE: Final = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC


class RuntimeDirError(RigError, RuntimeError):
    """The per-user runtime directory or a file in it is unsafe or unusable; the message names
    the path, what is wrong and what to do."""


def _private_dir_problem(path: Path, info: os.stat_result) -> str | None:
    """Why ``path`` cannot be this user's private directory, or None if it can."""
    if stat.S_ISLNK(info.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(info.st_mode):
        return "is not a directory"
    if info.st_uid != os.geteuid():
        return f"is owned by uid {info.st_uid}, not by you (uid {os.geteuid()})"
    if stat.S_IMODE(info.st_mode) & 0o077:
        return f"has mode {stat.S_IMODE(info.st_mode):04o}, open to other users (needs 0700)"
    return None


def runtime_directory() -> Path:
    """This user's private directory for session state, created 0700 if missing.

    ``$XDG_RUNTIME_DIR/broach`` when ``XDG_RUNTIME_DIR`` is set and is a directory of this
    user's that no other user can enter (as the XDG specification requires), else
    ``/tmp/broach-<uid>``.

    Raises:
        RuntimeDirError: The directory exists but is not this user's own 0700 directory (a
            symbolic link, another owner, group or world access), or cannot be created.
    """
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    parent: Path | None = None
    if runtime and os.path.isabs(runtime):
        with contextlib.suppress(OSError):
            if _private_dir_problem(Path(runtime), os.stat(runtime)) is None:
                parent = Path(runtime)
    path = (parent / RUNTIME_SUBDIR if parent is not None
            else FALLBACK_RUNTIME_PARENT / f"broach-{os.geteuid()}")
    try:
        os.mkdir(path, PRIVATE_DIR_MODE)
    except FileExistsError:
        pass
    except OSError as exc:
        raise RuntimeDirError(f"cannot create the runtime directory {path}: "
                              f"{exc.strerror or exc}") from exc
    else:
        os.chmod(path, PRIVATE_DIR_MODE)  # whatever the umask left
    problem = _private_dir_problem(path, os.lstat(path))
    if problem is not None:
        raise RuntimeDirError(f"the runtime directory {path} {problem}: another user could "
                              f"take or fake the session state in it; remove it (or set "
                              f"XDG_RUNTIME_DIR to a 0700 directory of yours)")
    return path


def _open_private_file(path: Path, what: str) -> int:
    """Open (creating 0600) a regular file of this user's, refusing symbolic links."""
    try:
        fd = os.open(path, _OPEN_PRIVATE, PRIVATE_FILE_MODE)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise RuntimeDirError(f"the {what} {path} is a symbolic link; refused (remove "
                                  f"it)") from exc
        raise RuntimeDirError(f"cannot open the {what} {path}: {exc.strerror or exc}") from exc
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode) or info.st_uid != os.geteuid():
        os.close(fd)
        raise RuntimeDirError(f"the {what} {path} is not a regular file of yours; refused "
                              f"(remove it)")
    if stat.S_IMODE(info.st_mode) != PRIVATE_FILE_MODE:
        os.fchmod(fd, PRIVATE_FILE_MODE)
    return fd


# ------------------------------------------------------------------ net.unix.max_dgram_qlen
def _read_qlen(path: Path) -> int:
    return int(path.read_text())


@dataclass(frozen=True)
class _QlenRecord:
    original: int
    raised_to: int


def _read_record(directory: Path) -> _QlenRecord | None:
    try:
        fd = os.open(directory / QLEN_RECORD_FILE, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        values = json.loads(os.read(fd, HOLDER_MAX_BYTES))
        record = _QlenRecord(int(values["original"]), int(values["raised_to"]))
    except (OSError, ValueError, TypeError, KeyError):
        return None
    finally:
        os.close(fd)
    return record


def _write_record(directory: Path, record: _QlenRecord) -> None:
    """Write the record atomically (a killed writer leaves the old one or none)."""
    scratch = directory / f"{QLEN_RECORD_FILE}.{os.getpid()}"
    with contextlib.suppress(FileNotFoundError):
        os.unlink(scratch)
    fd = os.open(scratch, _OPEN_PRIVATE | os.O_EXCL | os.O_TRUNC, PRIVATE_FILE_MODE)
    try:
        os.write(fd, json.dumps({"original": record.original,
                                 "raised_to": record.raised_to}).encode())
    finally:
        os.close(fd)
    os.replace(scratch, directory / QLEN_RECORD_FILE)


def _restore_recorded(directory: Path, qlen_path: Path) -> None:
    """Put the recorded original back unless someone else changed the value since."""
    record = _read_record(directory)
    if record is None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(directory / QLEN_RECORD_FILE)  # unreadable: no original to go back to
        return
    try:
        if _read_qlen(qlen_path) == record.raised_to:
            qlen_path.write_text(f"{record.original}\n")
    except (OSError, ValueError):
        return  # kept: a later session with the permission puts it back
    with contextlib.suppress(FileNotFoundError):
        os.unlink(directory / QLEN_RECORD_FILE)


@contextlib.contextmanager
def _qlen_mutex(directory: Path) -> Iterator[None]:
    fd = _open_private_file(directory / QLEN_MUTEX_FILE, "queue depth lock")
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


@dataclass
class _QlenHold:
    """A session's share of a raised queue depth: a shared ``flock`` while it runs."""

    directory: Path
    qlen_path: Path
    sessions_fd: int

    def release(self) -> None:
        """End the share; the last session to end restores the host's value.

        If the directory became unusable meanwhile, the record stays for the next session.
        """
        try:
            with _qlen_mutex(self.directory):
                try:
                    fcntl.flock(self.sessions_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    pass  # others still run: the last of them restores it
                else:
                    _restore_recorded(self.directory, self.qlen_path)
        except (RuntimeDirError, OSError):
            pass
        finally:
            os.close(self.sessions_fd)


@dataclass
class QlenChange:
    """What :func:`raise_unix_dgram_qlen` did; :meth:`restore` undoes it."""

    before: int | None
    after: int | None
    note: str
    hold: _QlenHold | None = field(default=None, repr=False)

    def restore(self) -> None:
        """End this session's share; the last one to end puts the host's value back, unless
        someone else changed it since. Safe to call twice."""
        hold, self.hold = self.hold, None
        if hold is not None:
            hold.release()

    def as_dict(self) -> dict[str, object]:
        """JSON-ready values."""
        return {"before": self.before, "during_session": self.after, "note": self.note}


def raise_unix_dgram_qlen(min_qlen: int, qlen_path: Path | None = None,
                          state_dir: Path | None = None) -> QlenChange:
    """Set ``net.unix.max_dgram_qlen`` to at least ``min_qlen`` when permitted.

    The value applies to sockets created afterwards; existing sockets keep theirs. Before
    changing it, the host's value is recorded in ``state_dir`` (default
    :func:`runtime_directory`) and the session takes a shared ``flock`` there, released by
    :meth:`QlenChange.restore` or by the kernel when the process dies. The last session to end
    puts the recorded value back; a session that starts while none runs first puts back what
    a killed one left, so the host is left as found even after SIGKILL.

    Args:
        min_qlen: Queue depth wanted, frames per socket (1 or more).
        qlen_path: The sysctl file (default ``/proc/sys/net/unix/max_dgram_qlen``).
        state_dir: Directory of the record and the locks.

    Raises:
        ValueError: ``min_qlen`` is not a positive number of frames.
    """
    if min_qlen < 1:
        raise ValueError(f"min_qlen must be >= 1 frame, got {min_qlen}")
    path = qlen_path or QLEN_PATH
    try:
        before = _read_qlen(path)
    except (OSError, ValueError):
        return QlenChange(None, None, f"{path} not readable: queue depth unknown")
    try:
        directory = state_dir or runtime_directory()
        with _qlen_mutex(directory):
            return _raise_locked(min_qlen, path, directory)
    except (RuntimeDirError, OSError) as exc:
        if before >= min_qlen:
            return QlenChange(before, before, f"net.unix.max_dgram_qlen already {before}")
        return QlenChange(before, before, _stays(before, min_qlen, f"cannot record its value: "
                                                 f"{exc}"))


def _stays(before: int, min_qlen: int, why: str) -> str:
    return (f"net.unix.max_dgram_qlen stays {before} (cannot raise it to {min_qlen}: {why}); "
            f"a receiver that stalls for more than about {before} frames loses frames")


def _raise_locked(min_qlen: int, path: Path, directory: Path) -> QlenChange:
    sessions_fd = _open_private_file(directory / QLEN_SESSIONS_FILE, "queue depth session file")
    try:
        try:
            fcntl.flock(sessions_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pass  # other sessions run: what is recorded is theirs
        else:
            _restore_recorded(directory, path)  # left by a session that was killed
        fcntl.flock(sessions_fd, fcntl.LOCK_SH)
        before = _read_qlen(path)
        hold = _QlenHold(directory, path, sessions_fd)
        if before >= min_qlen:
            return QlenChange(before, before, f"net.unix.max_dgram_qlen already {before}", hold)
        recorded = _read_record(directory)
        _write_record(directory, _QlenRecord(recorded.original if recorded else before,
                                             min_qlen))
        try:
            path.write_text(f"{min_qlen}\n")
        except OSError as exc:
            if recorded is None:
                os.unlink(directory / QLEN_RECORD_FILE)
            else:
                _write_record(directory, recorded)
            os.close(sessions_fd)
            return QlenChange(before, before, _stays(before, min_qlen, exc.strerror or str(exc)))
    except BaseException:
        with contextlib.suppress(OSError):
            os.close(sessions_fd)
        raise
    return QlenChange(before, min_qlen, f"net.unix.max_dgram_qlen raised from {before} to "
                      f"{min_qlen} for the session", hold)


_qlen_noted = False


@contextlib.contextmanager
def session_queue_depth(interface: object, command: str,
                        min_qlen: int = SESSION_QLEN) -> Iterator[QlenChange | None]:
    """Around opening a session's bus: on ``unixcan``, sockets created inside get ``min_qlen``.

    The host's value is raised for the ``with`` block only (each socket keeps the depth it was
    created with) and put back as :func:`raise_unix_dgram_qlen` describes. Where it cannot be
    raised (no permission, ``/proc/sys`` read-only) this says so once per process on stderr,
    prefixed by ``command``, and carries on. Other interfaces: nothing happens, yields None.
    """
    global _qlen_noted
    if interface != "unixcan":
        yield None
        return
    change = raise_unix_dgram_qlen(min_qlen)
    try:
        if change.after is None:
            short = sys.platform.startswith("linux")  # elsewhere there is no such setting
        else:
            short = change.after < min_qlen
        if short and not _qlen_noted:
            _qlen_noted = True
            print(f"{command}: note: {change.note}", file=sys.stderr)
        yield change
    finally:
        change.restore()


def _own_command() -> str:
    try:
        raw = Path("/proc/self/cmdline").read_bytes()
        words = [os.fsdecode(word) for word in raw.split(b"\0") if word]
    except OSError:
        words = list(sys.argv)
    return " ".join(words) or "?"


class MachineLock:
    """An exclusive ``flock`` on a lock file; the kernel releases it if the holder dies.

    The file is ``realtime.lock`` in :func:`runtime_directory` (or ``path``), opened with
    ``O_NOFOLLOW`` and 0600; the holder writes its pid and command line into it, so that a
    session that has to wait or give up can say who holds it.
    """

    def __init__(self, path: Path | None = None) -> None:
        self._path = path
        self._fd: int | None = None

    @property
    def path(self) -> Path:
        """The lock file.

        Raises:
            RuntimeDirError: The runtime directory is unsafe (see :func:`runtime_directory`).
        """
        if self._path is None:
            self._path = runtime_directory() / LOCK_FILE
        return self._path

    def acquire(self, timeout_s: float, stop: threading.Event | None = None,
                on_wait: Callable[[str], None] | None = None) -> float:
        """Take the lock, waiting up to ``timeout_s``; return how long it waited, s.

        Args:
            timeout_s: Longest wait, s.
            stop: Set to give up waiting early.
            on_wait: Called once, with a sentence naming the holder, if the lock is taken.

        Raises:
            TimeoutError: Another session held it all that time (or ``stop`` was set); the
                message names it (pid and command).
            RuntimeDirError: The lock file or its directory is unsafe: a symbolic link,
                another user's, open to others.
        """
        path = self.path
        fd = _open_private_file(path, "real-time session lock")
        waiter = stop or threading.Event()
        started_s = time.monotonic()
        holder: str | None = None
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if holder is None:
                    holder = self._holder(fd)
                    if on_wait is not None:
                        on_wait(f"waiting up to {timeout_s:.0f} s for another real-time "
                                f"session to end: {path} is held by {holder}")
                waited_s = time.monotonic() - started_s
                if waited_s >= timeout_s or waiter.wait(LOCK_POLL_S):
                    os.close(fd)
                    raise TimeoutError(f"another real-time session held {path} for "
                                       f"{waited_s:.0f} s: {holder}") from None
                continue
            except BaseException:
                os.close(fd)
                raise
            self._fd = fd
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n{_own_command()}\n".encode(), 0)
            return time.monotonic() - started_s

    @staticmethod
    def _holder(fd: int) -> str:
        """``pid N (command)`` as the holder wrote it into the lock file."""
        try:
            pid_text, _, command = os.pread(fd, HOLDER_MAX_BYTES, 0).decode(
                errors="replace").partition("\n")
        except OSError:
            return "an unknown process"
        pid_text, command = pid_text.strip(), command.strip()
        if not pid_text.isdigit():
            return "an unknown process (it has not said who it is)"
        return f"pid {pid_text} ({command or '?'})"

    def release(self) -> None:
        """Let the next session run; safe to call twice."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, 0)
            os.close(self._fd)
            self._fd = None


