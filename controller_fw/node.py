"""The master's view of one drive: its PDOs as the description maps them, its last feedback,
its SDO channel, its heartbeat and EMCYs.

Every TPDO of the axis is decoded by name into :class:`Feedback` (``feedback.position_actual``);
the one sent on every SYNC with the statusword and the position is the cyclic feedback, whose
arrival makes the cycle's feedback fresh. Once the drive has been configured and started, a PDO
whose length differs from its mapping is never a silent drop: it is counted and named
(:attr:`RemoteDrive.pdo_error`), and the firmware refuses the drive at bring-up, or stops the
machine when it keeps coming (``supervision.pdo_length_errors`` in a row). Every RPDO of the
axis is filled from :attr:`RemoteDrive.commands` by name.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from operator import itemgetter
from typing import Any, Final

from controller_fw.sdo_client import SdoClient
from dbc import Contract
from dbc.cia301 import FunctionCode, NmtState, cob_id
from dbc.cia402 import MODE_HOMING
from dbc.codec import FrameCodec
from dbc.machine import MODE_TARGETS, AxisSpec
from dbc.scaling import AxisScaling

EMCY_KEPT: Final = 64
"""EMCY messages a node keeps, newest last; :attr:`RemoteDrive.emcy_received` counts them all."""

Send = Callable[[int, bytes], None]


class Feedback:
    """Latest TPDO values by object name, and how fresh the cyclic feedback is.

    Objects a drive's TPDOs do not map keep their initial 0.
    """

    def __init__(self) -> None:
        self.statusword = 0
        self.position_actual = 0
        self.torque_actual = 0
        self.velocity_actual = 0
        self.digital_inputs = 0
        self.error_code = 0
        self.following_error_actual = 0
        self.modes_display = 0
        self.thermal_load = 0
        self.fresh = False
        self.received_cycles = 0
        self.missed_cycles = 0
        self.consecutive_missed = 0


@dataclass
class _Rpdo:
    """One RPDO the firmware sends: its codec, the command names it takes, when it goes."""

    name: str
    codec: FrameCodec
    fields: tuple[str, ...]
    synchronous: bool
    last_values: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        # the command values in mapping order (a tuple, or one value for a one-object PDO)
        self.values: Callable[[dict[str, int]], Any] = itemgetter(*self.fields)
        self.single = len(self.fields) == 1
        self.frame_id: int = self.codec.frame_id
        self.encode: Callable[[Any], bytes] = self.codec.encode


class RemoteDrive:
    """One drive as the master sees it over the bus."""

    def __init__(self, axis: AxisSpec, contract: Contract, sdo_timeout_cycles: int) -> None:
        self.axis = axis
        self.node_id = node = axis.node_id
        self.scaling: AxisScaling = axis.scaling
        self.label = f"node {node} ({axis.name})"
        self.sdo = SdoClient(node, sdo_timeout_cycles)
        self.feedback = Feedback()
        self.booted = False
        self.nmt_state: int | None = None
        self.last_heartbeat_ns: int | None = None
        self.emcy: deque[tuple[int, int]] = deque(maxlen=EMCY_KEPT)  # (code, register), newest last
        self.emcy_received = 0
        self.pdos_checked = False
        self.pdo_error: str | None = None
        self.pdo_length_errors = 0
        self.ignored_pdos = 0
        self._bad_in_row: dict[int, int] = {}
        feedback = axis.feedback_pdo
        assert feedback is not None  # the description checks it
        self.feedback_cob_id = feedback.frame_cob_id(True, node)
        self.tpdos: dict[int, tuple[str, FrameCodec]] = {}
        for pdo in axis.tpdos:
            name = f"TPDO{pdo.number}"
            self.tpdos[pdo.frame_cob_id(True, node)] = (name, contract.pdo(name, node))
        self.rpdos: list[_Rpdo] = []
        for pdo in axis.rpdos:
            name = f"RPDO{pdo.number}"
            self.rpdos.append(_Rpdo(name, contract.pdo(name, node),
                                    tuple(obj.name for obj in pdo.mapped), pdo.synchronous))
        self.target_name = MODE_TARGETS[axis.mode]
        self.commands: dict[str, int] = {"controlword": 0, "target_position": 0,
                                         "target_velocity": 0, "target_torque": 0,
                                         "digital_outputs": 0,
                                         "modes_of_operation": (axis.mode_code
                                                                if axis.homing is None
                                                                else MODE_HOMING)}
        self.emcy_id = cob_id(FunctionCode.EMCY, node)
        self.heartbeat_id = cob_id(FunctionCode.HEARTBEAT, node)
        self.sdo_tx_id = cob_id(FunctionCode.SDO_TX, node)

    @property
    def cob_ids(self) -> tuple[int, ...]:
        """Every COB-ID this drive sends that the master takes."""
        return (*self.tpdos, self.sdo_tx_id, self.heartbeat_id, self.emcy_id)

    def on_frame(self, frame_id: int, data: bytes | bytearray, now_ns: int) -> bool:
        """Take a frame that belongs to this drive (its data read, never kept); False if it
        is not ours."""
        tpdo = self.tpdos.get(frame_id)
        if tpdo is not None:
            name, codec = tpdo
            if not self.pdos_checked:  # before the master configured and started the drive
                self.ignored_pdos += 1
            elif len(data) != codec.length:
                self.pdo_error = (f"{self.label}: {name} (0x{frame_id:03X}) with "
                                  f"{len(data)} data bytes, its mapping has {codec.length}")
                self.pdo_length_errors += 1
                self._bad_in_row[frame_id] = self._bad_in_row.get(frame_id, 0) + 1
            else:
                if self.pdo_length_errors:
                    self._bad_in_row[frame_id] = 0
                codec.decode_into(self.feedback, data)
                if frame_id == self.feedback_cob_id:
                    self.feedback.fresh = True
        elif frame_id == self.sdo_tx_id:
            self.sdo.on_response(data)
        elif frame_id == self.heartbeat_id and len(data) >= 1:
            self.nmt_state = data[0]
            self.last_heartbeat_ns = now_ns
            if data[0] == NmtState.INITIALISING:
                self.booted = True
        elif frame_id == self.emcy_id and len(data) >= 3:
            self.emcy.append((int.from_bytes(data[0:2], "little"), data[2]))
            self.emcy_received += 1
        else:
            return False
        return True

    @property
    def pdo_errors_in_row(self) -> int:
        """The longest run of wrong-length frames of one TPDO, up to now."""
        return max(self._bad_in_row.values(), default=0)

    def end_cycle(self, send: Send) -> None:
        """Advance the SDO client a cycle (``send`` its next request, if one goes) and count
        whether this cycle's cyclic feedback arrived."""
        sdo = self.sdo
        if sdo.active is None and not sdo.queue:
            sdo.cycle += 1  # all SdoClient.tick does when idle
        else:
            request = sdo.tick()
            if request is not None:
                send(*request)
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
        return self.feedback.position_actual * self.scaling.metres_per_increment

    def velocity_m_s(self) -> float:
        """Measured velocity (as its TPDO carries it) through the factor group, m/s."""
        return self.feedback.velocity_actual * self.scaling.metres_per_increment

    def command(self, controlword: int, target: int) -> None:
        """This cycle's controlword and the mode's target (torque ‰, position or velocity)."""
        commands = self.commands
        commands["controlword"] = controlword
        commands[self.target_name] = target

    def write(self, send: Send) -> None:
        """Send every synchronous RPDO, and each event RPDO whose values changed."""
        commands = self.commands
        for rpdo in self.rpdos:
            values = rpdo.values(commands)
            if rpdo.synchronous or values != rpdo.last_values:
                rpdo.last_values = values
                send(rpdo.frame_id, rpdo.encode((values,) if rpdo.single else values))
