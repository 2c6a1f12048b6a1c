"""The bus contract: the DBC of a machine, the EDS and the codecs both sides use.

The contract of a machine description is compiled from the DBC written from it
(:func:`dbc.dbc_file.render_dbc`), so a description with a third axis or another SYNC period
has the frames to match; ``load_contract()`` is the paper machine's, ``load_contract(path)``
a DBC file of any other bus.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path
from typing import Final

import cantools
from cantools.database.can import Database, Message

from dbc.codec import FrameCodec
from dbc.dbc_file import DBC_PATH, frame_name, render_dbc
from dbc.eds import PRODUCTS
from dbc.errors import ContractError
from dbc.machine import MachineDescription

__all__ = [
    "DBC_PATH",
    "EDS_PATH",
    "Contract",
    "contract_for",
    "load_contract",
]

EDS_PATH: Final = PRODUCTS[0].path
"""The EDS of the main drive's product (``dbc/eds``: one per product, :func:`dbc.eds.eds_path`)."""

_NODE_FRAME_KIND = re.compile(r"^(?:[TR]PDO\d{1,3}|EMCY|HEARTBEAT|SDO_TX|SDO_RX)$")
"""Per-node frame kinds; the frame of kind K for node N is named "K_N<N>"."""

_TRANSMISSION_TYPE_ATTRIBUTE: Final = "CANopenTransmissionType"
_INDEX_ATTRIBUTE: Final = "CANopenIndex"
_SUBINDEX_ATTRIBUTE: Final = "CANopenSubIndex"


class Contract:
    """A loaded DBC with one precompiled codec per frame.

    Attributes:
        db: The cantools database.
        path: The DBC file it was loaded from (the checked-in file for a description's).
        machine: The machine description it was written from, None for a DBC file.
        codecs: Every frame's codec, in DBC order.
    """

    def __init__(self, db: Database, path: Path,
                 machine: MachineDescription | None = None) -> None:
        """Compiles a codec for every frame of `db`.

        Raises:
            ContractError: A frame cannot be compiled or two frames share an ID.
        """
        self.db = db
        self.path = path
        self.machine = machine
        self.codecs: tuple[FrameCodec, ...] = tuple(FrameCodec(m) for m in db.messages)
        self._by_name = {codec.name: codec for codec in self.codecs}
        self._by_id: dict[int, FrameCodec] = {}
        for codec in self.codecs:
            other = self._by_id.setdefault(codec.frame_id, codec)
            if other is not codec:
                raise ContractError(
                    f"frames {other.name} and {codec.name} share ID 0x{codec.frame_id:X}"
                )

    def __repr__(self) -> str:
        return f"Contract({str(self.path)!r}, frames={len(self.codecs)})"

    def codec(self, name: str) -> FrameCodec:
        """The codec of the frame called `name`.

        Raises:
            ContractError: No such frame.
        """
        try:
            return self._by_name[name]
        except KeyError:
            raise ContractError(f"{self.path.name}: no frame named {name!r}") from None

    def codec_for_id(self, frame_id: int) -> FrameCodec | None:
        """The codec of the frame with arbitration ID `frame_id`, or None."""
        return self._by_id.get(frame_id)

    def pdo(self, kind: str, node_id: int) -> FrameCodec:
        """The codec of a per-node frame, e.g. `pdo("TPDO1", 1)`.

        Args:
            kind: "TPDO<n>", "RPDO<n>", "EMCY", "HEARTBEAT", "SDO_TX" or "SDO_RX".
            node_id: The drive's node-ID.

        Raises:
            ContractError: Unknown kind, or no such frame for that node.
        """
        if not _NODE_FRAME_KIND.match(kind):
            raise ContractError(f"unknown frame kind {kind!r}, expected TPDO<n>, RPDO<n>, "
                                "EMCY, HEARTBEAT, SDO_TX or SDO_RX")
        return self.codec(frame_name(kind, node_id))

    def has(self, name: str) -> bool:
        """Whether the contract has a frame called `name`."""
        return name in self._by_name

    def cycle_time_ms(self, name: str) -> int:
        """The frame's GenMsgCycleTime in ms; 0 for event frames.

        Raises:
            ContractError: No such frame.
        """
        cycle_time_ms: int | None = self._message(name).cycle_time
        return cycle_time_ms or 0

    def transmission_type(self, name: str) -> int | None:
        """The frame's CANopenTransmissionType, or None if the frame does not set one.

        Raises:
            ContractError: No such frame.
        """
        return self._message_attribute(name, _TRANSMISSION_TYPE_ATTRIBUTE)

    def pdo_mapping(self, name: str) -> tuple[int, ...]:
        """The CiA 301 mapping entries (index << 16 | sub << 8 | bits) of a PDO frame.

        Signals without a CANopenIndex attribute are left out, so non-PDO frames
        give an empty tuple.

        Raises:
            ContractError: No such frame.
        """
        message = self._message(name)
        entries = []
        for signal in sorted(message.signals, key=lambda s: s.start):
            attributes = signal.dbc.attributes if signal.dbc is not None else {}
            index = attributes.get(_INDEX_ATTRIBUTE)
            if index is None or not index.value:
                continue
            sub = attributes.get(_SUBINDEX_ATTRIBUTE)
            subindex = 0 if sub is None else int(sub.value)
            entries.append(int(index.value) << 16 | subindex << 8 | signal.length)
        return tuple(entries)

    def _message(self, name: str) -> Message:
        self.codec(name)  # raises ContractError naming the frame
        message: Message = self.db.get_message_by_name(name)
        return message

    def _message_attribute(self, name: str, attribute: str) -> int | None:
        message = self._message(name)
        attributes = message.dbc.attributes if message.dbc is not None else {}
        if attribute in attributes:
            return int(attributes[attribute].value)
        return None


def load_contract(dbc_path: Path | None = None) -> Contract:
    """The contract of the paper machine (None, or `DBC_PATH` itself: compiled once), or of
    a DBC file.

    Raises:
        ContractError: The file cannot be read or parsed, naming the file.
    """
    if dbc_path is None or Path(dbc_path).resolve() == DBC_PATH.resolve():
        from dbc.machine_file import load_machine

        return contract_for(load_machine())
    return _load(Path(dbc_path))


@lru_cache(maxsize=8)
def contract_for(machine: MachineDescription) -> Contract:
    """The contract of a machine description: its DBC, compiled (kept per description).

    Raises:
        ContractError: The DBC written from it does not compile (a defect, named).
    """
    try:
        db = cantools.database.load_string(render_dbc(machine), database_format="dbc")
    except Exception as exc:  # cantools raises several unrelated parse error types
        raise ContractError(f"the DBC of {machine.name!r} does not parse: {exc}") from exc
    if not isinstance(db, Database):
        raise ContractError(f"the DBC of {machine.name!r} is not a CAN database")
    return Contract(db, DBC_PATH, machine)


def _load(path: Path) -> Contract:
    try:
        db = cantools.database.load_file(path, database_format="dbc")
    except OSError as exc:
        raise ContractError(f"cannot read DBC file {path}: {exc.strerror or exc}") from exc
    except Exception as exc:  # cantools raises several unrelated parse error types
        raise ContractError(f"cannot parse DBC file {path}: {exc}") from exc
    if not isinstance(db, Database):
        raise ContractError(f"{path} is not a CAN database")
    try:
        return Contract(db, path)
    except ContractError as exc:
        raise ContractError(f"{path}: {exc}") from exc
