"""A lockstep test rig: one emulated drive and a scripted master on a private channel.

The rig plays the NMT master: it advances virtual time one period at a time, sends SYNC and
(optionally) its heartbeat, services the drive and keeps every frame the drive sent. The drive
boots in its factory state (its EDS); :meth:`DriveRig.configure` writes what a master writes
before it starts it.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable

import can

from dbc import load_machine
from dbc.cia301 import (
    COB_ID_INVALID,
    PDO_COMM_SUB_COB_ID,
    PDO_COMM_SUB_TRANSMISSION_TYPE,
    SYNC_COB_ID,
    FunctionCode,
    NmtCommand,
    NmtState,
    PdoObject,
    SdoClientCommand,
    cob_id,
    pdo_cob_id,
)
from dbc.cia402 import (
    CMD_ENABLE_OPERATION,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    PowerState,
)
from drive_emulator.config import DriveConfig, main_drive_config
from drive_emulator.drive import ServoDrive
from transports.lockstep import LockstepBus

PERIOD_NS = 1_000_000
MASTER_NODE_ID = 0x7F
MASTER_HEARTBEAT_ID = cob_id(FunctionCode.HEARTBEAT, MASTER_NODE_ID)
NO_CHANGE_ON_ERROR = 1  # 0x1029:1: a communication error leaves the NMT state as it is
EXPEDITED, SIZE_INDICATED = 0x02, 0x01  # e and s of an initiate download


def download_request(index: int, subindex: int, value: int, size: int,
                     signed: bool = False) -> bytes:
    """The 8 bytes of an expedited SDO download of ``value`` (``size`` bytes)."""
    data = value.to_bytes(size, "little", signed=signed)
    command = (SdoClientCommand.INITIATE_DOWNLOAD << 5 | (4 - size) << 2 | EXPEDITED
               | SIZE_INDICATED)
    return struct.pack("<BHB", command, index, subindex) + data.ljust(4, b"\0")


def pdo_mapping_writes(transmit: bool, number: int, entries: Iterable[int], can_id: int,
                       transmission_type: int | None = None) -> list[tuple[int, int, int, int]]:
    """The (index, subindex, value, size) writes that map TPDO/RPDO ``number`` to ``entries``
    by the CiA 301 procedure: COB-ID bit 31 set, transmission type (if given), sub-index 0 =
    0, the entries, the count, bit 31 clear."""
    comm = (PdoObject.TPDO_COMMUNICATION if transmit else PdoObject.RPDO_COMMUNICATION
            ).of(number)
    mapping = (PdoObject.TPDO_MAPPING if transmit else PdoObject.RPDO_MAPPING).of(number)
    entries = list(entries)
    writes = [(comm, PDO_COMM_SUB_COB_ID, can_id | COB_ID_INVALID, 4)]
    if transmission_type is not None:
        writes.append((comm, PDO_COMM_SUB_TRANSMISSION_TYPE, transmission_type, 1))
    writes.append((mapping, 0, 0, 1))
    writes += [(mapping, sub, entry, 4) for sub, entry in enumerate(entries, start=1)]
    writes += [(mapping, 0, len(entries), 1), (comm, PDO_COMM_SUB_COB_ID, can_id, 4)]
    return writes


class DriveRig:
    """One drive on a lockstep channel, driven frame by frame.

    Args:
        channel: a lockstep channel name no other test uses.
        config: the drive; the main axis without cutting load by default.
        master_heartbeat_ms: the rig's own heartbeat period (0: none).
    """

    def __init__(self, channel: str, config: DriveConfig | None = None,
                 master_heartbeat_ms: int = 0) -> None:
        self.master = LockstepBus(channel=channel)
        self.clock = self.master.clock
        self.drive_bus = LockstepBus(channel=channel)
        self.drive = ServoDrive(self.drive_bus, self.clock, config or main_drive_config())
        self.node = self.drive.node_id
        self.master_heartbeat_ms = master_heartbeat_ms
        self.frames: list[can.Message] = []
        self.cycles = 0
        self.collect()

    def close(self) -> None:
        """Leave the channel."""
        self.master.shutdown()
        self.drive.bus.shutdown()
        self.drive_bus.shutdown()

    # ----------------------------------------------------------------------------- frames
    def send(self, cob_id: int, data: bytes | Iterable[int] = b"", **flags: bool) -> None:
        """Put one frame on the bus from the master."""
        self.master.send(can.Message(arbitration_id=cob_id, data=bytes(data),
                                     is_extended_id=flags.pop("is_extended_id", False),
                                     check=False, **flags))

    def collect(self) -> list[can.Message]:
        """Frames the drive sent since the last collect (also kept in ``frames``)."""
        new = []
        while (msg := self.master.recv(0.0)) is not None:
            new.append(msg)
        self.frames.extend(new)
        return new

    def of(self, cob_id: int, frames: list[can.Message] | None = None) -> list[bytes]:
        """Data of every frame with ``cob_id`` (of ``frames``, default all kept)."""
        return [bytes(m.data) for m in (self.frames if frames is None else frames)
                if m.arbitration_id == cob_id]

    def service(self) -> list[can.Message]:
        """Let the drive answer what is on the bus now; return what it sent."""
        self.drive.service()
        return self.collect()

    # ------------------------------------------------------------------------------- time
    def step(self, cycles: int = 1, sync: bool = True, rpdo: tuple[int, bytes] | None = None
             ) -> list[can.Message]:
        """Run ``cycles`` periods: time, heartbeat, SYNC, drive, optional RPDO after it."""
        new: list[can.Message] = []
        for _ in range(cycles):
            self.clock.advance_ns(PERIOD_NS)
            self.cycles += 1
            hb = self.master_heartbeat_ms
            if hb and self.cycles % hb == 0:
                self.send(MASTER_HEARTBEAT_ID, bytes([NmtState.OPERATIONAL]))
            if sync:
                self.send(SYNC_COB_ID)
            new += self.service()
            if rpdo is not None:
                self.send(*rpdo)
        return new

    def run_ms(self, ms: int, sync: bool = True, rpdo: tuple[int, bytes] | None = None
               ) -> list[can.Message]:
        """``step`` for ``ms`` milliseconds."""
        return self.step(ms, sync, rpdo)

    # -------------------------------------------------------------------------------- NMT
    def nmt(self, command: int, node: int | None = None) -> list[can.Message]:
        """Send an NMT command (to this drive unless ``node`` says otherwise)."""
        self.send(FunctionCode.NMT, bytes([command, self.node if node is None else node]))
        return self.service()

    # -------------------------------------------------------------------------------- SDO
    def sdo(self, request: bytes) -> bytes:
        """Send one SDO request and return the drive's answer (8 bytes)."""
        answers = self.sdo_frames(request)
        assert len(answers) == 1, f"expected one SDO answer, got {answers}"
        return answers[0]

    def sdo_frames(self, request: bytes) -> list[bytes]:
        """Send one SDO request and return every frame the drive answered it with (none in
        the middle of a block download's sub-block, a whole sub-block in a block upload)."""
        self.send(cob_id(FunctionCode.SDO_RX, self.node), request)
        return self.of(cob_id(FunctionCode.SDO_TX, self.node), self.service())

    def write(self, index: int, subindex: int, value: int, size: int,
              signed: bool = False) -> bytes:
        """Expedited download; the answer."""
        return self.sdo(download_request(index, subindex, value, size, signed))

    def write_ok(self, index: int, subindex: int, value: int, size: int,
                 signed: bool = False) -> None:
        """Expedited download that must succeed."""
        answer = self.write(index, subindex, value, size, signed)
        assert answer[0] == 0x60, (
            f"write 0x{index:04X}:{subindex} = {value} aborted with "
            f"0x{struct.unpack_from('<I', answer, 4)[0]:08X}")

    def read(self, index: int, subindex: int = 0, signed: bool = False) -> int:
        """Expedited upload of an integer object."""
        request = struct.pack("<BHB", SdoClientCommand.INITIATE_UPLOAD << 5, index, subindex)
        answer = self.sdo(request + bytes(4))
        assert answer[0] & 0xF3 == 0x43, f"read 0x{index:04X}:{subindex}: {answer.hex()}"
        size = 4 - ((answer[0] >> 2) & 3)
        return int.from_bytes(answer[4 : 4 + size], "little", signed=signed)

    # -------------------------------------------------------------------------- configure
    def map_pdo(self, transmit: bool, number: int, entries: list[int],
                transmission_type: int | None = None, can_id: int | None = None) -> None:
        """Map TPDO/RPDO ``number`` to ``entries`` by the CiA 301 procedure: COB-ID bit 31 set,
        transmission type (if given), sub-index 0 = 0, the entries, the count, bit 31 clear.

        ``can_id`` defaults to the predefined connection set's.
        """
        if can_id is None:
            can_id = pdo_cob_id(transmit, number, self.node)
            assert can_id is not None, f"PDO {number} has no predefined COB-ID"
        for write in pdo_mapping_writes(transmit, number, entries, can_id, transmission_type):
            self.write_ok(*write)

    def configure(self, sync_period_us: int = 1000, heartbeat_ms: int = 100,
                  master_timeout_ms: int = 200,
                  error_behaviour: int | None = NO_CHANGE_ON_ERROR) -> None:
        """Configure the drive over SDO as the firmware master does before it starts it.

        0x1006 (the SYNC watchdog), 0x1017 (its heartbeat), 0x1016:1 (it consumes this rig's
        heartbeat, node 0x7F), 0x1029:1 (None: left at the factory value), and the PDOs of its
        node's axis in the machine description (``dbc/machine.toml``: mappings and
        transmission types) by the CiA 301 procedure. Unlike the firmware the rig leaves the
        predefined PDOs the axis does not use as they are (so the main drive still takes
        RPDO2/RPDO3, controlword + target position/velocity, event-driven) and keeps every
        timer at its factory 0 (no RPDO deadline; the tests that watch one set it).
        """
        self.write_ok(0x1006, 0, sync_period_us, 4)
        self.write_ok(0x1017, 0, heartbeat_ms, 2)
        self.write_ok(0x1016, 1, MASTER_NODE_ID << 16 | master_timeout_ms, 4)
        if error_behaviour is not None:
            self.write_ok(0x1029, 1, error_behaviour, 1)
        axis = load_machine().axis_of_node(self.node)
        assert axis is not None, f"the machine description has no axis on node {self.node}"
        for transmit, pdos in ((False, axis.rpdos), (True, axis.tpdos)):
            for pdo in pdos:
                self.map_pdo(transmit, pdo.number, [obj.entry for obj in pdo.mapped],
                             pdo.transmission_type, pdo.frame_cob_id(transmit, self.node))

    # ---------------------------------------------------------------------------- CiA 402
    def rpdo1(self, controlword: int, torque_permille: int = 0) -> tuple[int, bytes]:
        """RPDO1 (controlword, target torque), as :meth:`configure` maps it on the main drive
        (the factory RPDO1 maps the controlword alone and takes only it from this frame)."""
        return (cob_id(FunctionCode.RPDO1, self.node),
                struct.pack("<Hh", controlword, torque_permille))

    def rpdo2(self, controlword: int, position_inc: int) -> tuple[int, bytes]:
        """RPDO2 (controlword, target position)."""
        return cob_id(FunctionCode.RPDO2, self.node), struct.pack("<Hi", controlword, position_inc)

    def rpdo3(self, controlword: int, velocity_inc_s: int) -> tuple[int, bytes]:
        """RPDO3 (controlword, target velocity)."""
        return (cob_id(FunctionCode.RPDO3, self.node),
                struct.pack("<Hi", controlword, velocity_inc_s))

    def enable(self, mode: int, cycles: int = 150) -> None:
        """Operational, ``mode``, and the 402 states walked to operation enabled over SDO."""
        self.write_ok(0x6060, 0, mode, 1)
        self.nmt(NmtCommand.START)
        for command in (CMD_SHUTDOWN, CMD_SWITCH_ON, CMD_ENABLE_OPERATION):
            self.write_ok(0x6040, 0, command, 2)
            self.step()
        assert self.state() is PowerState.OPERATION_ENABLED
        self.step(cycles)  # the brake opens

    def state(self) -> PowerState:
        """The drive's power state (a call, so that type checkers do not pin it)."""
        return self.drive.device.state

    def nmt_state(self) -> NmtState:
        """The drive's NMT state."""
        return self.drive.nmt_state

    def braked(self) -> bool:
        """The holding brake acts on the plant."""
        return self.drive.brake_engaged

    def statusword(self) -> int:
        """The statusword of the last TPDO1."""
        return int(struct.unpack_from("<H", self.of(cob_id(FunctionCode.TPDO1, self.node))[-1])[0])

    def emcy(self, frames: list[can.Message] | None = None) -> list[tuple[int, int]]:
        """(error code, error register) of every EMCY kept (or of ``frames``)."""
        return [(int.from_bytes(d[0:2], "little"), d[2])
                for d in self.of(cob_id(FunctionCode.EMCY, self.node), frames)]
