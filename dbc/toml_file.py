"""Reading a TOML settings file safely: the checks every loader of the project shares.

The machine description (:mod:`dbc.machine_file`), the firmware configuration
(``controller_fw.config_file``) and the emulator's fault plan (``drive_emulator.fault_plan``)
read their files with :func:`read_toml` and their text with :func:`parse_toml`. Whatever keeps
a file from being a table of settings is refused with the loader's own error class, naming the
file: it is not a regular file (a FIFO, a device, a directory: opened without blocking and
never read), larger than :data:`MAX_FILE_BYTES`, not UTF-8 (a UTF-8 byte order mark is
accepted), a line longer than :data:`MAX_LINE_CHARS` (the parser's time grows with the square
of a dotted key's length), not TOML, or nested deeper than :data:`MAX_DEPTH`.
"""

from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path
from typing import Any, Final

__all__ = ["MAX_DEPTH", "MAX_FILE_BYTES", "MAX_LINE_CHARS", "parse_toml", "read_toml"]

MAX_FILE_BYTES: Final = 1 << 20
"""The largest settings file read (1 MiB; the machine description is about 5 kB)."""

MAX_LINE_CHARS: Final = 4096
"""The longest line of a settings file (the longest in the project's files is 129)."""

MAX_DEPTH: Final = 32
"""The deepest nesting of tables and arrays (the machine description's is 5)."""

_KINDS: Final = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                 (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                 (stat.S_ISSOCK, "a socket"))


def read_toml(path: Path | str, error: type[Exception], what: str = "") -> dict[str, Any]:
    """The table of the TOML file ``path``.

    Args:
        path: the file.
        error: the loader's error class, raised with a message that names the file.
        what: what the file is, for "cannot read <what> <path>" (e.g. ``"fault plan"``).
    """
    path = Path(path)
    name = f"{what} {path}" if what else str(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as exc:
        raise error(f"cannot read {name}: {exc.strerror or exc}") from exc
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = next((kind for test, kind in _KINDS if test(mode)), "of another kind")
        raise error(f"cannot read {name}: it is {kind}, not a regular file")
    with os.fdopen(fd, "rb") as file:
        try:
            data = file.read(MAX_FILE_BYTES + 1)
        except OSError as exc:
            raise error(f"cannot read {name}: {exc.strerror or exc}") from exc
    if len(data) > MAX_FILE_BYTES:
        raise error(f"cannot read {name}: larger than {MAX_FILE_BYTES} bytes")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start}: "
                    f"0x{data[exc.start]:02X})") from None
    try:
        return parse_toml(text, error)
    except error as exc:
        raise error(f"{path}: {exc}") from exc


def parse_toml(text: str, error: type[Exception]) -> dict[str, Any]:
    """The table of TOML ``text`` (a leading byte order mark is ignored).

    Raises:
        error: the text is not TOML, has an over-long line or is nested too deep.
    """
    text = text.removeprefix("\ufeff")
    for number, line in enumerate(text.splitlines(), start=1):
        if len(line) > MAX_LINE_CHARS:
            raise error(f"line {number} is longer than {MAX_LINE_CHARS} characters")
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"not valid TOML: nested deeper than {MAX_DEPTH} levels") from None
    _check_depth(table, error)
    return table


def _check_depth(table: dict[str, Any], error: type[Exception]) -> None:
    pending: list[tuple[object, int]] = [(table, 1)]
    while pending:
        value, depth = pending.pop()
        if depth > MAX_DEPTH:
            raise error(f"not valid TOML: nested deeper than {MAX_DEPTH} levels")
        if isinstance(value, dict):
            pending.extend((item, depth + 1) for item in value.values())
        elif isinstance(value, list):
            pending.extend((item, depth + 1) for item in value)
