"""The drive's live objects: readers of what reflects the running drive, writers that act.

Readers answer SDO uploads and fill TPDOs (statusword, actual values, error state, digital
I/O, diagnostics); writers check a download against the drive's rules and apply it (device
control, mode, homing method, outputs, communication objects). Both are installed into the
drive's :class:`~drive_emulator.objects.ObjectStore` before its PDOs are compiled.
"""

from __future__ import annotations

from collections.abc import Callable
from operator import itemgetter
from typing import TYPE_CHECKING, Protocol

from dbc.cia301 import SdoAbortCode
from dbc.cia402 import STATE_BITS, SW_REMOTE, SW_WARNING
from dbc.rounding import int32, round_int
from drive_emulator.axis_drive import AxisDrive
from drive_emulator.homing import SUPPORTED_METHODS
from drive_emulator.loops import LoopMode
from drive_emulator.motion import SUPPORTED_MODES
from drive_emulator.objects import Key, SdoAbort, Value, as_int
from drive_emulator.plant import kernel as kn

if TYPE_CHECKING:
    from drive_emulator.cia402 import Cia402Device
    from drive_emulator.dio import DigitalIo
    from drive_emulator.emcy import ErrorHandler
    from drive_emulator.motion import MotionControl
    from drive_emulator.nmt import Watchdogs
    from drive_emulator.sdo import SdoServer
    from drive_emulator.supervision import Supervisor


class LiveDrive(AxisDrive, Protocol):
    """What the live objects read of their drive and the calls they make; ``frames_ignored``
    they reset."""

    @property
    def dio(self) -> DigitalIo: ...
    @property
    def motion(self) -> MotionControl: ...
    @property
    def device(self) -> Cia402Device: ...
    @property
    def supervisor(self) -> Supervisor: ...
    @property
    def errors(self) -> ErrorHandler: ...
    @property
    def sdo(self) -> SdoServer: ...
    @property
    def watchdogs(self) -> Watchdogs: ...

    frames_ignored: int

    def statusword(self) -> int: ...

    def position_increments(self) -> int: ...

    def on_controlword(self, value: Value) -> None: ...

    def rebuild_dispatch(self) -> None: ...


def install_live_objects(drive: LiveDrive) -> None:
    """Install the readers and writers of ``drive``'s live objects."""
    store, model, dio, motion, errors = (drive.store, drive.model, drive.dio, drive.motion,
                                         drive.errors)
    cycle = drive.cycle_values

    def position_actual() -> int:  # at a control cycle the position it sampled
        if cycle.cycle_ns == cycle.service_ns:
            return int32(round_int(cycle.cycle_position_inc))
        return drive.position_increments()

    def position_demand() -> int:
        if drive.loops.mode is LoopMode.POSITION:
            return int32(round_int(drive.loops.demand_inc))
        return drive.position_increments()

    store.readers.update({
        (0x6041, 0): drive.statusword,
        (0x6064, 0): position_actual,
        (0x6063, 0): position_actual,
        (0x6062, 0): position_demand,
        (0x606C, 0): lambda: round_int(model.motor_speed_rad_s * cycle.inc_per_rad),
        (0x6077, 0): lambda: round_int(model.motor_torque_nm * cycle.permille_per_nm),
        (0x6061, 0): lambda: motion.active_mode,
        (0x60F4, 0): lambda: motion.following_error_inc,
        (0x60FD, 0): dio.inputs,
        (0x60FE, 1): dio.outputs,
        (0x2100, 0): lambda: min(round_int(model.i2t_load * 100), 255),
        (0x603F, 0): lambda: errors.error_code,
        (0x1001, 0): lambda: errors.register,
        (0x2101, 0): lambda: drive.frames_ignored & 0xFFFF_FFFF,
        (0x2102, 0): lambda: drive.sdo.aborts_sent & 0xFFFF_FFFF,
    })

    def write_mode(value: Value) -> None:
        if value not in SUPPORTED_MODES:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE,
                           f"mode of operation {value!r} is not supported")

    def write_homing_method(value: Value) -> None:
        if value not in SUPPORTED_METHODS:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, f"homing method {value!r} is not supported")

    def write_sync_cob_id(value: Value) -> None:
        if as_int(value) & 0x6000_0000:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE,
                           "the drive neither produces SYNC nor uses 29-bit IDs")
        store.values[(0x1005, 0)] = value
        drive.rebuild_dispatch()

    def write_emcy_cob_id(value: Value) -> None:
        if as_int(value) & 0x2000_0000:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, "29-bit CAN-IDs are not supported")

    def write_consumer(value: Value) -> None:
        drive.watchdogs.configure_consumer(as_int(value))
        store.values[(0x1016, 1)] = value
        drive.rebuild_dispatch()

    def write_sync_counter_overflow(value: Value) -> None:
        if store.get(0x1006, 0):  # CiA 301: changed only while the SYNC period is 0
            raise SdoAbort(SdoAbortCode.STATE, "0x1019 can change only while 0x1006 is 0")
        if as_int(value) == 1:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE,
                           "0x1019 is 0 (SYNC without counter) or 2..240")

    def reset_counters(value: Value) -> None:
        drive.frames_ignored = 0
        drive.sdo.aborts_sent = 0

    store.writers.update({
        (0x6040, 0): drive.on_controlword,
        (0x6060, 0): write_mode,
        (0x6098, 0): write_homing_method,
        (0x60FE, 1): lambda value: dio.write_outputs(as_int(value)),
        (0x60FE, 2): lambda value: dio.write_mask(as_int(value)),
        (0x1005, 0): write_sync_cob_id,
        (0x1006, 0): lambda value: drive.watchdogs.configure_sync(as_int(value)),
        (0x1014, 0): write_emcy_cob_id,
        (0x1016, 1): write_consumer,
        (0x1017, 0): lambda value: drive.watchdogs.configure_producer(as_int(value),
                                                                      cycle.service_ns),
        (0x1019, 0): write_sync_counter_overflow,
        (0x2103, 0): reset_counters,
    })


# the objects a fused TPDO reader packs: their positions in the reader's tuple of values
_CYCLIC_OBJECTS: dict[Key, int] = {(0x6041, 0): 0, (0x6064, 0): 1, (0x6063, 0): 1,
                                   (0x6077, 0): 2, (0x606C, 0): 3, (0x60FD, 0): 4}


def fused_reader(drive: LiveDrive
                 ) -> Callable[[tuple[Key, ...], Callable[..., bytes]], Callable[[], bytes] | None]:
    """The factory of fused TPDO readers of ``drive`` (``PdoSet``'s ``fused_reader``): for a
    TPDO of statusword, position actual, torque actual, velocity actual and digital inputs
    only, one function that packs them as their readers in :func:`install_live_objects` and
    :meth:`ServoDrive.statusword` give them, reading the drive and its plant's state vector
    directly; None for any other mapping. (Only the position between cycles, which may draw
    an injected encoder error, and the inputs, which settle the clamp sensor, have side
    effects, each on state of its own: the order they are read in does not matter.)"""
    state = drive.model.live_state()
    s_torque, s_speed = kn.S_TM, kn.S_OMEGA  # bound once: read twice a cycle
    device, motion, supervisor, dio = drive.device, drive.motion, drive.supervisor, drive.dio
    cycle = drive.cycle_values

    def build(keys: tuple[Key, ...], pack: Callable[..., bytes]) -> Callable[[], bytes] | None:
        if not keys or not all(key in _CYCLIC_OBJECTS for key in keys):
            return None
        order = [_CYCLIC_OBJECTS[key] for key in keys]
        need_position, need_torque, need_velocity, need_inputs = (
            1 in order, 2 in order, 3 in order, 4 in order)
        select = itemgetter(*order)
        single = len(order) == 1

        bits_state = device.state
        bits = STATE_BITS[bits_state]

        def data() -> bytes:
            nonlocal bits_state, bits
            power_state = device.state
            if power_state is not bits_state:  # Cia402Device.state_bits(), without the call
                bits_state = power_state
                bits = STATE_BITS[power_state]
            word = bits | SW_REMOTE | motion.status
            if supervisor.warning or cycle.error_passive:
                word |= SW_WARNING
            position = torque = velocity = inputs = 0
            if need_position:
                if cycle.cycle_ns == cycle.service_ns:
                    position = int32(round_int(cycle.cycle_position_inc))
                else:
                    position = drive.position_increments()
            if need_torque:
                torque = round_int(float(state[s_torque]) * cycle.permille_per_nm)
            if need_velocity:
                velocity = round_int(float(state[s_speed]) * cycle.inc_per_rad)
            if need_inputs:
                inputs = dio.inputs()
            values = (word, position, torque, velocity, inputs)
            return pack(select(values)) if single else pack(*select(values))

        return data

    return build
