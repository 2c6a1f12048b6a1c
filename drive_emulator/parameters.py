"""Stored parameters: 0x1010 store parameters, 0x1011 restore default parameters (CiA 301).

Writing the signature ``"save"`` (0x65766173) to 0x1010:n stores the present values of the
parameters of group n; writing ``"load"`` (0x64616F6C) to 0x1011:n forgets them, so that the
defaults come back at the next reset (reset node for every group, reset communication for the
communication group, or a restart) and nothing changes until then. Any other value is refused
with 0x08000020. Reading a sub-index answers 1: the drive saves, and restores, on command only.

The drive starts, at power-on and at reset node, from its defaults (the EDS's, then its own
power-on values), then the stored values; reset communication does the same for
0x1000-0x1FFF. A parameter is a readable and writable object of a number type whose value the
drive does not produce itself (no reader, see :mod:`drive_emulator.live_objects`), leaving
out the process data the master sends every cycle (controlword, targets, offsets, outputs:
a drive that came back from a reset with a stale target would move to it) and the error
history (a record, cleared by writing 0).

Without a file the stored values live in memory: they survive NMT resets, not a restart. With
one (:attr:`~drive_emulator.config.DriveConfig.parameter_file`) they are kept as JSON, the
file replaced whole on every store; a file that is corrupt, or was stored by another device
or node, is refused with a :class:`~drive_emulator.errors.DriveConfigError` naming it, before
anything of it is applied.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import struct
import tempfile
from collections.abc import Callable
from enum import IntEnum
from pathlib import Path
from typing import Final

from canopen.objectdictionary import ODVariable
from canopen.objectdictionary.datatypes import FLOAT_TYPES, INTEGER_TYPES

from dbc.cia301 import SdoAbortCode
from drive_emulator.errors import DriveConfigError
from drive_emulator.objects import Key, ObjectStore, SdoAbort, Value, as_int

__all__ = ["LOAD_SIGNATURE", "SAVE_SIGNATURE", "ParameterGroup", "StoredParameters"]

STORE_INDEX: Final = 0x1010
RESTORE_INDEX: Final = 0x1011
SAVE_SIGNATURE: Final = int.from_bytes(b"save", "little")  # 0x65766173
LOAD_SIGNATURE: Final = int.from_bytes(b"load", "little")  # 0x64616F6C
ON_COMMAND: Final = 1  # bit 0 of 0x1010:n / 0x1011:n: saves (restores) on command
FILE_FORMAT: Final = "broach drive parameters"
FILE_VERSION: Final = 1
_KEY = re.compile(r"0x([0-9A-F]{4}):(\d{1,3})")
_NOT_PARAMETERS: Final = frozenset({
    (0x1003, 0),  # error history: the drive's record
    (0x6040, 0),  # controlword
    (0x6071, 0), (0x607A, 0), (0x60FF, 0),  # target torque, position, velocity
    (0x60B1, 0), (0x60B2, 0),  # velocity and torque offsets
    (0x60FE, 1),  # physical outputs
})


class ParameterGroup(IntEnum):
    """The sub-indices of 0x1010 and 0x1011: which parameters a command covers."""

    ALL = 1
    COMMUNICATION = 2
    APPLICATION = 3
    MANUFACTURER = 4

    @property
    def indices(self) -> tuple[int, int]:
        """First and last object index of the group."""
        return _RANGES[self]


_RANGES: Final = {
    ParameterGroup.ALL: (0x1000, 0x9FFF),
    ParameterGroup.COMMUNICATION: (0x1000, 0x1FFF),
    ParameterGroup.APPLICATION: (0x6000, 0x9FFF),
    ParameterGroup.MANUFACTURER: (0x2000, 0x5FFF),
}


class StoredParameters:
    """The values 0x1010 stored, kept in memory and in the drive's parameter file if it has one.

    Installs the writers and readers of 0x1010 and 0x1011 into ``store``; reads and checks the
    file at once (a refused file raises :class:`DriveConfigError`).

    Args:
        store: the drive's objects; its identity (0x1018:1, 0x1018:2) and node-ID are what a
            file must have been stored by.
        path: the JSON file, or None to keep the stored values in memory only.
    """

    def __init__(self, store: ObjectStore, path: Path | None) -> None:
        self.store = store
        self.path = path
        self._device = {"vendor_id": store.get(0x1018, 1), "product_code": store.get(0x1018, 2),
                        "node_id": store.node_id}
        for group in ParameterGroup:
            for index, command in ((STORE_INDEX, self._store), (RESTORE_INDEX, self._restore)):
                store.readers[(index, group)] = lambda: ON_COMMAND
                store.writers[(index, group)] = _signed(index, group, command)
        self.values: dict[Key, Value] = {} if path is None else self._load(path)

    def apply(self, first_index: int = 0, last_index: int = 0xFFFF) -> None:
        """Put the stored values of an index range over the present ones (after a reset's
        defaults)."""
        values = self.store.values
        for key, value in self.values.items():
            if first_index <= key[0] <= last_index:
                values[key] = value

    def is_parameter(self, key: Key) -> bool:
        """``key`` is a parameter that 0x1010 stores."""
        var = self.store.variables.get(key)
        return (var is not None and _is_parameter(var) and key not in _NOT_PARAMETERS
                and key not in self.store.readers)

    # ----------------------------------------------------------------------------- commands
    def _store(self, group: ParameterGroup) -> None:
        first, last = group.indices
        present = self.store.values
        stored = {key: value for key, value in self.values.items()
                  if not first <= key[0] <= last}
        stored.update((key, present[key]) for key in sorted(self.store.variables)
                      if first <= key[0] <= last and self.is_parameter(key))
        self._save(stored)

    def _restore(self, group: ParameterGroup) -> None:
        first, last = group.indices
        self._save({key: value for key, value in self.values.items()
                    if not first <= key[0] <= last})

    def _save(self, stored: dict[Key, Value]) -> None:
        """Keep ``stored``, in the file first: a store that failed changes nothing."""
        if self.path is not None:
            document = {"format": FILE_FORMAT, "version": FILE_VERSION, "device": self._device,
                        "objects": {f"0x{index:04X}:{sub}": value
                                    for (index, sub), value in sorted(stored.items())}}
            try:
                _replace(self.path, json.dumps(document, indent=1) + "\n")
            except OSError as exc:
                raise SdoAbort(SdoAbortCode.HARDWARE,
                               f"cannot write the parameter file {self.path}: {exc}") from exc
        self.values = stored

    # --------------------------------------------------------------------------------- file
    def _load(self, path: Path) -> dict[Key, Value]:
        """The stored values of ``path`` (none if it does not exist yet), all checked."""
        if not path.parent.is_dir():
            raise DriveConfigError(f"parameter file {path}: no directory {path.parent}")
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return {}
        except (OSError, UnicodeDecodeError) as exc:
            raise DriveConfigError(f"cannot read the parameter file {path}: {exc}") from exc
        try:
            document = json.loads(text)
        except json.JSONDecodeError as exc:
            raise DriveConfigError(f"parameter file {path} is not valid JSON: {exc}") from exc
        if not (isinstance(document, dict) and document.get("format") == FILE_FORMAT
                and document.get("version") == FILE_VERSION):
            raise DriveConfigError(f"{path} is not a drive parameter file "
                                   f"(format {FILE_FORMAT!r} version {FILE_VERSION})")
        if document.get("device") != self._device:
            raise DriveConfigError(f"parameter file {path} was stored by another device: "
                                   f"{document.get('device')}, this drive is {self._device}")
        objects = document.get("objects")
        if not isinstance(objects, dict):
            raise DriveConfigError(f"parameter file {path}: 'objects' is not a table")
        values: dict[Key, Value] = {}
        for name, value in objects.items():
            match = _KEY.fullmatch(name)
            key = (int(match[1], 16), int(match[2])) if match else None
            if key is None or not self.is_parameter(key):
                raise DriveConfigError(
                    f"parameter file {path}: {name!r} is not a parameter of this drive")
            problem = _check_value(self.store.variables[key], value)
            if problem:
                raise DriveConfigError(f"parameter file {path}: {name} = {value!r} {problem}")
            values[key] = value
        return values


def _signed(index: int, group: ParameterGroup,
            command: Callable[[ParameterGroup], None]) -> Callable[[Value], None]:
    """The writer of 0x1010:n / 0x1011:n: ``command`` on its signature, else abort 0x08000020."""
    signature, word = ((SAVE_SIGNATURE, "save") if index == STORE_INDEX
                       else (LOAD_SIGNATURE, "load"))

    def write(value: Value) -> None:
        if as_int(value) != signature:
            raise SdoAbort(SdoAbortCode.STORE, f"0x{index:04X}:{int(group)} acts on the "
                           f"signature {word!r} (0x{signature:08X}), not 0x{as_int(value):08X}")
        command(group)

    return write


def _is_parameter(var: ODVariable) -> bool:
    return bool(var.readable and var.writable and var.data_type is not None
                and (var.data_type in INTEGER_TYPES or var.data_type in FLOAT_TYPES))


def _check_value(var: ODVariable, value: object) -> str:
    """Why ``value`` cannot be the object's, or the empty string."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "is not a number"
    if var.data_type in INTEGER_TYPES and not isinstance(value, int):
        return "is not an integer"
    if isinstance(value, float) and not math.isfinite(value):
        return "is not finite"
    try:
        var.encode_raw(value)
    except (struct.error, ValueError, TypeError, OverflowError) as exc:
        return f"does not fit the object's type ({exc})"
    if var.min is not None and value < var.min:
        return f"is below the object's minimum {var.min}"
    if var.max is not None and value > var.max:
        return f"is above the object's maximum {var.max}"
    return ""


def _replace(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically: a new file beside it, then renamed over it."""
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as file:
            file.write(text)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
