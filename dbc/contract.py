"""The bus contract: the DBC, the EDS and the codecs both sides use."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Final

import cantools
from cantools.database.can import Database, Message

from dbc.codec import FrameCodec
from dbc.errors import ContractError

__all__ = [
    "CONTROLLER_NODE_ID",
    "DBC_PATH",
    "EDS_PATH",
    "LIFT_NODE_ID",
    "MAIN_NODE_ID",
    "NODE_FRAME_KINDS",
    "Contract",
    "load_contract",
]

DBC_PATH: Final = Path(__file__).with_name("broach.dbc")
EDS_PATH: Final = Path(__file__).with_name("broach_drive.eds")
MAIN_NODE_ID: Final = 1
LIFT_NODE_ID: Final = 2
CONTROLLER_NODE_ID: Final = 0x7F

#: Per-node frame kinds; the frame of kind K for node N is named "K_N<N>".
NODE_FRAME_KINDS: Final = (
    "TPDO1",
    "TPDO2",
    "TPDO3",
    "RPDO1",
    "RPDO2",
    "RPDO3",
    "RPDO4",
    "EMCY",
    "HEARTBEAT",
    "SDO_TX",
    "SDO_RX",
)

_TRANSMISSION_TYPE_ATTRIBUTE: Final = "CANopenTransmissionType"
_INDEX_ATTRIBUTE: Final = "CANopenIndex"
_SUBINDEX_ATTRIBUTE: Final = "CANopenSubIndex"


class Contract:
    """A loaded DBC with one precompiled codec per frame.

    Attributes:
        db: The cantools database.
        path: The DBC file it was loaded from.
        codecs: Every frame's codec, in DBC order.
    """

    def __init__(self, db: Database, path: Path) -> None:
        """Compiles a codec for every frame of `db`.

        Raises:
            ContractError: A frame cannot be compiled or two frames share an ID.
        """
        self.db = db
        self.path = path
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
        """The codec of a per-node frame, e.g. `pdo("TPDO1", MAIN_NODE_ID)`.

        Args:
            kind: One of `NODE_FRAME_KINDS`: "TPDO1".."TPDO3", "RPDO1".."RPDO4",
                "EMCY", "HEARTBEAT", "SDO_TX" or "SDO_RX".
            node_id: The drive's node-ID.

        Raises:
            ContractError: Unknown kind, or no such frame for that node.
        """
        if kind not in NODE_FRAME_KINDS:
            raise ContractError(
                f"unknown frame kind {kind!r}, expected one of {', '.join(NODE_FRAME_KINDS)}"
            )
        return self.codec(f"{kind}_N{node_id}")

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
    """Loads a DBC and compiles its codecs; the default contract is loaded once.

    Args:
        dbc_path: DBC file; None (or `DBC_PATH` itself) for the cached project contract.

    Raises:
        ContractError: The file cannot be read or parsed, naming the file.
    """
    path = DBC_PATH if dbc_path is None else Path(dbc_path)
    if path.resolve() == DBC_PATH.resolve():
        return _default_contract()
    return _load(path)


@lru_cache(maxsize=1)
def _default_contract() -> Contract:
    return _load(DBC_PATH)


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
