"""Fault injection into one emulated drive: its frames, its encoder, its motor, its CAN controller.

:class:`FaultInjector` attaches to a :class:`~drive_emulator.drive.ServoDrive`: it puts a
:class:`FaultyBus` between the drive and its bus and is called at the start of every
``service()``, where it starts and ends the faults of its schedule by time (relative to when
it was armed) or by the load position. Random parts (rates, noise, corruption) come from one
``random.Random(seed)``, so the same seed and schedule give the same run.

What each fault does, and what the drive then does as a real one would:

* ``drop`` / ``delay`` / ``duplicate`` / ``corrupt``: frames to (rx) or from (tx) the drive
  are lost, held back, doubled or altered. A too-short RPDO gets EMCY 0x8210, a malformed SDO
  request its abort code; lost SYNCs, heartbeats or RPDOs trip the watchdogs below.
* ``sync_loss``: no SYNC reaches the drive: EMCY 0x8700 and the 0x6007 reaction (fault:
  quick-stop ramp, brake).
* ``heartbeat_loss``: the NMT master's heartbeat does not reach the drive: EMCY 0x8130 and
  the 0x6007 reaction.
* ``encoder_noise`` / ``encoder_glitch``: the measured position gets noise or a step; the
  position loop reacts to it, and a step no motor could make is an encoder fault (0x7305).
* ``overheat``: the motor's I²t load is set: warning bit 7 above ``i2t_warning``, fault 0x2310
  at ``i2t_fault`` (reset refused until it has cooled below the warning level).
* ``tool_jam``: the cutting load's ``extra_force_n``: the torque limit holds (internal-limit
  bit), the ram stops, and after ``stall_time_ms`` the motor-blocked fault 0x7121 stops the
  drive (quick-stop ramp, brake).
* ``error_passive``: EMCY 0x8120 and the warning bit; EMCY 0x0000 when it ends.
* ``bus_off``: the drive neither sends nor receives; the 0x6007 reaction; on recovery it
  sends EMCY 0x8140.
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import can

from dbc.cia301 import COB_ID_MASK, MAX_NODE_ID, FunctionCode, cob_id
from drive_emulator.errors import FaultConfigError
from drive_emulator.fault_plan import Fault, FaultKind, FaultPlan
from transports.frames import is_classical_data_frame

if TYPE_CHECKING:
    from drive_emulator.objects import ObjectStore
    from drive_emulator.plant import AxisModel
    from transports.clock import Clock

__all__ = ["Fault", "FaultInjector", "FaultKind", "FaultPlan", "FaultyBus", "InjectedDrive",
           "ServiceHook"]


class ServiceHook(Protocol):
    """Something run at the start of every drive service (fault injection)."""

    def on_service(self, now_ns: int) -> None:
        """Called with the drive's time before the plant advances."""


class InjectedDrive(Protocol):
    """What the injector reaches into: the drive's bus and service hook, which it takes over
    while attached, the encoder error it adds, the CAN controller states it sets, and the
    plant, store and clock it reads."""

    bus: can.BusABC
    injector: ServiceHook | None
    encoder_error_inc: Callable[[], float] | None

    @property
    def node_id(self) -> int: ...
    @property
    def clock(self) -> Clock: ...
    @property
    def model(self) -> AxisModel: ...
    @property
    def store(self) -> ObjectStore: ...
    @property
    def bus_off(self) -> bool: ...

    def set_error_passive(self, passive: bool) -> None: ...

    def set_bus_off(self, off: bool) -> None: ...


@dataclass
class _Scheduled:
    """One fault of the schedule and where it is in its life."""

    fault: Fault
    start_ns: int
    state: str = "pending"  # pending, active, done
    end_ns: int | None = None
    last_position_mm: float | None = None
    saved: float = 0.0


class FaultyBus(can.BusABC):
    """A bus in front of the drive's bus that lets the injector act on every frame."""

    def __init__(self, inner: can.BusABC, injector: FaultInjector) -> None:
        self.inner = inner
        self.injector = injector
        self.channel_info = f"faulty {inner.channel_info}"
        self._ready: deque[can.Message] = deque()
        self._held: list[tuple[int, int, can.Message]] = []
        self._order = itertools.count()
        super().__init__(channel=self.channel_info, can_filters=inner.filters)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send through the injector's tx faults."""
        for out in self.injector.outgoing(msg):
            self.inner.send(out, timeout)

    def hold(self, due_ns: int, msg: can.Message) -> None:
        """Deliver ``msg`` to the drive no earlier than ``due_ns``."""
        heapq.heappush(self._held, (due_ns, next(self._order), msg))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame for the drive after the injector's rx faults, or None."""
        msg, _ = self._recv_internal(timeout)
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        ready, held = self._ready, self._held
        if held:
            now_ns = self.injector.now_ns()
            while held and held[0][0] <= now_ns:
                ready.append(heapq.heappop(held)[2])
        if ready:
            return ready.popleft(), False
        while (msg := self.inner.recv(timeout)) is not None:
            frames = self.injector.incoming(msg)
            if frames:
                ready.extend(frames[1:])
                return frames[0], False
        return None, False

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        """The drive's acceptance filters are the inner bus's: what they refuse never comes."""
        self.inner.set_filters(filters)

    def shutdown(self) -> None:
        """Leave the inner bus open: it belongs to whoever opened it."""
        super().shutdown()


class FaultInjector:
    """Injects faults into one drive on a schedule.

    Args:
        drive: the drive to act on; the injector installs itself on it.
        faults: the schedule (times relative to now); more can be added with :meth:`inject`.
        seed: seed of every random choice.
    """

    def __init__(self, drive: InjectedDrive, faults: Iterable[Fault] = (), seed: int = 0) -> None:
        self.drive = drive
        self.rng = random.Random(seed)
        self.counts: Counter[str] = Counter()
        self._origin_ns = drive.clock.now_ns()
        self._schedule: list[_Scheduled] = []
        self._frame_faults: list[Fault] = []
        self._tx_held: list[tuple[int, int, can.Message]] = []
        self._order = itertools.count()
        self._inner = drive.bus
        self.bus = FaultyBus(drive.bus, self)
        drive.bus = self.bus
        drive.injector = self
        for fault in faults:
            self.inject(fault)

    @classmethod
    def from_plan(cls, drive: InjectedDrive, plan: FaultPlan) -> FaultInjector:
        """An injector with the faults of ``plan`` that apply to this drive's node."""
        return cls(drive, plan.for_node(drive.node_id), seed=plan.seed)

    # --------------------------------------------------------------------------- schedule
    def inject(self, fault: Fault) -> None:
        """Add a fault; its ``start_s`` counts from when the injector was armed."""
        if fault.kind is FaultKind.TOOL_JAM and self.drive.model.cutting is None:
            raise FaultConfigError(
                f"tool_jam needs a drive with a cutting load; node {self.drive.node_id} has none")
        if fault.node_id is not None and fault.node_id != self.drive.node_id:
            raise FaultConfigError(
                f"fault for node {fault.node_id} given to node {self.drive.node_id}")
        start_ns = self._origin_ns + round(fault.start_s * 1e9)
        self._schedule.append(_Scheduled(fault, start_ns))

    def clear(self) -> None:
        """End every fault now (pending ones never start)."""
        for item in self._schedule:
            if item.state == "active":
                self._end(item)
            item.state = "done"

    def detach(self) -> None:
        """End every fault and give the drive its own bus back."""
        self.clear()
        self.drive.bus = self._inner
        self.drive.injector = None
        self.bus.shutdown()

    @property
    def active(self) -> list[Fault]:
        """The faults acting now."""
        return [item.fault for item in self._schedule if item.state == "active"]

    def now_ns(self) -> int:
        """The drive's clock."""
        return self.drive.clock.now_ns()

    def on_service(self, now_ns: int) -> None:
        """Start and end faults, and send the delayed frames that are due."""
        for item in self._schedule:
            if item.state == "pending":
                if now_ns >= item.start_ns and self._position_reached(item):
                    self._start(item, now_ns)
            elif item.state == "active" and item.end_ns is not None and now_ns >= item.end_ns:
                self._end(item)
                item.state = "done"
        held = self._tx_held
        while held and held[0][0] <= now_ns:
            self._inner.send(heapq.heappop(held)[2])

    def _position_reached(self, item: _Scheduled) -> bool:
        target = item.fault.at_position_mm
        if target is None:
            return True
        position_mm = self.drive.model.position_m * 1e3
        last, item.last_position_mm = item.last_position_mm, position_mm
        if position_mm == target:
            return True
        return last is not None and (last - target) * (position_mm - target) < 0

    def _start(self, item: _Scheduled, now_ns: int) -> None:
        fault, drive = item.fault, self.drive
        item.state = "active"
        if fault.duration_s is not None:
            item.end_ns = now_ns + round(fault.duration_s * 1e9)
        kind = fault.kind
        self.counts[f"{kind.value} started"] += 1
        if fault.is_frame_fault or kind in (FaultKind.SYNC_LOSS, FaultKind.HEARTBEAT_LOSS):
            self._frame_faults.append(fault)
        elif kind is FaultKind.ENCODER_NOISE or kind is FaultKind.ENCODER_GLITCH:
            self._update_encoder()
        elif kind is FaultKind.OVERHEAT:
            drive.model.set_i2t_load(fault.i2t_load)
            item.state = "done"
        elif kind is FaultKind.TOOL_JAM:
            cutting = drive.model.cutting
            assert cutting is not None
            item.saved = cutting.extra_force_n
            cutting.extra_force_n = fault.extra_force_n
        elif kind is FaultKind.ERROR_PASSIVE:
            drive.set_error_passive(True)
        elif kind is FaultKind.BUS_OFF:
            drive.set_bus_off(True)

    def _end(self, item: _Scheduled) -> None:
        fault, drive = item.fault, self.drive
        kind = fault.kind
        item.state = "ended"
        if fault in self._frame_faults:
            self._frame_faults.remove(fault)
        if kind is FaultKind.ENCODER_NOISE or kind is FaultKind.ENCODER_GLITCH:
            self._update_encoder()
        elif kind is FaultKind.TOOL_JAM and drive.model.cutting is not None:
            drive.model.cutting.extra_force_n = item.saved
        elif kind is FaultKind.ERROR_PASSIVE:
            drive.set_error_passive(False)
        elif kind is FaultKind.BUS_OFF:
            drive.set_bus_off(False)

    def _update_encoder(self) -> None:
        active = [i.fault for i in self._schedule if i.state == "active"
                  and i.fault.kind in (FaultKind.ENCODER_NOISE, FaultKind.ENCODER_GLITCH)]
        if not active:
            self.drive.encoder_error_inc = None
            return
        glitch = float(sum(f.glitch_inc for f in active if f.kind is FaultKind.ENCODER_GLITCH))
        sigma = sum(f.noise_inc ** 2 for f in active
                    if f.kind is FaultKind.ENCODER_NOISE) ** 0.5
        gauss = self.rng.gauss
        error: Callable[[], float] = (
            (lambda: glitch + gauss(0.0, sigma)) if sigma > 0 else (lambda: glitch))
        self.drive.encoder_error_inc = error

    # ----------------------------------------------------------------------------- frames
    def incoming(self, msg: can.Message) -> list[can.Message]:
        """What reaches the drive of a frame from the bus (nothing, it, or more)."""
        if self.drive.bus_off:
            self.counts["rx lost (bus-off)"] += 1
            return []
        return self._apply(msg, "rx")

    def outgoing(self, msg: can.Message) -> list[can.Message]:
        """What reaches the bus of a frame the drive sends."""
        if self.drive.bus_off:
            return []
        return self._apply(msg, "tx")

    def _apply(self, msg: can.Message, direction: str) -> list[can.Message]:
        frames = [msg]
        for fault in self._frame_faults:
            if not self._matches(fault, msg, direction):
                continue
            if fault.rate < 1.0 and self.rng.random() >= fault.rate:
                continue
            kind = fault.kind
            self.counts[f"{direction} {kind.value}"] += 1
            if kind in (FaultKind.DROP, FaultKind.SYNC_LOSS, FaultKind.HEARTBEAT_LOSS):
                return []
            if kind is FaultKind.DELAY:
                due_ns = self.now_ns() + round(fault.delay_ms * 1e6)
                for frame in frames:
                    if direction == "rx":
                        self.bus.hold(due_ns, frame)
                    else:
                        heapq.heappush(self._tx_held, (due_ns, next(self._order), frame))
                return []
            if kind is FaultKind.DUPLICATE:
                frames = [*frames, _copy(frames[-1])]
            elif kind is FaultKind.CORRUPT:
                frames = [self._corrupt(frame, fault.corruption) for frame in frames]
        return frames

    def _matches(self, fault: Fault, msg: can.Message, direction: str) -> bool:
        kind = fault.kind
        if kind is FaultKind.SYNC_LOSS:  # the SYNCs the drive would take, nothing else
            return (direction == "rx" and is_classical_data_frame(msg)
                    and msg.arbitration_id == self.drive.store.get(0x1005, 0) & COB_ID_MASK)
        if kind is FaultKind.HEARTBEAT_LOSS:
            master = (self.drive.store.get(0x1016, 1) >> 16) & MAX_NODE_ID
            return (direction == "rx" and is_classical_data_frame(msg)
                    and msg.arbitration_id == cob_id(FunctionCode.HEARTBEAT, master))
        if fault.direction != "both" and fault.direction != direction:
            return False
        return not fault.cob_ids or msg.arbitration_id in fault.cob_ids

    def _corrupt(self, msg: can.Message, corruption: str) -> can.Message:
        rng = self.rng
        data = bytearray(msg.data)
        mode = corruption if corruption != "random" else rng.choice(
            ("bitflip", "truncate", "extend"))
        if mode == "bitflip" and data:
            bit = rng.randrange(8 * len(data))
            data[bit // 8] ^= 1 << (bit % 8)
        elif mode == "truncate" and data:
            data = data[: rng.randrange(len(data))]
        elif len(data) < 8:  # extend (or a bit flip / truncation of an empty frame)
            data += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 9 - len(data))))
        return _copy(msg, bytes(data))


def _copy(msg: can.Message, data: bytes | None = None) -> can.Message:
    payload: Any = bytes(msg.data) if data is None else data
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, channel=msg.channel, data=payload,
                       check=False)
