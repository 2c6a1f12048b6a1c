"""One emulated CANopen CiA 402 servo drive: NMT slave, SYNC-driven PDOs, SDO, EMCY, plant.

The drive is serviced, not threaded: :meth:`ServoDrive.service` first brings the plant up to
the clock's present (in whole integration substeps; to the substep nearest a SYNC's time for a
caller that reads SYNCs late), then answers every frame waiting on its bus in arrival order,
then runs its timers. A SYNC latches the synchronous RPDOs, runs one control cycle (power
state machine, protections, the command until the next cycle) and sends the TPDOs with the
values sampled at the SYNC; without SYNC the control cycle free-runs every
``control_cycle_us``. The same code runs in lockstep (virtual clock) and real time (wall clock).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from functools import partial
from typing import Final

import can

from dbc.cia301 import COB_ID_INVALID, COB_ID_MASK, FunctionCode, NmtState, cob_id
from dbc.cia402 import MODE_HOMING, SW_REMOTE, SW_WARNING, PowerState
from dbc.eds import eds_path
from dbc.rounding import int32, round_int
from drive_emulator.axis_drive import CycleValues
from drive_emulator.brake import PowerStage
from drive_emulator.cia402 import Cia402Device
from drive_emulator.config import DriveConfig
from drive_emulator.dio import DigitalIo
from drive_emulator.emcy import (
    EMCY_BUS_OFF_RECOVERED,
    EMCY_CAN_ERROR_PASSIVE,
    EMCY_HEARTBEAT,
    EMCY_PDO_LENGTH,
    EMCY_RPDO_TIMEOUT,
    EMCY_SYNC_LENGTH,
    EMCY_SYNC_LOST,
    ERROR_CODES,
    ErrorHandler,
)
from drive_emulator.faults import ServiceHook
from drive_emulator.homing import Homing
from drive_emulator.live_objects import fused_reader, install_live_objects
from drive_emulator.loops import MotionLoops
from drive_emulator.motion import MotionControl
from drive_emulator.nmt import Watchdogs
from drive_emulator.nmt_slave import NmtSlave
from drive_emulator.objects import ObjectStore, Value, as_int
from drive_emulator.parameters import StoredParameters
from drive_emulator.pdo import PdoSet, RxPdo
from drive_emulator.plant import AxisModel
from drive_emulator.sdo import SdoServer
from drive_emulator.supervision import Supervisor
from transports.acceptance import standard_id_filters
from transports.clock import Clock
from transports.frames import data_frame

__all__ = ["DRIVE_PATH_ENV", "ERROR_CODES", "FrameHandler", "NmtState", "ServiceHook",
           "ServoDrive", "compile_drive_kernels", "lean_path_enabled"]

CW_HOMING_START: Final = 1 << 4
GRID_PULL_DIVISOR: Final = 8  # at a SYNC, the substeps' grid moves 1/8 of the way to its time
DRIVE_PATH_ENV = "BROACH_DRIVE_PATH"
FrameHandler = Callable[[bytearray], None]
# read every cycle: a global is read ten times faster than an Enum member
_OE: Final = PowerState.OPERATION_ENABLED
_OPERATIONAL: Final = NmtState.OPERATIONAL


def lean_path_enabled() -> bool:
    """Whether new drives take the lean cyclic path at a SYNC (:meth:`ServoDrive._on_sync_lean`):
    yes, unless the environment variable ``BROACH_DRIVE_PATH`` is ``reference`` (the full path
    at every SYNC, which the lean one must equal frame for frame).

    Raises:
        ValueError: ``BROACH_DRIVE_PATH`` is set to anything but ``lean`` or ``reference``.
    """
    path = os.environ.get(DRIVE_PATH_ENV, "lean")
    if path not in ("lean", "reference"):
        raise ValueError(f"{DRIVE_PATH_ENV} must be 'lean' or 'reference', got {path!r}")
    return path == "lean"


def compile_drive_kernels(config: DriveConfig) -> None:
    """Compile (or load from numba's disk cache) the plant and loop kernels a drive of
    ``config`` calls, on a throwaway plant: a drive about to run in real time must not stop
    for the compiler at its first move (close to a second on a fresh install)."""
    model = AxisModel(config.axis, config.cutting, substep_s=config.substep_s,
                      position_m=config.start_position_m)
    MotionLoops(model, config.substep_s, 1.0, lambda: 0.0, lambda: 0.0,
                config.speed_loop_bandwidth_hz, config.position_loop_gain_1_s).compile_ahead()


class ServoDrive(CycleValues):
    """An emulated servo drive on a python-can bus, with its axis plant."""

    def __init__(self, bus: can.BusABC, clock: Clock, config: DriveConfig) -> None:
        self.bus = bus
        self.clock = clock
        self.config = config
        self.node_id = config.node_id
        self.model = AxisModel(config.axis, config.cutting, substep_s=config.substep_s,
                               position_m=config.start_position_m)
        self._substep_ns = round(config.substep_s * 1e9)
        self.sample_late_ns = 0
        self.control_cycle_ns = config.control_cycle_us * 1000
        self.store = store = ObjectStore(eds_path(config.product_code), config.node_id)
        store.defaults.update(config.object_values())
        store.restore_defaults()
        self.parameters = StoredParameters(store, config.parameter_file)
        self.parameters.apply()  # EDS defaults, the drive's power-on values, the stored ones
        self.inc_per_rad = store.get(0x608F, 1) / store.get(0x608F, 2) / (2 * math.pi)
        self.errors = ErrorHandler(store, self._send_emcy, clock.now_ns)
        self.emcy_log = self.errors.log
        self.device = Cia402Device(reset_allowed=self.errors.reset_allowed)
        self.stage = PowerStage(config.brake_release_delay_ms * 1_000_000,
                                config.brake_engage_delay_ms * 1_000_000)
        self.dio = DigitalIo(config, self.model, clock.now_ns, lambda: self.stage.brake_command)
        self.dio.write_mask(store.get(0x60FE, 2))  # a stored bit mask
        self.loops = MotionLoops(self.model, config.substep_s, self.inc_per_rad,
                                 self.measured_inc, self._encoder_offset_inc,
                                 config.speed_loop_bandwidth_hz, config.position_loop_gain_1_s)
        self.homing = Homing(self)
        self.motion = MotionControl(self)
        self.supervisor = Supervisor(self)
        self.sdo = SdoServer(store, config.sdo_timeout_ms * 1_000_000)
        self.watchdogs = Watchdogs(config.sync_loss_factor)
        self.injector: ServiceHook | None = None
        self.lean = lean_path_enabled()
        self._accepted_ids: frozenset[int] = frozenset()
        self.encoder_error_inc: Callable[[], float] | None = None
        self.nmt = NmtSlave(self)
        self.controlword = 0
        self.brake_engaged = True
        self.sync_count = 0
        self.lean_syncs = 0  # SYNCs answered wholly on the lean cyclic path
        self.sync_period_s = 0.0
        self.frames_ignored = 0
        self.bus_off = False
        self.error_passive = False
        self._offset_inc = 0.0
        self._cw_state = PowerState.NOT_READY_TO_SWITCH_ON
        self.service_ns = self._plant_ns = self.cycle_ns = clock.now_ns()
        self.cycle_sample_ns = self._plant_ns  # the plant's time at the cycle's samples
        self.cycle_speed_rad_s = 0.0
        self.cycle_load_m = self.model.position_m
        self.cycle_position_inc = self.measured_inc()
        self._dispatch: dict[int, FrameHandler] = {}
        install_live_objects(self)  # readers first: the PDOs bind them
        self.pdos = PdoSet(store, self.send,
                           {(0x6040, 0): self.apply_controlword,
                            (0x60FE, 1): self.dio.write_outputs},
                           self.rebuild_dispatch, fused_reader(self))
        self.refresh()
        self.nmt.boot()

    @property
    def cycle_values(self) -> CycleValues:
        """The drive itself, as its parts read it every cycle."""
        return self

    # ------------------------------------------------------------------------------ position
    def measured_inc(self) -> float:
        """Position as the encoder measures it (offset and encoder faults applied), increments."""
        position = self.model.motor_angle_rad * self.inc_per_rad + self._offset_inc
        error = self.encoder_error_inc
        return position if error is None else position + error()

    def _encoder_offset_inc(self) -> float:
        """What the encoder adds to the motor angle: the offset, and any encoder error."""
        error = self.encoder_error_inc
        return self._offset_inc if error is None else self._offset_inc + error()

    def position_increments(self) -> int:
        """Position actual value (0x6064) as a signed 32-bit."""
        return int32(round_int(self.measured_inc()))

    def set_position_actual(self, position_inc: int) -> None:
        """Re-reference: the position actual value is ``position_inc`` here (homing)."""
        delta_inc = position_inc - self.measured_inc()
        self._offset_inc += delta_inc
        self.cycle_position_inc += delta_inc
        self.loops.shift(delta_inc)
        self.supervisor.resync()

    def quick_stop_rad_s2(self) -> float:
        """The quick-stop deceleration 0x6085 at the motor."""
        return self.store.get(0x6085, 0) / self.inc_per_rad

    def statusword(self) -> int:
        """Statusword (0x6041) of the present state and mode."""
        word = self.device.state_bits() | SW_REMOTE | self.motion.status
        if self.supervisor.warning or self.error_passive:
            word |= SW_WARNING
        return word

    @property
    def error_code(self) -> int:
        """The error code 0x603F (the latest fault, 0 once reset)."""
        return self.errors.error_code

    @property
    def error_register(self) -> int:
        """The error register 0x1001."""
        return self.errors.register

    @property
    def faulted(self) -> bool:
        """In fault reaction active or fault."""
        state = self.device.state
        return state is PowerState.FAULT or state is PowerState.FAULT_REACTION_ACTIVE

    @property
    def powered(self) -> bool:
        """The power stage produces torque."""
        return self.stage.energised

    # ------------------------------------------------------------------------------------ NMT
    @property
    def nmt_state(self) -> NmtState:
        """The NMT state."""
        return self.nmt.state

    def reset_drive(self) -> None:
        """NMT reset node: the drive functions back to power-on (objects are the NMT's)."""
        self.device.reset()
        self.stage.off()
        for part in (self.loops, self.motion, self.homing, self.supervisor, self.dio, self.sdo):
            part.reset()
        self.dio.write_mask(self.store.get(0x60FE, 2))  # a stored bit mask
        self.errors.clear_all()
        self.controlword = 0
        self._cw_state = PowerState.NOT_READY_TO_SWITCH_ON
        self.brake_engaged = True
        self._offset_inc = 0.0

    def refresh(self) -> None:
        """Configuration may have changed: refresh the parameters cached between cycles."""
        self.motion.refresh()
        self.supervisor.refresh()
        self.permille_per_nm = 1e6 / self.store.get(0x6076, 0)
        self.standstill_rad_s = self.store.get(0x606F, 0) / self.inc_per_rad  # zero speed
        self.sync_period_s = self.watchdogs.sync_period_ns / 1e9
        self.sync_counter_overflow = self.store.get(0x1019, 0)  # 0: SYNC without a counter

    def rebuild_dispatch(self) -> None:
        """Which handler answers which COB-ID in the present NMT state and configuration.

        The bus's acceptance filters pass every COB-ID the drive answers in some NMT state:
        other nodes' traffic never reaches the drive, and what reaches it in a state that does
        not answer it (an RPDO in pre-operational, SYNC when stopped) counts as ignored (0x2101).
        """
        node_id = self.node_id
        sync_id = self.store.get(0x1005, 0) & COB_ID_MASK
        consumer_node = self.watchdogs.consumer_node
        heartbeat_ids = (cob_id(FunctionCode.HEARTBEAT, consumer_node),) if consumer_node else ()
        dispatch: dict[int, FrameHandler] = {int(FunctionCode.NMT): self.nmt.on_command}
        state = self.nmt.state
        if state is not NmtState.STOPPED:
            dispatch[cob_id(FunctionCode.SDO_RX, node_id)] = self._on_sdo
            dispatch[sync_id] = self._on_sync_lean if self.lean else self._on_sync
        if state is NmtState.OPERATIONAL:
            for rpdo_id, rx in self.pdos.rx.items():
                dispatch.setdefault(rpdo_id, partial(self._on_rpdo, rx))
        for heartbeat_id in heartbeat_ids:
            dispatch.setdefault(heartbeat_id, self._on_heartbeat)
        self._dispatch = dispatch
        accepted = frozenset((int(FunctionCode.NMT), cob_id(FunctionCode.SDO_RX, node_id), sync_id,
                              *self.pdos.rx, *heartbeat_ids))
        if accepted != self._accepted_ids:
            self._accepted_ids = accepted
            self.bus.set_filters(standard_id_filters(accepted))

    # -------------------------------------------------------------------------------- service
    def service(self, sample_ns: int | None = None, hold_ns: int | None = None) -> None:
        """Advance the plant, answer every frame waiting on the bus, run the timers.

        The plant comes up to the clock's present in whole substeps, but no further than
        ``hold_ns`` when given (by a caller that may read SYNCs late: the time the next SYNC is
        expected, where the plant waits for it, so that the SYNC still finds it before its
        time). Given ``sample_ns`` (the time on the bus of a SYNC waiting for the drive, read
        after it), it comes to the substep nearest that moment instead, so that the SYNC's
        samples are the plant's state then and the command the SYNC latches drives it on from
        then; and the plant's grid of substeps is moved 1/``GRID_PULL_DIVISOR`` of the way to
        that moment (its clock, never its state), so that it comes to pass through the SYNCs'
        times: a sample is then off its SYNC's time by that SYNC's jitter only, not by up to
        half a substep, which a jitter of a few µs could turn into a whole one. The frames and
        the timers run at the clock's present either way. A plant already more than half a
        substep past ``sample_ns`` stays where it is: :attr:`sample_late_ns` says how far past
        it was (0 when it was not).
        """
        now_ns = self.service_ns = self.clock.now_ns()
        if self.injector is not None:
            self.injector.on_service(now_ns)
        plant_ns, substep_ns = self._plant_ns, self._substep_ns
        if sample_ns is not None:
            substeps = (sample_ns + substep_ns // 2 - plant_ns) // substep_ns
        elif hold_ns is not None and hold_ns < now_ns:
            substeps = (hold_ns - plant_ns) // substep_ns
        else:
            substeps = (now_ns - plant_ns) // substep_ns
        if substeps > 0:
            self.loops.advance(substeps, self.brake_engaged)
            self._plant_ns = plant_ns = plant_ns + substeps * substep_ns
        if sample_ns is not None:
            late_ns = plant_ns - sample_ns
            if late_ns > substep_ns // 2:
                self.sample_late_ns = late_ns
            else:
                self.sample_late_ns = 0
                self._plant_ns = plant_ns - int(late_ns / GRID_PULL_DIVISOR)
        recv = self.bus.recv
        while (msg := recv(0.0)) is not None:
            if (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd
                    or self.bus_off):  # a classical CAN node answers 11-bit data frames only
                self.frames_ignored += 1
                continue
            handler = self._dispatch.get(msg.arbitration_id)
            if handler is None:
                self.frames_ignored += 1
            else:
                handler(msg.data)
        # the timers: heartbeat, the deadline monitors, the SDO timeout, the free-running cycle
        watchdogs = self.watchdogs
        if now_ns >= watchdogs.heartbeat_due_ns:
            self.send(cob_id(FunctionCode.HEARTBEAT, self.node_id), bytes([self.nmt.state]))
            watchdogs.heartbeat_sent(now_ns)
        if not self.bus_off:
            if now_ns > watchdogs.consumer_deadline_ns and watchdogs.master_expired(now_ns):
                self._communication_error(EMCY_HEARTBEAT, "no heartbeat from the NMT master")
            if now_ns > watchdogs.sync_deadline_ns and watchdogs.sync_expired(now_ns):
                self._communication_error(EMCY_SYNC_LOST, "no SYNC within the cycle period")
            if now_ns > self.pdos.rx_deadline_ns:
                for rx in self.pdos.expired(now_ns):
                    self._communication_error(
                        EMCY_RPDO_TIMEOUT, f"RPDO{rx.number + 1} missed its deadline")
        if self.sdo.busy:
            abort = self.sdo.poll(now_ns)
            if abort is not None:
                self.send(cob_id(FunctionCode.SDO_TX, self.node_id), abort)
        if now_ns - self.cycle_ns >= self.control_cycle_ns:
            self._control_cycle(now_ns, synced=False)

    def _control_cycle(self, now_ns: int, synced: bool) -> None:
        dt_ns = now_ns - self.cycle_ns
        self.cycle_ns = now_ns
        self.cycle_sample_ns = self._plant_ns
        model = self.model
        self.cycle_speed_rad_s = model.motor_speed_rad_s
        self.cycle_load_m = model.position_m
        self.cycle_position_inc = self.measured_inc()
        self.supervisor.cycle(dt_ns)
        self.motion.cycle(now_ns, synced, dt_ns)
        if self.pdos.tx_event and self.nmt.state is _OPERATIONAL:
            self.pdos.transmit_events(now_ns)

    # ---------------------------------------------------------------------------- frames in
    def _on_sync(self, data: bytearray) -> None:
        now_ns = self.service_ns
        counter_overflow = self.sync_counter_overflow
        if len(data) != (1 if counter_overflow else 0):
            self.errors.raise_error(EMCY_SYNC_LENGTH, f"SYNC with {len(data)} bytes, 0x1019 = "
                                    f"{counter_overflow}", latch=False)
            return
        if self.errors.active and self.errors.is_present(EMCY_SYNC_LENGTH):
            self.errors.cause_gone(EMCY_SYNC_LENGTH)
        operational = self.nmt.state is _OPERATIONAL
        self.sync_count += 1
        if self.watchdogs.sync_received(now_ns, operational):
            self.errors.cause_gone(EMCY_SYNC_LOST)
        if operational:
            self.pdos.latch()
        self._control_cycle(now_ns, synced=True)
        if operational:
            self.pdos.transmit_on_sync(data[0] if counter_overflow else None)

    def _on_sync_lean(self, data: bytearray) -> None:
        """:meth:`_on_sync` for a drive in operational with no error active (the lean cyclic
        path): the same steps, each of the protections and the motion functions in its lean
        form when it applies (:meth:`Supervisor.quiet_cycle`, :meth:`MotionControl.cyclic_cycle`)
        and in its full form otherwise, the samples read at once."""
        counter_overflow = self.sync_counter_overflow
        if (len(data) != (1 if counter_overflow else 0) or self.errors.active
                or self.nmt.state is not _OPERATIONAL
                or self.encoder_error_inc is not None):
            self._on_sync(data)
            return
        now_ns = self.service_ns
        self.sync_count += 1
        if self.watchdogs.sync_received(now_ns, True):
            self.errors.cause_gone(EMCY_SYNC_LOST)
        pdos = self.pdos
        pdos.latch()
        dt_ns = now_ns - self.cycle_ns
        self.cycle_ns = now_ns
        sample_ns = self.cycle_sample_ns = self._plant_ns
        angle_rad, speed_rad_s, load_m, i2t_load = self.model.cycle_samples()
        self.cycle_speed_rad_s = speed_rad_s
        self.cycle_load_m = load_m
        position_inc = self.cycle_position_inc = angle_rad * self.inc_per_rad + self._offset_inc
        lean = self.supervisor.quiet_cycle(dt_ns, sample_ns, speed_rad_s, position_inc, i2t_load)
        if not lean:
            self.supervisor.cycle(dt_ns)
        if self.motion.cyclic_cycle(now_ns, dt_ns, speed_rad_s, position_inc, load_m):
            if lean:
                self.lean_syncs += 1
        else:
            self.motion.cycle(now_ns, True, dt_ns)
        if pdos.tx_event:
            pdos.transmit_events(now_ns)
        pdos.transmit_on_sync(data[0] if counter_overflow else None)

    def _on_rpdo(self, rx: RxPdo, data: bytearray) -> None:
        if rx.timed_out:
            self.errors.cause_gone(EMCY_RPDO_TIMEOUT)
        if not self.pdos.receive(rx, data, self.service_ns):
            self.errors.raise_error(EMCY_PDO_LENGTH, f"RPDO{rx.number + 1} with {len(data)} "
                                    f"bytes, {rx.length} mapped", latch=False)
        elif self.errors.active and self.errors.is_present(EMCY_PDO_LENGTH):
            self.errors.cause_gone(EMCY_PDO_LENGTH)

    def _on_sdo(self, data: bytearray) -> None:
        sdo = self.sdo
        downloads = sdo.downloads
        tx_id = cob_id(FunctionCode.SDO_TX, self.node_id)
        for frame in sdo.handle(bytes(data), self.service_ns):
            self.send(tx_id, frame)
        if sdo.downloads != downloads:  # a value was written
            self.refresh()

    def _on_heartbeat(self, data: bytearray) -> None:
        if data and self.watchdogs.master_heartbeat(self.service_ns):
            self.errors.cause_gone(EMCY_HEARTBEAT)

    def on_controlword(self, value: Value) -> None:
        """A controlword arrived by SDO: apply the device-control command at once."""
        self.apply_controlword(as_int(value))

    def apply_controlword(self, controlword: int) -> None:
        """A controlword arrived (an RPDO's decoded integer, or by SDO): apply the
        device-control command at once."""
        controlword &= 0xFFFF
        device = self.device
        old_state = device.state
        if controlword == self.controlword and old_state is self._cw_state:
            return  # the same command in the same state: nothing changes
        previous, self.controlword = self.controlword, controlword
        state = self._cw_state = device.apply_controlword(controlword)
        if state is not old_state:
            self._state_changed(old_state, state)
        if state is _OE and self.store.values[(0x6060, 0)] == MODE_HOMING:
            if controlword & CW_HOMING_START and not previous & CW_HOMING_START:
                self.homing.start()
            elif previous & CW_HOMING_START and not controlword & CW_HOMING_START:
                self.homing.interrupt()

    def _state_changed(self, old: PowerState, new: PowerState) -> None:
        if old is PowerState.FAULT:
            self.errors.reset()
        if old is _OE:
            self.homing.interrupt()
            if (new is PowerState.SWITCHED_ON and self.store.get(0x605C, 0) == 1) or (
                    new is PowerState.READY_TO_SWITCH_ON and self.store.get(0x605B, 0) == 1):
                self.motion.slow_down = True

    # ------------------------------------------------------------------------------ faults
    def fault(self, code: int, reason: str, present: bool = False) -> None:
        """A fault the drive detected: record and send it, start the fault reaction.

        Args:
            code: CiA 402 error code.
            reason: what happened.
            present: the cause persists (a fault reset is refused until it is gone).
        """
        self.errors.raise_error(code, reason, latch=True, present=present)
        self.device.fault()

    def _communication_error(self, code: int, reason: str, send: bool = True) -> None:
        """A communication error: EMCY, the reaction of 0x6007 (abort connection option), then
        the NMT state change of 0x1029:1 (error behaviour)."""
        option = self.store.get(0x6007, 0)
        self.errors.raise_error(code, reason, latch=option == 1, emit=send)
        if option == 1:
            self.device.fault()
        elif option == 2:
            self.device.disable_voltage()
        elif option == 3:
            self.device.quick_stop()
        self.nmt.communication_error()

    def set_error_passive(self, passive: bool) -> None:
        """The CAN controller entered (True) or left (False) error passive."""
        if passive == self.error_passive:
            return
        self.error_passive = passive
        if passive:
            self.errors.raise_error(EMCY_CAN_ERROR_PASSIVE, "CAN error passive", latch=False)
        else:
            self.errors.cause_gone(EMCY_CAN_ERROR_PASSIVE)

    def set_bus_off(self, off: bool) -> None:
        """The CAN controller went bus-off (True: nothing sent or received) or recovered."""
        if off == self.bus_off:
            return
        if off:
            self.bus_off = True
            self.watchdogs.disarm()
            self._communication_error(EMCY_BUS_OFF_RECOVERED, "CAN bus-off", send=False)
            return
        self.bus_off = False
        self.errors.emit(EMCY_BUS_OFF_RECOVERED)
        self.errors.cause_gone(EMCY_BUS_OFF_RECOVERED)

    # ---------------------------------------------------------------------------- frames out
    def _send_emcy(self, payload: bytes) -> None:
        emcy_id = self.store.get(0x1014, 0)
        if not emcy_id & COB_ID_INVALID and self.nmt.state is not NmtState.STOPPED:
            self.send(emcy_id & COB_ID_MASK, payload)

    def send(self, cob_id: int, data: bytes) -> None:
        """Transmit one frame (nothing while the CAN controller is bus-off)."""
        if self.bus_off:
            return
        self.bus.send(data_frame(cob_id, data))
