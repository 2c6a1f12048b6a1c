"""The CiA 301 vocabulary, once for the master, the drives, the tools and the tests.

NMT states and commands, the function codes of the predefined connection set, SDO command
specifiers and abort codes, and the PDO communication and mapping objects. Like canopen's
``nmt.py`` tables, one set of names serves both ends of the bus: the emulated drive (slave),
the firmware (master) and everything that decodes their frames.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Final

__all__ = [
    "BROADCAST_NODE_ID",
    "COB_ID_EXTENDED",
    "COB_ID_INVALID",
    "COB_ID_MASK",
    "MAX_NODE_ID",
    "PDO_COMM_SUB_COB_ID",
    "PDO_COMM_SUB_EVENT_TIMER",
    "PDO_COMM_SUB_INHIBIT_TIME",
    "PDO_COMM_SUB_SYNC_START",
    "PDO_COMM_SUB_TRANSMISSION_TYPE",
    "PDO_MAX_BITS",
    "SYNC_COB_ID",
    "TIME_COB_ID",
    "TRANSMISSION_EVENT_DEVICE",
    "TRANSMISSION_EVENT_MANUFACTURER",
    "TRANSMISSION_SYNC_ACYCLIC",
    "TRANSMISSION_SYNC_MAX",
    "FunctionCode",
    "NmtCommand",
    "NmtState",
    "PdoObject",
    "SdoAbortCode",
    "SdoClientCommand",
    "SdoServerCommand",
    "abort_meaning",
    "cob_id",
    "mapping_entry",
    "node_of",
    "pdo_cob_id",
    "split_mapping_entry",
]

MAX_NODE_ID: Final = 127
BROADCAST_NODE_ID: Final = 0  # NMT commands to node 0 address every node
COB_ID_MASK: Final = 0x7FF
SYNC_COB_ID: Final = 0x080  # 0x1005 default
TIME_COB_ID: Final = 0x100


class NmtState(IntEnum):
    """NMT states as the heartbeat carries them (boot-up is the INITIALISING code)."""

    INITIALISING = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127

    @property
    def label(self) -> str:
        """``pre-operational``; ``boot-up`` for the code a booting node sends."""
        return "boot-up" if self is NmtState.INITIALISING else self.name.lower().replace("_", "-")


class NmtCommand(IntEnum):
    """NMT node control command specifiers (COB-ID 0, byte 0)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class FunctionCode(IntEnum):
    """COB-ID bases of the predefined connection set: ``base + node-ID``.

    SYNC shares EMCY's function code but has one COB-ID for the whole network
    (:data:`SYNC_COB_ID`); NMT is COB-ID 0.
    """

    NMT = 0x000
    EMCY = 0x080
    TPDO1 = 0x180
    RPDO1 = 0x200
    TPDO2 = 0x280
    RPDO2 = 0x300
    TPDO3 = 0x380
    RPDO3 = 0x400
    TPDO4 = 0x480
    RPDO4 = 0x500
    SDO_TX = 0x580  # server to client (the drive's answers)
    SDO_RX = 0x600  # client to server (requests to the drive)
    HEARTBEAT = 0x700  # NMT error control


_PDO_BASES: Final = {
    ("T", 1): FunctionCode.TPDO1, ("T", 2): FunctionCode.TPDO2, ("T", 3): FunctionCode.TPDO3,
    ("T", 4): FunctionCode.TPDO4, ("R", 1): FunctionCode.RPDO1, ("R", 2): FunctionCode.RPDO2,
    ("R", 3): FunctionCode.RPDO3, ("R", 4): FunctionCode.RPDO4,
}


def cob_id(function: FunctionCode, node_id: int) -> int:
    """The COB-ID of ``function`` for ``node_id`` in the predefined connection set."""
    return int(function) + node_id


def pdo_cob_id(transmit: bool, number: int, node_id: int) -> int | None:
    """The predefined COB-ID of TPDO/RPDO ``number`` (1-based) of a node; None past the fourth."""
    base = _PDO_BASES.get(("T" if transmit else "R", number))
    return None if base is None else int(base) + node_id


def node_of(cob_id_value: int) -> int:
    """The node-ID part of a predefined-connection-set COB-ID."""
    return cob_id_value & MAX_NODE_ID


class SdoClientCommand(IntEnum):
    """Client command specifiers (bits 5-7 of a request's first byte)."""

    DOWNLOAD_SEGMENT = 0
    INITIATE_DOWNLOAD = 1
    INITIATE_UPLOAD = 2
    UPLOAD_SEGMENT = 3
    ABORT = 4
    BLOCK_UPLOAD = 5
    BLOCK_DOWNLOAD = 6


class SdoServerCommand(IntEnum):
    """Server command specifiers (bits 5-7 of an answer's first byte)."""

    UPLOAD_SEGMENT = 0
    DOWNLOAD_SEGMENT = 1
    INITIATE_UPLOAD = 2
    INITIATE_DOWNLOAD = 3
    ABORT = 4
    BLOCK_DOWNLOAD = 5
    BLOCK_UPLOAD = 6


class SdoAbortCode(IntEnum):
    """SDO abort codes (CiA 301 7.2.4.3.17)."""

    TOGGLE = 0x0503_0000
    TIMEOUT = 0x0504_0000
    COMMAND = 0x0504_0001
    BLOCK_SIZE = 0x0504_0002
    SEQUENCE = 0x0504_0003
    CRC = 0x0504_0004
    OUT_OF_MEMORY = 0x0504_0005
    UNSUPPORTED_ACCESS = 0x0601_0000
    WRITE_ONLY = 0x0601_0001
    READ_ONLY = 0x0601_0002
    NO_OBJECT = 0x0602_0000
    NOT_MAPPABLE = 0x0604_0041
    PDO_LENGTH = 0x0604_0042
    INCOMPATIBLE = 0x0604_0043
    HARDWARE = 0x0606_0000
    LENGTH = 0x0607_0010
    LENGTH_HIGH = 0x0607_0012
    LENGTH_LOW = 0x0607_0013
    NO_SUBINDEX = 0x0609_0011
    VALUE_RANGE = 0x0609_0030
    VALUE_HIGH = 0x0609_0031
    VALUE_LOW = 0x0609_0032
    MAX_BELOW_MIN = 0x0609_0036
    GENERAL = 0x0800_0000
    STORE = 0x0800_0020
    LOCAL_CONTROL = 0x0800_0021
    STATE = 0x0800_0022
    NO_DICTIONARY = 0x0800_0023


_ABORT_MEANINGS: Final = {
    SdoAbortCode.TOGGLE: "toggle bit not alternated",
    SdoAbortCode.TIMEOUT: "SDO protocol timed out",
    SdoAbortCode.COMMAND: "command specifier not valid or unknown",
    SdoAbortCode.BLOCK_SIZE: "invalid block size",
    SdoAbortCode.SEQUENCE: "invalid sequence number",
    SdoAbortCode.CRC: "CRC error",
    SdoAbortCode.OUT_OF_MEMORY: "out of memory",
    SdoAbortCode.UNSUPPORTED_ACCESS: "unsupported access to an object",
    SdoAbortCode.WRITE_ONLY: "attempt to read a write-only object",
    SdoAbortCode.READ_ONLY: "attempt to write a read-only object",
    SdoAbortCode.NO_OBJECT: "object does not exist in the object dictionary",
    SdoAbortCode.NOT_MAPPABLE: "object cannot be mapped to the PDO",
    SdoAbortCode.PDO_LENGTH: "the objects would exceed the PDO length",
    SdoAbortCode.INCOMPATIBLE: "general parameter incompatibility",
    SdoAbortCode.HARDWARE: "access failed due to a hardware error",
    SdoAbortCode.LENGTH: "data type does not match, length of service parameter does not match",
    SdoAbortCode.LENGTH_HIGH: "data type does not match, length of service parameter too high",
    SdoAbortCode.LENGTH_LOW: "data type does not match, length of service parameter too low",
    SdoAbortCode.NO_SUBINDEX: "sub-index does not exist",
    SdoAbortCode.VALUE_RANGE: "invalid value for parameter",
    SdoAbortCode.VALUE_HIGH: "value of parameter written too high",
    SdoAbortCode.VALUE_LOW: "value of parameter written too low",
    SdoAbortCode.MAX_BELOW_MIN: "maximum value is less than minimum value",
    SdoAbortCode.GENERAL: "general error",
    SdoAbortCode.STORE: "data cannot be transferred or stored to the application",
    SdoAbortCode.LOCAL_CONTROL: "data cannot be transferred or stored because of local control",
    SdoAbortCode.STATE: "data cannot be transferred or stored because of the present device state",
    SdoAbortCode.NO_DICTIONARY: "no object dictionary is present",
}


def abort_meaning(code: int) -> str:
    """What an SDO abort code means (CiA 301), or ``unknown abort code``."""
    try:
        return _ABORT_MEANINGS[SdoAbortCode(code)]
    except ValueError:
        return "unknown abort code"


class PdoObject(IntEnum):
    """First index of each PDO parameter object; PDO ``n`` (1-based) is ``base + n - 1``."""

    RPDO_COMMUNICATION = 0x1400
    RPDO_MAPPING = 0x1600
    TPDO_COMMUNICATION = 0x1800
    TPDO_MAPPING = 0x1A00

    def of(self, number: int) -> int:
        """The object index of PDO ``number`` (1-based)."""
        return int(self) + number - 1


PDO_COMM_SUB_COB_ID: Final = 1
PDO_COMM_SUB_TRANSMISSION_TYPE: Final = 2
PDO_COMM_SUB_INHIBIT_TIME: Final = 3  # TPDOs, 100 µs
PDO_COMM_SUB_EVENT_TIMER: Final = 5  # TPDO event timer; RPDO deadline monitoring, ms
PDO_COMM_SUB_SYNC_START: Final = 6  # TPDOs
COB_ID_INVALID: Final = 0x8000_0000  # bit 31 of a PDO COB-ID: the PDO does not exist
COB_ID_EXTENDED: Final = 0x2000_0000  # bit 29: 29-bit CAN-ID
PDO_MAX_BITS: Final = 64
TRANSMISSION_SYNC_ACYCLIC: Final = 0  # on SYNC, when the data changed
TRANSMISSION_SYNC_MAX: Final = 240  # 1..240: every n-th SYNC
TRANSMISSION_EVENT_MANUFACTURER: Final = 254
TRANSMISSION_EVENT_DEVICE: Final = 255


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry: ``index << 16 | subindex << 8 | bits``."""
    return index << 16 | subindex << 8 | bits


def split_mapping_entry(entry: int) -> tuple[int, int, int]:
    """(index, subindex, bits) of a PDO mapping entry."""
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
