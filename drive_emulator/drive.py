"""One emulated CANopen CiA 402 servo drive: NMT slave, SYNC-driven PDOs, SDO, EMCY, plant.

The drive is serviced, not threaded: :meth:`ServoDrive.service` first brings the plant up to
the clock's present (in whole integration substeps), then answers every frame waiting on its
bus in arrival order. On SYNC it latches the synchronous RPDOs, runs the power state machine,
sets the torque for the next period and transmits its TPDOs with the values sampled at the
SYNC. The same code runs in lockstep (virtual clock) and in real time (wall clock).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from enum import IntEnum

import can

from dbc import EDS_PATH
from dbc.cia402 import SW_INTERNAL_LIMIT, SW_OP_MODE_12, SW_REMOTE, SW_WARNING, PowerState
from drive_emulator.cia402 import POWERED_STATES, Cia402Device
from drive_emulator.config import DriveConfig
from drive_emulator.motion import MotionControl
from drive_emulator.objects import ObjectStore, SdoAbort
from drive_emulator.pdo import PdoLayout, compile_mapping
from drive_emulator.plant import AxisModel
from drive_emulator.sdo import SdoServer
from transports.clock import Clock

COB_NMT, COB_SYNC = 0x000, 0x080
EMCY_BASE = 0x080
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE = 0x580, 0x600, 0x700

# Error register bits (0x1001) and the error codes this drive raises (CiA 301 / CiA 402).
ERR_REG_GENERIC, ERR_REG_CURRENT, ERR_REG_TEMPERATURE = 0x01, 0x02, 0x08
ERR_REG_COMMUNICATION, ERR_REG_PROFILE = 0x10, 0x20
ERROR_CODES: dict[int, tuple[str, int]] = {
    0x0000: ("error reset or no error", 0),
    0x2310: ("continuous over-current (I²t)", ERR_REG_CURRENT),
    0x4310: ("excess temperature drive", ERR_REG_TEMPERATURE),
    0x8130: ("heartbeat of the NMT master lost", ERR_REG_COMMUNICATION),
    0x8210: ("PDO not processed due to length error", ERR_REG_COMMUNICATION),
    0x8250: ("RPDO timeout / SYNC lost", ERR_REG_COMMUNICATION),
    0x8400: ("over-speed", ERR_REG_PROFILE),
    0x8611: ("following error", ERR_REG_PROFILE),
    0xFF01: ("end stop hit", ERR_REG_PROFILE),
}


class NmtState(IntEnum):
    """NMT states with their heartbeat codes."""

    INITIALISING = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


class ServoDrive:
    """An emulated servo drive on a python-can bus, with its axis plant."""

    def __init__(self, bus: can.BusABC, clock: Clock, config: DriveConfig) -> None:
        self.bus = bus
        self.clock = clock
        self.config = config
        self.node_id = config.node_id
        self.model = AxisModel(
            config.axis, config.cutting, substep_s=config.substep_s,
            position_m=config.start_position_m,
        )
        self._substep_ns = round(config.substep_s * 1e9)
        self.store = ObjectStore(EDS_PATH, config.node_id)
        self.device = Cia402Device()
        self.motion = MotionControl(self)
        self.sdo = SdoServer(self.store)
        self.nmt_state = NmtState.INITIALISING
        self.error_code = 0
        self.error_register = 0
        self.emcy_log: list[tuple[int, int]] = []
        self.frames_ignored = 0
        self.sync_count = 0
        self._plant_ns = clock.now_ns()
        self._next_heartbeat_ns: int | None = None
        self._pending_rpdo: dict[int, bytes] = {}
        self._rpdo: dict[int, PdoLayout] = {}
        self._tpdo: list[tuple[int, int, PdoLayout, list[Callable[[], int]]]] = []
        self._install_live_objects()
        self._boot()

    # ----------------------------------------------------------------------- object dictionary
    def _install_live_objects(self) -> None:
        cfg, store = self.config, self.store
        store.set(0x1018, 2, cfg.product_code)
        store.set(0x1018, 4, cfg.serial_number)
        store.set(0x6076, 0, cfg.rated_torque_mnm)
        store.set(0x6072, 0, cfg.max_torque_permille)
        store.set(0x6091, 1, cfg.gear_motor_revs)
        store.set(0x6091, 2, 1)
        store.set(0x6092, 1, cfg.feed_um_per_rev)
        store.set(0x6092, 2, 1)
        store.defaults.update(store.values)
        self._inc_per_rad = store.get(0x608F, 1) / store.get(0x608F, 2) / (2 * math.pi)
        store.readers.update({
            (0x6041, 0): self.statusword,
            (0x6064, 0): self.position_increments,
            (0x6063, 0): self.position_increments,
            (0x606C, 0): lambda: round(self.model.motor_speed_rad_s * self._inc_per_rad),
            (0x6077, 0): lambda: round(
                self.model.motor_torque_nm * 1e6 / self.store.get(0x6076, 0)
            ),
            (0x6061, 0): lambda: self.store.get(0x6060, 0),
            (0x60F4, 0): lambda: self.motion.following_error_inc,
            (0x60FD, 0): self.motion.digital_inputs,
            (0x2100, 0): lambda: min(round(self.model.i2t_load * 100), 255),
            (0x603F, 0): lambda: self.error_code,
            (0x1001, 0): lambda: self.error_register,
        })

    def position_increments(self) -> int:
        """Position actual value (0x6064), motor encoder increments, as a signed 32-bit."""
        raw = round(self.model.motor_angle_rad * self._inc_per_rad) + self.motion.offset_inc
        return (raw + 0x8000_0000) % 0x1_0000_0000 - 0x8000_0000

    def statusword(self) -> int:
        """Statusword (0x6041) of the present state and mode."""
        word = self.device.state_bits() | SW_REMOTE | self.motion.status_bits()
        if self.motion.torque_limited:
            word |= SW_INTERNAL_LIMIT
        if self.model.i2t_load > self.config.i2t_warning:
            word |= SW_WARNING
        if self.device.state is PowerState.OPERATION_ENABLED:
            word |= SW_OP_MODE_12
        return word

    # ------------------------------------------------------------------------------------ NMT
    def _boot(self) -> None:
        """Power-on / reset: self-test, boot-up message, pre-operational."""
        self.device.initialise()
        self._enter_pre_operational()
        self._send(HEARTBEAT_BASE + self.node_id, b"\x00")
        period_ms = self.store.get(0x1017, 0)
        now = self.clock.now_ns()
        self._next_heartbeat_ns = now + period_ms * 1_000_000 if period_ms else None

    def _enter_pre_operational(self) -> None:
        self.nmt_state = NmtState.PRE_OPERATIONAL
        self._pending_rpdo.clear()

    def _start(self) -> None:
        try:
            self._compile_pdos()
        except SdoAbort as abort:
            self.raise_fault(0x8210, abort.reason)
            return
        self.nmt_state = NmtState.OPERATIONAL

    def _compile_pdos(self) -> None:
        self._rpdo.clear()
        self._tpdo.clear()
        for number in range(len(RPDO_BASES)):
            cob_id = self.store.get(0x1400 + number, 1)
            if not cob_id & 0x8000_0000:
                self._rpdo[cob_id & 0x7FF] = compile_mapping(self.store, 0x1600 + number, True)
        for number in range(len(TPDO_BASES)):
            if (0x1800 + number, 1) not in self.store.values:
                continue
            cob_id = self.store.get(0x1800 + number, 1)
            if not cob_id & 0x8000_0000:
                layout = compile_mapping(self.store, 0x1A00 + number, False)
                every_n = self.store.get(0x1800 + number, 2)
                getters = [self.store.getter(index, sub) for index, sub in layout.keys]
                self._tpdo.append((cob_id & 0x7FF, every_n, layout, getters))

    def _on_nmt(self, data: bytes) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            self.frames_ignored += len(data) != 2
            return
        command = data[0]
        if command == 0x01:
            self._start()
        elif command == 0x02:
            self.nmt_state = NmtState.STOPPED
        elif command == 0x80:
            self._enter_pre_operational()
        elif command == 0x81:
            self.store.values = dict(self.store.defaults)
            self.device.reset()
            self.motion.reset()
            self.sdo.reset()
            self._clear_errors(send=False)
            self._boot()
        elif command == 0x82:
            for key, value in self.store.defaults.items():
                if 0x1000 <= key[0] < 0x2000:
                    self.store.values[key] = value
            self.sdo.reset()
            self._boot()
        else:
            self.frames_ignored += 1

    # -------------------------------------------------------------------------------- service
    def service(self) -> None:
        """Advance the plant to now, then answer every frame waiting on the bus."""
        now_ns = self.clock.now_ns()
        self._advance_plant_to(now_ns)
        bus = self.bus
        while (msg := bus.recv(0.0)) is not None:
            self._on_frame(msg)
        if self._next_heartbeat_ns is not None and now_ns >= self._next_heartbeat_ns:
            self._send(HEARTBEAT_BASE + self.node_id, bytes([self.nmt_state]))
            self._next_heartbeat_ns += self.store.get(0x1017, 0) * 1_000_000

    def _advance_plant_to(self, now_ns: int) -> None:
        substeps = (now_ns - self._plant_ns) // self._substep_ns
        if substeps > 0:
            self.motion.advance(substeps, self._substep_ns)
            self._plant_ns += substeps * self._substep_ns

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.frames_ignored += 1
            return
        cob_id = msg.arbitration_id
        data = bytes(msg.data)
        if cob_id == COB_SYNC:
            self._on_sync()
        elif cob_id == COB_NMT:
            self._on_nmt(data)
        elif cob_id == SDO_RX_BASE + self.node_id:
            if self.nmt_state is not NmtState.STOPPED:
                response = self.sdo.handle(data)
                if response is not None:
                    self._send(SDO_TX_BASE + self.node_id, response)
        elif cob_id in self._rpdo and self.nmt_state is NmtState.OPERATIONAL:
            layout = self._rpdo[cob_id]
            if len(data) < layout.length:
                self.raise_fault(0x8210, f"RPDO 0x{cob_id:03X} has {len(data)} bytes")
                return
            self._pending_rpdo[cob_id] = data
        else:
            self.frames_ignored += 1

    def _on_sync(self) -> None:
        if self.nmt_state is not NmtState.OPERATIONAL:
            return
        self.sync_count += 1
        store_values = self.store.values
        for cob_id, data in self._pending_rpdo.items():
            layout = self._rpdo[cob_id]
            for key, value in zip(layout.keys, layout.codec.unpack_from(data), strict=True):
                store_values[key] = value
        self._pending_rpdo.clear()
        self.device.apply_controlword(store_values[(0x6040, 0)])  # type: ignore[arg-type]
        self.motion.on_sync()
        count = self.sync_count
        for cob_id, every_n, layout, getters in self._tpdo:
            if 1 <= every_n <= 240 and count % every_n == 0:
                self._send(cob_id, layout.codec.pack(*[getter() for getter in getters]))

    # ------------------------------------------------------------------------------ faults
    def raise_fault(self, code: int, reason: str) -> None:
        """Enter fault reaction with ``code``, record it and send the EMCY."""
        if self.device.state in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            return
        self.device.fault()
        self.error_code = code
        self.error_register |= ERR_REG_GENERIC | ERROR_CODES.get(code, ("", 0))[1]
        history = [self.store.get(0x1003, sub) for sub in range(1, 8)]
        for sub, value in enumerate([code, *history], start=1):
            self.store.set(0x1003, sub, value)
        self.store.set(0x1003, 0, min(self.store.get(0x1003, 0) + 1, 8))
        self.emcy_log.append((self.clock.now_ns(), code))
        self._send_emcy(code)

    def clear_fault(self) -> None:
        """The fault is gone (reset accepted): error code back to 0 and EMCY 0x0000."""
        self._clear_errors(send=True)

    def _clear_errors(self, send: bool) -> None:
        had_error = self.error_code != 0
        self.error_code = 0
        self.error_register = 0
        if send and had_error:
            self._send_emcy(0x0000)

    def _send_emcy(self, code: int) -> None:
        payload = struct.pack("<HB", code, self.error_register) + bytes(5)
        self._send(EMCY_BASE + self.node_id, payload)

    def _send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False,
                                  check=False))

    @property
    def powered(self) -> bool:
        """The power stage is on (brake released)."""
        return self.device.state in POWERED_STATES
