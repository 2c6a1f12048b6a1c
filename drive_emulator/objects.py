"""The drive's object dictionary: definitions from the EDS, values in a flat store.

Definitions (data type, access, limits, PDO mapping flag, default) come from the contract's
EDS through ``canopen.import_od``. Values live in one dict keyed by ``(index, subindex)``;
objects that reflect the running drive (statusword, actual values, ...) are served by
``readers`` and writes with side effects go through ``writers``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

from dbc.cia301 import SdoAbortCode
from drive_emulator.errors import DriveConfigError, EmulatorError

Key = tuple[int, int]
Value = int | float | str | bytes | bytearray



def as_int(value: Value) -> int:
    """An object value that must be an integer, or an SDO abort (value range)."""
    if isinstance(value, int):
        return value
    raise SdoAbort(SdoAbortCode.VALUE_RANGE, f"expected an integer, got {value!r}")


class SdoAbort(EmulatorError):  # noqa: N818 - named after the protocol's own term
    """An SDO request is refused with a CiA 301 abort code."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(f"SDO abort 0x{code:08X}: {reason}")
        self.code = code
        self.reason = reason


class ObjectStore:
    """Values of every object of the drive, with the EDS's rules for reading and writing."""

    def __init__(self, eds_path: Path, node_id: int) -> None:
        dictionary = _dictionary(str(eds_path), node_id, eds_path.stat().st_mtime_ns)
        self.node_id = node_id
        self.variables: dict[Key, ODVariable] = {}
        self.indices: set[int] = set()
        for obj in dictionary.values():
            self.indices.add(obj.index)
            if isinstance(obj, (ODRecord, ODArray)):
                for var in obj.values():
                    self.variables[(var.index, var.subindex)] = var
            else:
                self.variables[(obj.index, 0)] = obj
        self.defaults: dict[Key, Value] = {
            key: _default_of(var) for key, var in self.variables.items()
        }
        self.values: dict[Key, Value] = dict(self.defaults)
        self.readers: dict[Key, Callable[[], int]] = {}
        self.writers: dict[Key, Callable[[Value], None]] = {}

    def definition(self, index: int, subindex: int) -> ODVariable:
        """The EDS definition of an object, or an SDO abort naming what is missing."""
        var = self.variables.get((index, subindex))
        if var is None:
            if index in self.indices:
                raise SdoAbort(SdoAbortCode.NO_SUBINDEX,
                               f"0x{index:04X} has no sub-index {subindex}")
            raise SdoAbort(SdoAbortCode.NO_OBJECT, f"no object 0x{index:04X}")
        return var

    def get(self, index: int, subindex: int = 0) -> int:
        """The current integer value of an object (live objects through their reader)."""
        reader = self.readers.get((index, subindex))
        if reader is not None:
            return reader()
        value = self.values[(index, subindex)]
        if not isinstance(value, int):
            raise DriveConfigError(f"object 0x{index:04X}:{subindex} is not an integer")
        return value

    def getter(self, index: int, subindex: int = 0) -> Callable[[], int]:
        """A function returning the object's current value, for precompiled PDOs."""
        reader = self.readers.get((index, subindex))
        if reader is not None:
            return reader
        key = (index, subindex)
        values = self.values
        return lambda: values[key]  # type: ignore[return-value]

    def set(self, index: int, subindex: int, value: Value) -> None:
        """Store a value without the SDO checks (the drive's own updates)."""
        self.values[(index, subindex)] = value

    def size_of(self, index: int, subindex: int) -> int | None:
        """Byte size of an object's type, None for strings and domains."""
        return _size_bytes(self.definition(index, subindex))

    def restore_defaults(self, first_index: int = 0, last_index: int = 0xFFFF) -> None:
        """Put the objects of an index range back to their power-on values."""
        values = self.values
        for key, value in self.defaults.items():
            if first_index <= key[0] <= last_index:
                values[key] = value

    def read_bytes(self, index: int, subindex: int) -> bytes:
        """Encode an object's value for an SDO upload."""
        var = self.definition(index, subindex)
        if not var.readable:
            raise SdoAbort(SdoAbortCode.WRITE_ONLY, f"0x{index:04X}:{subindex} is write-only")
        reader = self.readers.get((index, subindex))
        value = reader() if reader is not None else self.values[(index, subindex)]
        return bytes(var.encode_raw(value))

    def write_bytes(self, index: int, subindex: int, data: bytes) -> None:
        """Decode, check and store an SDO download.

        The writer hook of the object, if any, sees the decoded value first and may refuse it
        with an :class:`SdoAbort`; the value is stored after it returns.
        """
        var = self.definition(index, subindex)
        if not var.writable:
            raise SdoAbort(SdoAbortCode.READ_ONLY, f"0x{index:04X}:{subindex} is read-only")
        size = _size_bytes(var)
        if size is not None and len(data) != size:
            code = SdoAbortCode.LENGTH_HIGH if len(data) > size else SdoAbortCode.LENGTH_LOW
            raise SdoAbort(code, f"0x{index:04X}:{subindex} takes {size} bytes, got {len(data)}")
        value = var.decode_raw(data)
        if isinstance(value, (int, float)):
            if var.min is not None and value < var.min:
                raise SdoAbort(SdoAbortCode.VALUE_LOW,
                               f"0x{index:04X}:{subindex} = {value} < {var.min}")
            if var.max is not None and value > var.max:
                raise SdoAbort(SdoAbortCode.VALUE_HIGH,
                               f"0x{index:04X}:{subindex} = {value} > {var.max}")
        writer = self.writers.get((index, subindex))
        if writer is not None:
            writer(value)
        self.values[(index, subindex)] = value


@functools.lru_cache(maxsize=16)
def _dictionary(eds_path: str, node_id: int, mtime_ns: int) -> canopen.ObjectDictionary:
    """The parsed EDS for one node-ID (parsed once: the definitions are only read)."""
    try:
        return canopen.import_od(eds_path, node_id)
    except Exception as exc:
        raise DriveConfigError(f"cannot load the drive EDS {eds_path}: {exc}") from exc


def _size_bytes(var: ODVariable) -> int | None:
    """Byte size of a fixed-size type, None for strings and domains."""
    if var.data_type is None:
        return None
    struct_type = ODVariable.STRUCT_TYPES.get(var.data_type)
    return None if struct_type is None else int(struct_type.size)


def _default_of(var: ODVariable) -> Value:
    value = var.default if var.default is not None else var.value
    if value is None:
        return 0 if _size_bytes(var) is not None else b""
    return value
