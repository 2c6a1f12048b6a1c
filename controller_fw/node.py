"""The master's view of one drive: its frames, its last feedback, its SDO channel."""

from __future__ import annotations

from dataclasses import dataclass, field

from controller_fw.config import MODE_CST, AxisConfig
from controller_fw.sdo_client import SdoClient
from controller_fw.units import AxisScaling
from dbc import Contract

DI_CLAMP_CLOSED = 1 << 16
DO_CLAMP_VALVE = 1 << 16


@dataclass
class Feedback:
    """Latest TPDO content and how fresh it is."""

    statusword: int = 0
    position_inc: int = 0
    torque_permille: int = 0
    velocity_inc_s: int = 0
    digital_inputs: int = 0
    fresh: bool = False
    received_cycles: int = 0
    missed_cycles: int = 0
    consecutive_missed: int = 0


@dataclass
class RemoteDrive:
    """One drive as the master sees it over the bus."""

    axis: AxisConfig
    contract: Contract
    sdo_timeout_cycles: int
    booted: bool = False
    nmt_state: int | None = None
    last_heartbeat_ns: int | None = None
    emcy: list[tuple[int, int]] = field(default_factory=list)
    feedback: Feedback = field(default_factory=Feedback)
    scaling: AxisScaling | None = None
    digital_outputs: int = 0

    def __post_init__(self) -> None:
        node = self.axis.node_id
        self.node_id = node
        self.sdo = SdoClient(node, self.sdo_timeout_cycles)
        self.tpdo1 = self.contract.pdo("TPDO1", node)
        self.tpdo2 = self.contract.pdo("TPDO2", node)
        self.command_pdo = self.contract.pdo("RPDO1" if self.axis.mode == MODE_CST else "RPDO2",
                                             node)
        self.outputs_pdo = self.contract.pdo("RPDO4", node)
        self.emcy_id = self.contract.pdo("EMCY", node).frame_id
        self.heartbeat_id = self.contract.pdo("HEARTBEAT", node).frame_id
        self.sdo_tx_id = self.contract.pdo("SDO_TX", node).frame_id

    @property
    def label(self) -> str:
        """``node 1 (main)``."""
        return f"node {self.node_id} ({self.axis.name})"

    def on_frame(self, cob_id: int, data: bytes, now_ns: int) -> bool:
        """Take a frame that belongs to this drive; False if it is not ours."""
        fb = self.feedback
        if cob_id == self.tpdo1.frame_id:
            if len(data) >= self.tpdo1.length:
                statusword, position, torque = self.tpdo1.decode(data)
                fb.statusword, fb.position_inc, fb.torque_permille = (
                    int(statusword), int(position), int(torque)
                )
                fb.fresh = True
        elif cob_id == self.tpdo2.frame_id:
            if len(data) >= self.tpdo2.length:
                velocity, inputs = self.tpdo2.decode(data)
                fb.velocity_inc_s, fb.digital_inputs = int(velocity), int(inputs)
        elif cob_id == self.sdo_tx_id:
            self.sdo.on_response(data)
        elif cob_id == self.heartbeat_id and len(data) >= 1:
            self.nmt_state = data[0]
            self.last_heartbeat_ns = now_ns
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

    def position_m(self) -> float:
        """Measured position through the factor group, m."""
        assert self.scaling is not None
        return self.scaling.increments_to_m(self.feedback.position_inc)

    def velocity_m_s(self) -> float:
        """Measured velocity (TPDO2, 10 ms) through the factor group, m/s."""
        assert self.scaling is not None
        return self.feedback.velocity_inc_s * self.scaling.metres_per_increment

    def command(self, controlword: int, target: int) -> tuple[int, bytes]:
        """The cyclic command frame: (controlword, torque ‰) in CST, (controlword, inc) in CSP."""
        return self.command_pdo.frame_id, self.command_pdo.encode((controlword, target))

    def outputs(self) -> tuple[int, bytes]:
        """The digital-outputs frame (RPDO4) with the present outputs."""
        return self.outputs_pdo.frame_id, self.outputs_pdo.encode((self.digital_outputs,))
