"""PDOs compiled from the drive's own mapping objects (0x1600.., 0x1A00..).

A mapping is turned into one precompiled ``struct`` layout when the drive enters operational
(or the mapping is validated), so a PDO costs one pack/unpack in the cyclic path.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from canopen.objectdictionary.datatypes import SIGNED_TYPES

from drive_emulator.objects import (
    ABORT_NOT_MAPPABLE,
    ABORT_PDO_LENGTH,
    Key,
    ObjectStore,
    SdoAbort,
)

_FORMATS = {8: "b", 16: "h", 32: "i", 64: "q"}


@dataclass(frozen=True)
class PdoLayout:
    """Objects of one PDO in frame order and the struct that packs them."""

    keys: tuple[Key, ...]
    codec: struct.Struct

    @property
    def length(self) -> int:
        """Data length of the PDO in bytes."""
        return self.codec.size


def compile_mapping(store: ObjectStore, mapping_index: int, for_rpdo: bool) -> PdoLayout:
    """Build the layout of the mapping object ``mapping_index`` from its current entries.

    Raises:
        SdoAbort: an entry names a missing or non-mappable object, is not byte-sized, or the
            PDO exceeds 8 bytes.
    """
    count = store.get(mapping_index, 0)
    keys: list[Key] = []
    fmt = "<"
    total_bits = 0
    for sub in range(1, count + 1):
        entry = store.get(mapping_index, sub)
        index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        var = store.definition(index, subindex)
        if not var.pdo_mappable:
            raise SdoAbort(ABORT_NOT_MAPPABLE, f"0x{index:04X}:{subindex} cannot be mapped")
        if (for_rpdo and not var.writable) or (not for_rpdo and not var.readable):
            raise SdoAbort(ABORT_NOT_MAPPABLE, f"0x{index:04X}:{subindex} has the wrong access")
        struct_type = None if var.data_type is None else var.STRUCT_TYPES.get(var.data_type)
        size = 0 if struct_type is None else struct_type.size * 8
        if bits != size or bits not in _FORMATS:
            raise SdoAbort(
                ABORT_PDO_LENGTH, f"0x{index:04X}:{subindex} mapped with {bits} bits, is {size}"
            )
        char = _FORMATS[bits]
        fmt += char if var.data_type in SIGNED_TYPES else char.upper()
        keys.append((index, subindex))
        total_bits += bits
    if total_bits > 64:
        raise SdoAbort(ABORT_PDO_LENGTH, f"mapping 0x{mapping_index:04X} is {total_bits} bits")
    return PdoLayout(tuple(keys), struct.Struct(fmt))
