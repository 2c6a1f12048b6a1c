"""CAN logs and run folders: read any python-can log, write dated logs and whole summaries.

Logs are read with :func:`can.LogReader` (``.asc``, ``.blf``, ``.csv``, ``.db``, ``.log``,
``.mf4``, ``.trc``, and any of them gzipped). Opening a bus from command-line options is the
command line's (``tools.bus.options``).

Logs of a run in virtual time (the lockstep bench) are written with :func:`dated_writer`: the
frames keep their times relative to the start of the run, and the log carries the date of
that start (candump: absolute timestamps; Vector ASC: the ``date`` and trigger-block header;
BLF: the start and stop time of the file header), so Vector tools do not show 1970. The same
run with the same start time gives the same bytes.

A run's output is checked before it starts (:func:`prepare_run_dir`, :func:`check_output_file`)
and its JSON summaries are written whole or not at all (:func:`write_json_atomic`).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any, Final

import can
from can.io.asc import ASCWriter
from can.io.blf import BLFWriter
from can.io.canutils import CanutilsLogWriter

from rig.errors import RigError


class LogError(RigError):
    """A log file cannot be read."""


def readable_suffixes() -> list[str]:
    """The log suffixes python-can reads here (``.gz`` variants of them too)."""
    from can.io.player import MESSAGE_READERS

    return sorted(MESSAGE_READERS)


def read_log(path: Path) -> Iterator[can.Message]:
    """The frames of a log, in file order.

    Raises:
        LogError: The file does not exist, its format is unknown, or it is malformed;
            the message names the file (and the frame, when one is bad).
    """
    path = check_log_path(path)
    try:
        reader = can.LogReader(path)
    except ValueError as exc:
        if "unknown log format" in str(exc):
            raise LogError(f"{path}: {exc}; readable formats: "
                           f"{', '.join(readable_suffixes())} (or .gz of them)") from None
        raise LogError(f"{path}: malformed: {exc}") from exc
    except (OSError, ImportError) as exc:
        raise LogError(f"cannot open log {path}: {exc}") from exc
    except Exception as exc:  # readers fail on bad headers with errors of their own
        raise LogError(f"{path}: malformed: {exc!r}") from exc
    return _frames(path, reader)


def check_log_path(path: Path) -> Path:
    """``path`` as a log that can be opened: an existing regular file, not a directory.

    Raises:
        LogError: It does not exist, is a directory or is not a regular file (the message
            names it).
    """
    path = Path(path)
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not a log file")
    if not path.exists():
        raise LogError(f"no such log file: {path}")
    if not path.is_file():
        raise LogError(f"{path}: not a regular file, not a log")
    return path


def _frames(path: Path, reader: Any) -> Iterator[can.Message]:
    count = 0
    try:
        with reader:
            for msg in reader:
                yield msg
                count += 1
            if (why := _truncation(path, reader)) is not None:
                raise LogError(f"{path}: malformed after {count} frames: {why}")
    except LogError:
        raise
    except (ValueError, OSError, EOFError, KeyError, IndexError) as exc:
        raise LogError(f"{path}: malformed after {count} frames: {exc}") from exc
    except Exception as exc:  # readers raise struct/zlib/parse errors of their own
        raise LogError(f"{path}: malformed after {count} frames: {exc!r}") from exc


def _truncation(path: Path, reader: Any) -> str | None:
    """Why a log that its reader read to the end is cut short (None: it is whole).

    python-can's readers stop silently at a cut: a BLF at a container cut short (its header
    gives the file's size), a candump log at a last line without its end of line.
    """
    suffix = path.suffix.lower()
    if suffix == ".blf":
        declared_bytes = int(getattr(reader, "file_size", 0) or 0)
        actual_bytes = path.stat().st_size
        if actual_bytes < declared_bytes:
            return (f"truncated: {actual_bytes} of the {declared_bytes} bytes its header "
                    "declares")
    elif suffix == ".log" and _last_byte(path) not in (None, b"\n"):
        return "truncated: the last line has no end of line"
    return None


def _last_byte(path: Path) -> bytes | None:
    """The last byte of a file (None: it is empty)."""
    with path.open("rb") as raw:
        if raw.seek(0, os.SEEK_END) == 0:
            return None
        raw.seek(-1, os.SEEK_END)
        return raw.read(1)


def load_log(path: Path) -> list[can.Message]:
    """Every frame of a log, in file order.

    Raises:
        LogError: As :func:`read_log`.
    """
    return list(read_log(path))


def transport_lost(bus: can.BusABC | None) -> int | None:
    """Frames the transport dropped before this receiver (``unixcan`` counts them as sequence
    gaps in ``bus.stats``), or None on a bus that does not count."""
    stats = getattr(bus, "stats", None)
    lost = getattr(stats, "receive_gaps", None)
    return lost if isinstance(lost, int) else None


def plain_copy(msg: can.Message) -> can.Message:
    """A copy of a frame without its channel and direction, ready to send on another bus."""
    return can.Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        dlc=msg.dlc,
        data=bytes(msg.data),
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        check=False,
    )


def whole_ms(when: datetime) -> datetime:
    """``when`` cut to whole milliseconds (the resolution of a BLF or ASC header's date)."""
    return when.replace(microsecond=when.microsecond // 1000 * 1000)


def wall_start_time() -> datetime:
    """Now, in the local time zone, to whole milliseconds: the start of a run not given one."""
    return whole_ms(datetime.now().astimezone())


class _DatedCandump(CanutilsLogWriter):
    """candump ``-l`` format with absolute timestamps: the run's start plus each frame's time."""

    def __init__(self, path: Path, start_s: float) -> None:
        super().__init__(path)
        self.start_s = start_s

    def on_message_received(self, msg: can.Message) -> None:
        relative_s = msg.timestamp
        msg.timestamp = self.start_s + relative_s  # restored: other listeners get it unchanged
        try:
            super().on_message_received(msg)
        finally:
            msg.timestamp = relative_s


class _DatedAsc(ASCWriter):
    """Vector ASC whose ``date`` and trigger-block header say the run's start (milliseconds
    in three digits, as CANoe reads them: ``08:15:30.050``, not ``08:15:30.50``)."""

    def __init__(self, path: Path, start: datetime) -> None:
        self.start = start  # read by the header written in ASCWriter.__init__
        super().__init__(path)

    def _format_header_datetime(self, dt: datetime) -> str:
        start = self.start
        return start.strftime(f"%a %b %d %H:%M:%S.{start.microsecond // 1000:03d} %Y")


class _DatedBlf(BLFWriter):
    """Vector BLF: object times relative to the run's start, the header dated with it."""

    def __init__(self, path: Path, start_s: float) -> None:
        super().__init__(path)
        self.start_s = start_s
        self.start_timestamp = 0.0  # objects count from the run's start, time 0

    def stop(self) -> None:
        if self.start_timestamp is not None:
            self.start_timestamp += self.start_s
            self.stop_timestamp = self.start_s + (self.stop_timestamp or 0.0)
        super().stop()


def dated_writer(path: Path, start: datetime) -> can.Listener:
    """A writer of a log whose frames' timestamps count seconds from ``start`` (an aware
    datetime): ``.log`` (candump), ``.asc`` or ``.blf`` dated with it; any other suffix as
    :class:`can.Logger` writes it (undated)."""
    suffix = Path(path).suffix.lower()
    start_s = start.timestamp()
    if suffix == ".log":
        return _DatedCandump(path, start_s)
    if suffix == ".asc":
        return _DatedAsc(path, start)
    if suffix == ".blf":
        return _DatedBlf(path, start_s)
    logger: can.Listener = can.Logger(path)
    return logger


# ------------------------------------------------------------------------------ output files
class OutputError(RigError):
    """An output file or folder cannot be written; the message names the path and why."""


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _probe_writable(folder: Path) -> None:
    """Create and remove a file in ``folder``: raises OSError when it cannot be written."""
    fd, name = tempfile.mkstemp(prefix=".write-check-", dir=folder)
    os.close(fd)
    os.unlink(name)


RUN_FILES = ("can.log", "can.blf", "can.asc", "summary.json", "trace.npz")
"""Files whose presence makes a folder a run folder."""
DERIVED_FILES = ("prototype-report.md", "prototype-report.json")
"""Files made from a run (``broach report``): stale once the run is overwritten."""


def remove_run_files(path: Path, also: tuple[str, ...] = ()) -> None:
    """Remove a run's files (and ``also``) from the folder ``path``, so that none of an
    earlier run's (a log of another format, its report) passes for the next run's."""
    for name in (*RUN_FILES, *DERIVED_FILES, *also):
        (path / name).unlink(missing_ok=True)


def prepare_run_dir(path: Path, force: bool = False, create: bool = True) -> Path:
    """Create the run folder ``path`` (or accept an empty one) and check it can be written.

    A folder that already holds a run (or anything else) is refused unless ``force``: a new
    run would overwrite it file by file. With ``force`` (and ``create``) the old run's files
    go first, so that none of them (a log of another format, its report) passes for the new
    run's. Without ``create`` nothing is created or removed: the folder, or the nearest one
    above it that exists, is checked (for a session that creates it later).

    Raises:
        OutputError: it is a file, holds a run (without ``force``), or cannot be created or
            written (read-only, no permission); the message names it.
    """
    path = Path(path)
    if str(path) == "":
        raise OutputError("the run folder is ''")
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: exists and is not a folder")
    if path.is_dir() and not force and any(path.iterdir()):
        held = [name for name in RUN_FILES if (path / name).exists()]
        what = f"a run ({', '.join(held)})" if held else "other files"
        raise OutputError(f"{path}: already holds {what}; choose another --out, or --force "
                          "to overwrite it")
    try:
        if create:
            path.mkdir(parents=True, exist_ok=True)
            _probe_writable(path)
            if force:
                remove_run_files(path)
        else:
            existing = next(folder for folder in (path, *path.parents)
                            if folder.exists() or folder == Path(folder.anchor or "."))
            if not existing.is_dir():
                raise OutputError(f"cannot create {path}: {existing} is not a folder")
            _probe_writable(existing)
    except OSError as exc:
        raise OutputError(f"cannot write into {path}: {_why(exc)}") from exc
    return path


def check_output_file(path: Path) -> Path:
    """Check that the file ``path`` can be written, before a session that ends by writing it.

    Raises:
        OutputError: it is a folder or not a regular file, its folder is missing, or it cannot
            be written; the message names it.
    """
    path = Path(path)
    if str(path) in ("", "."):
        raise OutputError("the output file is ''")
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, not a file")
    if path.exists() and not path.is_file():
        raise OutputError(f"{path}: not a regular file")
    folder = path.parent
    if not folder.is_dir():
        raise OutputError(f"cannot write {path}: no folder {folder}")
    try:
        _probe_writable(folder)
        if path.exists():
            with path.open("r+b"):
                pass
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {_why(exc)}") from exc
    return path


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON to ``path`` whole or not at all.

    The text goes to a temporary file in the same folder, is flushed to disk and replaces
    ``path`` in one rename: a full disk or a kill leaves the previous file (or none), never a
    file cut short or 0 bytes.

    Raises:
        OutputError: it cannot be written (the message names it and why); nothing is left
            behind.
    """
    path = Path(path)
    text = json.dumps(data, indent=2) + "\n"
    tmp: str | None = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # as an ordinary file, not mkstemp's 0600
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {_why(exc)}") from exc
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK: Final = _read_umask()  # read once, at import: os.umask cannot be read without setting it
