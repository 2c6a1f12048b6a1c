"""PDOs of the drive: mappings compiled from 0x1600../0x1A00.., their schedules, their rules.

A mapping is turned into one precompiled ``struct`` layout whenever its PDO is validated, so a
PDO costs one pack/unpack in the cyclic path. :class:`PdoSet` holds the valid PDOs and guards
their communication and mapping objects with the CiA 301 procedure: invalidate the PDO (bit 31
of the COB-ID), write sub-index 0 = 0, write the entries, write the count, validate.

Transmission types: RPDOs 0..240 are applied at the next SYNC, 254/255 on reception; an RPDO
event timer (0x14xx:5, ms) is its deadline monitor, armed by the first reception. TPDOs 1..240
go every n-th SYNC (from the SYNC counter value 0x18xx:6 when the SYNC carries a counter),
0 on SYNC when their data changed, 254/255 when their data changed or their event timer
(0x18xx:5, ms) expired, never within their inhibit time (0x18xx:3, 100 µs) of the last one.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from canopen.objectdictionary.datatypes import SIGNED_TYPES

from dbc.cia301 import COB_ID_EXTENDED, COB_ID_INVALID, PdoObject, SdoAbortCode
from drive_emulator.objects import (
    Key,
    ObjectStore,
    SdoAbort,
    Value,
    as_int,
)

_FORMATS = {8: "b", 16: "h", 32: "i", 64: "q"}
NEVER_NS: Final = 1 << 62
RPDO_COMM, RPDO_MAP = PdoObject.RPDO_COMMUNICATION.value, PdoObject.RPDO_MAPPING.value
TPDO_COMM, TPDO_MAP = PdoObject.TPDO_COMMUNICATION.value, PdoObject.TPDO_MAPPING.value
ReaderFactory = Callable[[tuple[Key, ...], Callable[..., bytes]], Callable[[], bytes] | None]
"""Given a TPDO's mapped objects in frame order and its ``pack``, one function returning the
PDO's data as the objects' readers would give it, or None for the objects' own readers."""
_RESTRICTED_IDS = ((0x000, 0x000), (0x001, 0x07F), (0x101, 0x180), (0x581, 0x5FF),
                   (0x601, 0x67F), (0x6E0, 0x6FF), (0x701, 0x77F), (0x780, 0x7FF))


@dataclass(frozen=True)
class PdoLayout:
    """Objects of one PDO in frame order and the struct that packs them."""

    keys: tuple[Key, ...]
    codec: struct.Struct

    @property
    def length(self) -> int:
        """Data length of the PDO in bytes."""
        return self.codec.size


def check_entry(store: ObjectStore, entry: int, for_rpdo: bool) -> str:
    """The struct format character of one mapping entry, or an SDO abort (0x06040041)."""
    index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
    where = f"0x{index:04X}:{subindex}"
    try:
        var = store.definition(index, subindex)
    except SdoAbort:
        raise SdoAbort(SdoAbortCode.NOT_MAPPABLE, f"{where} does not exist") from None
    if not var.pdo_mappable:
        raise SdoAbort(SdoAbortCode.NOT_MAPPABLE, f"{where} cannot be mapped")
    if (for_rpdo and not var.writable) or (not for_rpdo and not var.readable):
        raise SdoAbort(SdoAbortCode.NOT_MAPPABLE, f"{where} has the wrong access for this PDO")
    struct_type = None if var.data_type is None else var.STRUCT_TYPES.get(var.data_type)
    size = 0 if struct_type is None else struct_type.size * 8
    if bits != size or bits not in _FORMATS:
        raise SdoAbort(SdoAbortCode.NOT_MAPPABLE, f"{where} mapped with {bits} bits, is {size}")
    char = _FORMATS[bits]
    return char if var.data_type in SIGNED_TYPES else char.upper()


def compile_mapping(store: ObjectStore, mapping_index: int, for_rpdo: bool,
                    count: int | None = None) -> PdoLayout:
    """Build the layout of the mapping object ``mapping_index`` from its current entries.

    Raises:
        SdoAbort: an entry cannot be mapped (0x06040041) or the PDO exceeds 8 bytes
            (0x06040042).
    """
    if count is None:
        count = store.get(mapping_index, 0)
    keys: list[Key] = []
    fmt = "<"
    total_bits = 0
    for sub in range(1, count + 1):
        entry = store.get(mapping_index, sub)
        fmt += check_entry(store, entry, for_rpdo)
        keys.append((entry >> 16, (entry >> 8) & 0xFF))
        total_bits += entry & 0xFF
    if total_bits > 64:
        raise SdoAbort(SdoAbortCode.PDO_LENGTH,
                       f"mapping 0x{mapping_index:04X} is {total_bits} bits")
    return PdoLayout(tuple(keys), struct.Struct(fmt))


class RxPdo:
    """One valid receive PDO."""

    __slots__ = ("cob_id", "deadline_ns", "hooks", "indexed_keys", "keys", "length", "number",
                 "synchronous", "timed_out", "timeout_ns", "unpack")

    def __init__(self, number: int, cob_id: int, layout: PdoLayout, transmission_type: int,
                 timeout_ms: int, hooks: dict[Key, Callable[[int], None]]) -> None:
        self.number = number
        self.cob_id = cob_id
        self.keys = layout.keys
        self.indexed_keys = tuple(enumerate(layout.keys))  # (position in the frame, object)
        self.length = layout.length
        self.unpack = layout.codec.unpack_from
        self.synchronous = transmission_type <= 240
        self.timeout_ns = timeout_ms * 1_000_000
        self.deadline_ns = NEVER_NS
        self.timed_out = False
        self.hooks = tuple((i, hooks[key]) for i, key in enumerate(layout.keys) if key in hooks)


def _reader(pack: Callable[..., bytes], getters: tuple[Callable[[], int], ...]
            ) -> Callable[[], bytes]:
    """``pack`` of the getters' present values, without a list for the usual 1-4 objects."""
    if len(getters) == 1:
        (a,) = getters
        return lambda: pack(a())
    if len(getters) == 2:
        a, b = getters
        return lambda: pack(a(), b())
    if len(getters) == 3:
        a, b, c = getters
        return lambda: pack(a(), b(), c())
    if len(getters) == 4:
        a, b, c, d = getters
        return lambda: pack(a(), b(), c(), d())
    return lambda: pack(*[getter() for getter in getters])


class TxPdo:
    """One valid transmit PDO and its schedule state."""

    __slots__ = ("cob_id", "countdown", "data", "event_ns", "every_n", "generic_data",
                 "inhibit_ns", "last_data", "next_allowed_ns", "next_event_ns", "number", "pack",
                 "sync_start", "transmission_type", "waiting_for_start")

    def __init__(self, number: int, cob_id: int, layout: PdoLayout, store: ObjectStore,
                 fused: ReaderFactory | None = None) -> None:
        comm = TPDO_COMM + number
        self.number = number
        self.cob_id = cob_id
        self.pack = layout.codec.pack
        # data(): the PDO's data with the mapped objects' present values, read by one fused
        # reader when the owner has one for these objects
        self.data = self.generic_data = _reader(
            self.pack, tuple(store.getter(index, sub) for index, sub in layout.keys))
        if fused is not None:
            self.data = fused(layout.keys, self.pack) or self.data
        self.transmission_type = store.get(comm, 2)
        self.every_n = max(self.transmission_type, 1)
        self.inhibit_ns = store.get(comm, 3) * 100_000
        self.event_ns = store.get(comm, 5) * 1_000_000
        self.sync_start = store.get(comm, 6)
        self.restart()

    def restart(self) -> None:
        """Start the schedule afresh (entering operational)."""
        self.countdown = self.every_n
        self.waiting_for_start = self.sync_start != 0
        self.last_data: bytes | None = None
        self.next_allowed_ns = 0
        self.next_event_ns = 0


class PdoSet:
    """The drive's valid PDOs, their schedules and the SDO rules of their objects.

    Args:
        store: the object store with the PDO objects.
        send: transmits one frame.
        rx_hooks: objects whose reception through an RPDO has a side effect.
        on_change: called after the set of valid PDOs changed (the drive re-dispatches).
        fused_reader: builds one reader for a TPDO's objects where the owner has one (the
            cyclic values in one call); the objects' own readers otherwise.
    """

    def __init__(self, store: ObjectStore, send: Callable[[int, bytes], None],
                 rx_hooks: dict[Key, Callable[[int], None]],
                 on_change: Callable[[], None], fused_reader: ReaderFactory | None = None
                 ) -> None:
        self.store = store
        self._fused_reader = fused_reader
        self._send = send
        self._rx_hooks = rx_hooks
        self._on_change = on_change
        self.rx: dict[int, RxPdo] = {}
        self.tx_sync: list[TxPdo] = []
        self.tx_on_change: list[TxPdo] = []
        self.tx_event: list[TxPdo] = []
        self.pending: dict[int, bytes] = {}
        self.rx_deadline_ns = NEVER_NS
        self.rx_numbers = [n for n in range(512) if RPDO_COMM + n in store.indices]
        self.tx_numbers = [n for n in range(512) if TPDO_COMM + n in store.indices]
        self._install_guards()
        self._compile()  # the owner is still building: on_change follows its first rebuild

    # ------------------------------------------------------------------------- live tables
    def rebuild(self) -> None:
        """Compile every valid PDO from the store, then tell the owner (``on_change``)."""
        self._compile()
        self._on_change()

    def _compile(self) -> None:
        store = self.store
        self.rx.clear()
        self.pending.clear()
        for number in self.rx_numbers:
            cob_id = store.get(RPDO_COMM + number, 1)
            if not cob_id & COB_ID_INVALID:
                layout = compile_mapping(store, RPDO_MAP + number, True)
                timeout_ms = store.get(RPDO_COMM + number, 5)
                self.rx[cob_id & 0x7FF] = RxPdo(number, cob_id & 0x7FF, layout,
                                                store.get(RPDO_COMM + number, 2), timeout_ms,
                                                self._rx_hooks)
        self.tx_sync, self.tx_on_change, self.tx_event = [], [], []
        for number in self.tx_numbers:
            cob_id = store.get(TPDO_COMM + number, 1)
            if cob_id & COB_ID_INVALID:
                continue
            layout = compile_mapping(store, TPDO_MAP + number, False)
            tx = TxPdo(number, cob_id & 0x7FF, layout, store, self._fused_reader)
            kind = tx.transmission_type
            (self.tx_on_change if kind == 0 else self.tx_sync if kind <= 240
             else self.tx_event).append(tx)
        self._update_deadline()

    def restart(self) -> None:
        """Entering operational: schedules from the start, deadline monitors disarmed."""
        for tx in (*self.tx_sync, *self.tx_on_change, *self.tx_event):
            tx.restart()
        for rx in self.rx.values():
            rx.deadline_ns = NEVER_NS
            rx.timed_out = False
        self.pending.clear()
        self.rx_deadline_ns = NEVER_NS

    # ---------------------------------------------------------------------------- receive
    def receive(self, rx: RxPdo, data: bytes | bytearray, now_ns: int) -> bool:
        """Take one RPDO frame; False (and nothing applied) when it is too short."""
        if len(data) < rx.length:
            return False
        if rx.timeout_ns:  # deadlines only move later here: the earliest stays a bound
            deadline = rx.deadline_ns = now_ns + rx.timeout_ns
            rx.timed_out = False
            if deadline < self.rx_deadline_ns:
                self.rx_deadline_ns = deadline
        if rx.synchronous:
            self.pending[rx.cob_id] = bytes(data)
        else:
            self.apply(rx, data)
        return True

    def apply(self, rx: RxPdo, data: bytes | bytearray) -> None:
        """Write an RPDO's values into the store and run the hooks of its objects."""
        decoded = rx.unpack(data)
        values = self.store.values
        for position, key in rx.indexed_keys:
            values[key] = decoded[position]
        for position, hook in rx.hooks:
            hook(decoded[position])

    def latch(self) -> None:
        """SYNC: apply the synchronous RPDOs received since the last one."""
        pending = self.pending
        if pending:
            rx = self.rx
            for cob_id, data in pending.items():
                self.apply(rx[cob_id], data)
            pending.clear()

    def expired(self, now_ns: int) -> list[RxPdo]:
        """RPDOs whose deadline passed (each reported once until received again).

        Called when ``rx_deadline_ns`` (a lower bound of every armed deadline) has passed;
        it also makes that bound the earliest deadline again.
        """
        late: list[RxPdo] = []
        earliest_ns = NEVER_NS
        for rx in self.rx.values():  # and _update_deadline() in the same pass
            deadline_ns = rx.deadline_ns
            if now_ns > deadline_ns:
                rx.deadline_ns = NEVER_NS
                rx.timed_out = True
                late.append(rx)
            elif deadline_ns < earliest_ns:
                earliest_ns = deadline_ns
        self.rx_deadline_ns = earliest_ns
        return late

    def _update_deadline(self) -> None:
        self.rx_deadline_ns = min((rx.deadline_ns for rx in self.rx.values()), default=NEVER_NS)

    # --------------------------------------------------------------------------- transmit
    def transmit_on_sync(self, sync_counter: int | None) -> None:
        """SYNC: send the synchronous TPDOs that are due."""
        send = self._send
        for tx in self.tx_sync:
            if tx.waiting_for_start:
                if sync_counter is not None and sync_counter != tx.sync_start:
                    continue
                tx.waiting_for_start = False
            tx.countdown -= 1
            if tx.countdown <= 0:
                tx.countdown = tx.every_n
                send(tx.cob_id, tx.data())
        for tx in self.tx_on_change:
            data = tx.data()
            if data != tx.last_data:
                tx.last_data = data
                send(tx.cob_id, data)

    def transmit_events(self, now_ns: int) -> None:
        """Send the event-driven TPDOs whose data changed or whose event timer expired."""
        for tx in self.tx_event:
            if now_ns < tx.next_allowed_ns:
                continue
            data = tx.data()
            timer_due = tx.event_ns > 0 and now_ns >= tx.next_event_ns
            if data != tx.last_data or timer_due:
                tx.last_data = data
                tx.next_allowed_ns = now_ns + tx.inhibit_ns
                tx.next_event_ns = now_ns + tx.event_ns
                self._send(tx.cob_id, data)

    # ----------------------------------------------------------------- SDO access rules
    def _install_guards(self) -> None:
        writers = self.store.writers
        for number in self.rx_numbers:
            self._guard_comm(writers, RPDO_COMM + number, RPDO_MAP + number, True)
            self._guard_mapping(writers, RPDO_COMM + number, RPDO_MAP + number, True)
        for number in self.tx_numbers:
            self._guard_comm(writers, TPDO_COMM + number, TPDO_MAP + number, False)
            self._guard_mapping(writers, TPDO_COMM + number, TPDO_MAP + number, False)

    def _valid(self, comm: int) -> bool:
        return not self.store.get(comm, 1) & COB_ID_INVALID

    def _guard_comm(self, writers: dict[Key, Callable[[Value], None]], comm: int,
                    mapping: int, for_rpdo: bool) -> None:
        store = self.store

        def cob_id(value: Value) -> None:
            new = as_int(value)
            old = store.get(comm, 1)
            if new & COB_ID_EXTENDED:
                raise SdoAbort(SdoAbortCode.VALUE_RANGE, "29-bit CAN-IDs are not supported")
            can_id = new & 0x7FF
            if not new & COB_ID_INVALID:
                if not old & COB_ID_INVALID and can_id != old & 0x7FF:
                    raise SdoAbort(SdoAbortCode.VALUE_RANGE,
                                   f"0x{comm:04X}:1: set bit 31 before changing the CAN-ID")
                if any(low <= can_id <= high for low, high in _RESTRICTED_IDS):
                    raise SdoAbort(SdoAbortCode.VALUE_RANGE, f"CAN-ID 0x{can_id:03X} is restricted")
                compile_mapping(store, mapping, for_rpdo)
            store.values[(comm, 1)] = new
            self.rebuild()

        def transmission_type(value: Value) -> None:
            kind = as_int(value)
            if 240 < kind < 254:
                raise SdoAbort(SdoAbortCode.VALUE_RANGE,
                               f"transmission type {kind} is not supported")
            store.values[(comm, 2)] = kind
            self.rebuild()

        def while_invalid(sub: int) -> Callable[[Value], None]:
            def write(value: Value) -> None:
                if self._valid(comm):
                    raise SdoAbort(SdoAbortCode.STATE, f"0x{comm:04X}:{sub} needs the PDO invalid")
                store.values[(comm, sub)] = value
            return write

        def rebuild_after(sub: int) -> Callable[[Value], None]:
            def write(value: Value) -> None:
                store.values[(comm, sub)] = value
                self.rebuild()
            return write

        writers[(comm, 1)] = cob_id
        writers[(comm, 2)] = transmission_type
        for sub in (3, 6):
            if (comm, sub) in store.variables:
                writers[(comm, sub)] = while_invalid(sub)
        if (comm, 5) in store.variables:
            writers[(comm, 5)] = rebuild_after(5)

    def _guard_mapping(self, writers: dict[Key, Callable[[Value], None]], comm: int,
                       mapping: int, for_rpdo: bool) -> None:
        store = self.store

        def count(value: Value) -> None:
            if self._valid(comm):
                raise SdoAbort(SdoAbortCode.STATE, f"0x{mapping:04X}:0 needs the PDO invalid")
            compile_mapping(store, mapping, for_rpdo, count=as_int(value))

        def entry(value: Value) -> None:
            if self._valid(comm):
                raise SdoAbort(SdoAbortCode.STATE, f"0x{mapping:04X} needs the PDO invalid")
            if store.get(mapping, 0) != 0:
                raise SdoAbort(SdoAbortCode.STATE, f"0x{mapping:04X}:0 must be 0 to change entries")
            if value:
                check_entry(store, as_int(value), for_rpdo)

        writers[(mapping, 0)] = count
        for sub in range(1, 1 + 64):
            if (mapping, sub) in store.variables:
                writers[(mapping, sub)] = entry
