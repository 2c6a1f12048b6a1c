"""The master's view of one drive: its frames, its last feedback, its SDO channel."""

from __future__ import annotations

from dataclasses import dataclass, field

from controller_fw.sdo_client import SdoClient
from dbc import Contract


@dataclass
class Feedback:
    """Latest TPDO1 content and how fresh it is."""

    statusword: int = 0
    position_inc: int = 0
    torque_permille: int = 0
    fresh: bool = False
    received_cycles: int = 0
    missed_cycles: int = 0
    consecutive_missed: int = 0


@dataclass
class RemoteDrive:
    """One drive as the master sees it over the bus."""

    name: str
    node_id: int
    contract: Contract
    sdo_timeout_cycles: int
    booted: bool = False
    nmt_state: int | None = None
    emcy: list[tuple[int, int]] = field(default_factory=list)
    feedback: Feedback = field(default_factory=Feedback)

    def __post_init__(self) -> None:
        self.sdo = SdoClient(self.node_id, self.sdo_timeout_cycles)
        self.tpdo1 = self.contract.pdo("TPDO1", self.node_id)
        self.rpdo1 = self.contract.pdo("RPDO1", self.node_id)
        self.emcy_id = self.contract.pdo("EMCY", self.node_id).frame_id
        self.heartbeat_id = self.contract.pdo("HEARTBEAT", self.node_id).frame_id
        self.sdo_tx_id = self.contract.pdo("SDO_TX", self.node_id).frame_id

    @property
    def label(self) -> str:
        """``node 1 (main)``."""
        return f"node {self.node_id} ({self.name})"

    def on_frame(self, cob_id: int, data: bytes) -> bool:
        """Take a frame that belongs to this drive; False if it is not ours."""
        if cob_id == self.tpdo1.frame_id:
            if len(data) < self.tpdo1.length:
                return True
            statusword, position, torque = self.tpdo1.decode(data)
            fb = self.feedback
            fb.statusword, fb.position_inc, fb.torque_permille = (
                int(statusword), int(position), int(torque)
            )
            fb.fresh = True
        elif cob_id == self.sdo_tx_id:
            self.sdo.on_response(data)
        elif cob_id == self.heartbeat_id and len(data) >= 1:
            self.nmt_state = data[0]
            if data[0] == 0:
                self.booted = True
        elif cob_id == self.emcy_id and len(data) >= 3:
            self.emcy.append((int.from_bytes(data[0:2], "little"), data[2]))
        else:
            return False
        return True

    def end_cycle(self) -> None:
        """Count whether this cycle's TPDO1 arrived."""
        fb = self.feedback
        if fb.fresh:
            fb.received_cycles += 1
            fb.consecutive_missed = 0
        else:
            fb.missed_cycles += 1
            fb.consecutive_missed += 1
        fb.fresh = False
