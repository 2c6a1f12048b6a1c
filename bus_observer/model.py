"""What the dashboard knows about the bus: a pure model fed one frame at a time.

:meth:`BusModel.feed` is the only thing done per frame, so it stays cheap: a counter, a table
lookup for the frame's bits, and the frame's own decoder storing raw values. Everything derived
(SI values, rates, load, jitter, missing frames) is computed by :meth:`BusModel.snapshot`, which
the view calls a few times a second. All times are the frames' own timestamps, so the model
gives the same answer fed live, from a replay or straight from a log file.

Threads: one thread feeds, any other may take snapshots without a lock. A snapshot only reads,
and takes every container it walks (dicts, deques) with one C-level copy first, which the GIL
makes atomic; so the receiving thread never waits for a snapshot.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import can

from bus_observer.schedule import (
    Expected,
    SyncStats,
    expected_frames,
    frame_rows,
    sync_view,
)
from bus_observer.views import (
    BusView,
    DriveView,
    EmcyEvent,
    FrameRow,
    MachineView,
    Snapshot,
    Trends,
)
from dbc import (
    AxisSpec,
    Contract,
    frame_bits_nominal,
    frame_bits_worst_case,
    load_contract,
    load_machine,
)
from dbc.cia301 import NmtState
from dbc.cia402 import MODE_CSP, MODE_CST, MODE_CSV, MODE_HOMING, state_from_statusword
from dbc.codec import FrameCodec
from dbc.emcy import emcy_meaning

DI_BITS = ((0x1, "-limit"), (0x2, "+limit"), (0x4, "home"), (0x8, "interlock"),
           (1 << 16, "clamp"))  # 0x60FD; bit 16 is the clamp-closed sensor of the main drive
DO_BITS = ((0x1, "brake"), (1 << 16, "clamp valve"))
MACHINE_FLAG_BITS = ((0x1, "homed"), (0x2, "clamped"), (0x4, "drives enabled"),
                     (0x8, "warning"), (0x10, "fault"))
NMT_NAMES = {int(state): state.label for state in NmtState}
MODE_NAMES = {MODE_HOMING: "homing", MODE_CSP: "CSP", MODE_CSV: "CSV", MODE_CST: "CST"}
EMCY_HISTORY = 8
EXTENDED_KEY = 1 << 31  # extended IDs are counted apart from 11-bit ones
_WORST_BITS = tuple(frame_bits_worst_case(n) for n in range(9))
_NOMINAL_BITS = tuple(frame_bits_nominal(n) for n in range(9))

Handler = Callable[[bytes | bytearray, float], None]
Decode = Callable[[bytes | bytearray], Any]  # the frame's NamedTuple


def _names(bits: Iterable[tuple[int, str]], word: int | None) -> tuple[str, ...]:
    return () if word is None else tuple(name for bit, name in bits if word & bit)


def _decoded(method: Callable[[Any, float], None], decode: Decode) -> Handler:
    """A handler that decodes the data and passes the values to ``method``."""

    def handle(data: bytes | bytearray, t: float) -> None:
        method(decode(data), t)

    return handle


class _Drive:
    """Raw values of one drive as they last arrived, by object name (None: not seen yet)."""

    def __init__(self, axis: AxisSpec) -> None:
        self.node_id = axis.node_id
        self.axis = axis
        self.nmt: int | None = None
        self.statusword: int | None = None
        self.position_actual: int | None = None
        self.torque_actual: int | None = None
        self.velocity_actual: int | None = None
        self.digital_inputs: int | None = None
        self.digital_outputs: int | None = None
        self.error_code: int | None = None
        self.following_error_actual: int | None = None
        self.modes_display: int | None = None
        self.thermal_load: int | None = None
        self.emcy: deque[EmcyEvent] = deque(maxlen=EMCY_HISTORY)
        self.emcy_count = 0
        self.last_frame_s: float | None = None


class BusModel:
    """Per drive, machine and bus state, fed with :meth:`feed`; read with :meth:`snapshot`."""

    def __init__(self, contract: Contract | None = None, bitrate_bit_s: int = 1_000_000,
                 window_s: float = 1.0, trend_s: float = 10.0) -> None:
        self.contract = contract or load_contract()
        self.bitrate_bit_s = bitrate_bit_s
        self.window_s = window_s
        self.trend_s = trend_s
        c = self.contract
        self.machine = c.machine or load_machine()
        self.sync_period_s = self.machine.bus.period_s
        self.drives = {axis.node_id: _Drive(axis) for axis in self.machine.axes}
        status = c.db.get_message_by_name("CTRL_STATUS").get_signal_by_name("CycleStep")
        self.step_names = {int(raw): str(name) for raw, name in (status.choices or {}).items()}
        self.frames_total = 0
        self.error_frames = 0
        self.last_error_frame_s: float | None = None
        self.first_frame_s: float | None = None
        self.last_frame_s: float | None = None
        self.totals: dict[int, int] = {}
        self.dlc: dict[int, int] = {}
        self.malformed: dict[int, int] = {}
        self._window_start_s = 0.0
        self._window_end_s = -1.0  # the first frame opens the first window
        self._window_totals: dict[int, int] = {}
        self._window_bits_worst = self._window_bits_nominal = 0
        self.rates: dict[int, float] = {}
        self.load_worst_pct = self.load_nominal_pct = 0.0
        self.sync = SyncStats(self.sync_period_s)
        self.expected = expected_frames(c, self.sync_period_s)
        self._per_sync = [e for e in self.expected.values() if e.every_n_syncs == 1]
        self._timed = {e.key: e for e in self.expected.values() if e.every_n_syncs is None}
        self.step: int | None = None
        self.cycle_count: int | None = None
        self.tracking_error_mm: float | None = None
        self.force_kn: float | None = None
        self.machine_flags: int | None = None
        self.asmpid: tuple[float, float, float, float] | None = None
        self.timing: tuple[int, int, int, int] | None = None
        self.controller_nmt: int | None = None
        self.last_nmt_command: tuple[int, int] | None = None
        maxlen = max(int(trend_s * 200), 10)
        self.trend_error: deque[tuple[float, float]] = deque(maxlen=maxlen)
        self.trend_force: deque[tuple[float, float]] = deque(maxlen=maxlen)
        self.trend_speed: deque[tuple[float, float]] = deque(maxlen=maxlen)
        self._handlers = self._build_handlers()

    # ----------------------------------------------------------------------------- per frame
    def feed(self, msg: can.Message) -> None:
        """Take one frame into the model."""
        t = msg.timestamp
        if t >= self._window_end_s:
            self._rotate(t)
        self.last_frame_s = t
        self.frames_total += 1
        if msg.is_error_frame:
            self.error_frames += 1
            self.last_error_frame_s = t
            return
        key = msg.arbitration_id
        if msg.is_extended_id:
            key |= EXTENDED_KEY
        totals = self.totals
        count = totals.get(key, 0)
        totals[key] = count + 1
        dlc = msg.dlc
        if dlc <= 8:
            self._window_bits_worst += _WORST_BITS[dlc]
            self._window_bits_nominal += _NOMINAL_BITS[dlc]
        if key not in self.dlc:
            self._first_seen(key, dlc, count, t)
        timed = self._timed.get(key)
        if timed is not None:
            timed.last_time_s = t
        handler = self._handlers.get(key)
        if handler is not None and not msg.is_remote_frame:
            try:
                handler(msg.data, t)
            except Exception:  # a malformed frame is counted, never a crash
                self.malformed[key] = self.malformed.get(key, 0) + 1

    def feed_all(self, frames: Iterable[can.Message]) -> int:
        """Feed every frame of an iterable; return how many."""
        count = 0
        for msg in frames:
            self.feed(msg)
            count += 1
        return count

    def _first_seen(self, key: int, dlc: int, count_before: int, t: float) -> None:
        self.dlc[key] = dlc
        if self.first_frame_s is None:
            self.first_frame_s = t
        expected = self.expected.get(key)
        if expected is not None:
            expected.activate(self.sync.count, t, count_before)

    def _rotate(self, t: float) -> None:
        """Close the rate window (frame time) and open the one holding ``t``."""
        if self._window_end_s >= 0:
            span_s = self.window_s
            before = self._window_totals
            self.rates = {key: (n - before.get(key, 0)) / span_s
                          for key, n in self.totals.items()}
            self.load_worst_pct = 100.0 * self._window_bits_worst / span_s / self.bitrate_bit_s
            self.load_nominal_pct = (100.0 * self._window_bits_nominal / span_s
                                     / self.bitrate_bit_s)
        self._window_totals = dict(self.totals)
        self._window_bits_worst = self._window_bits_nominal = 0
        self._window_start_s = t
        self._window_end_s = t + self.window_s

    def _build_handlers(self) -> dict[int, Handler]:
        c = self.contract
        handlers: dict[int, Handler] = {c.codec("SYNC").frame_id: self._on_sync,
                                        c.codec("NMT").frame_id: self._on_nmt}
        for node_id, drive in self.drives.items():
            for kind, make in (("EMCY", self._emcy), ("HEARTBEAT", self._heartbeat)):
                codec = c.pdo(kind, node_id)
                handlers[codec.frame_id] = make(drive, codec.decode)
            for pdo in drive.axis.tpdos:
                codec = c.pdo(f"TPDO{pdo.number}", node_id)
                handlers[codec.frame_id] = self._tpdo(drive, codec)
            outputs = drive.axis.rpdo_with("digital_outputs")
            if outputs is not None:
                codec = c.pdo(f"RPDO{outputs.number}", node_id)
                handlers[codec.frame_id] = self._outputs(drive, codec)
        for name, method in (("CTRL_STATUS", self._on_status), ("CTRL_ASMPID", self._on_asmpid),
                             ("CTRL_TIMING", self._on_timing),
                             ("HEARTBEAT_CTRL", self._on_controller_heartbeat)):
            codec = c.codec(name)
            handlers[codec.frame_id] = _decoded(method, codec.decode)
        return handlers

    # ------------------------------------------------------------------------------ handlers
    def _on_sync(self, data: bytes | bytearray, t: float) -> None:
        self.sync.on_sync(t)
        totals = self.totals
        for expected in self._per_sync:
            if expected.active:
                expected.on_sync(totals.get(expected.key, 0))

    def _on_nmt(self, data: bytes | bytearray, t: float) -> None:
        self.last_nmt_command = (data[0], data[1])

    def _tpdo(self, drive: _Drive, codec: FrameCodec) -> Handler:
        """Store a TPDO's objects by name; the cutting axis's velocity feeds the speed trend."""
        decode_into, length = codec.decode_into, codec.length
        trend = (self.trend_speed if drive.axis.cutting and "velocity_actual" in codec.field_names
                 else None)
        mm = drive.axis.scaling.metres_per_increment * 1e3

        def handle(data: bytes | bytearray, t: float) -> None:
            if len(data) != length:
                raise ValueError(f"{codec.name}: {len(data)} data bytes, mapped {length}")
            decode_into(drive, data)
            drive.last_frame_s = t
            if trend is not None and drive.velocity_actual is not None:
                trend.append((t, drive.velocity_actual * mm))
        return handle

    def _outputs(self, drive: _Drive, codec: FrameCodec) -> Handler:
        def handle(data: bytes | bytearray, t: float) -> None:
            drive.digital_outputs = codec.decode(data).digital_outputs
        return handle

    def _emcy(self, drive: _Drive, decode: Decode) -> Handler:
        def handle(data: bytes | bytearray, t: float) -> None:
            emcy = decode(data)
            drive.emcy.append(EmcyEvent(t, drive.node_id, emcy.error_code, emcy.error_register,
                                        emcy.manufacturer_error, emcy_meaning(emcy.error_code)))
            drive.emcy_count += 1
            drive.last_frame_s = t
        return handle

    def _heartbeat(self, drive: _Drive, decode: Decode) -> Handler:
        def handle(data: bytes | bytearray, t: float) -> None:
            state = decode(data).nmt_state
            if state != drive.nmt:
                self._node_state_changed(drive.node_id, state, t)
            drive.nmt = state
            drive.last_frame_s = t
        return handle

    def _node_state_changed(self, node_id: int, state: int, t: float) -> None:
        """A drive left (or entered) operational: its PDOs start over; boot-up restarts all."""
        for expected in self.expected.values():
            if expected.node_id != node_id:
                continue
            if (state == NmtState.INITIALISING if expected.is_heartbeat
                    else state != NmtState.OPERATIONAL):
                expected.deactivate(self.totals.get(expected.key, 0), self.sync.count, t)
                self.dlc.pop(expected.key, None)

    def _on_status(self, values: Any, t: float) -> None:
        self.step, self.cycle_count = int(values.cycle_step), int(values.cycle_count)
        self.machine_flags = int(values.machine_flags)
        self.tracking_error_mm = values.tracking_error
        self.force_kn = values.cutting_force_estimate
        self.trend_error.append((t, values.tracking_error))
        self.trend_force.append((t, values.cutting_force_estimate))

    def _on_asmpid(self, values: Any, t: float) -> None:
        self.asmpid = (values.sliding_surface, values.gain_kp, values.gain_ki, values.gain_kd)

    def _on_timing(self, values: Any, t: float) -> None:
        self.timing = (int(values.sync_jitter_p99), int(values.sync_jitter_max),
                       int(values.overruns), int(values.missed_tpdo))

    def _on_controller_heartbeat(self, values: Any, t: float) -> None:
        self.controller_nmt = int(values.nmt_state)

    # ------------------------------------------------------------------------------ snapshot
    def snapshot(self, now_s: float | None = None) -> Snapshot:
        """Everything the view shows, in SI, at frame time ``now_s`` (default: the last frame).

        Rates and load are those of the last complete window; a window that should have closed
        by ``now_s`` without frames reads as silence (0 frames/s).
        """
        now = self.last_frame_s if now_s is None else now_s
        stale = now is not None and now >= self._window_end_s + self.window_s
        rates = {} if stale else self.rates
        rows = frame_rows(self, rates, self.last_frame_s)  # silence is shown, not "missing"
        sync = sync_view(self.sync)
        return Snapshot(
            time_s=now,
            drives=tuple(self._drive_view(d, now) for d in self.drives.values()),
            machine=self._machine_view(),
            bus=BusView(
                frames_total=self.frames_total,
                frames_per_s=sum(rates.values()),
                load_worst_pct=0.0 if stale else self.load_worst_pct,
                load_nominal_pct=0.0 if stale else self.load_nominal_pct,
                bitrate_bit_s=self.bitrate_bit_s,
                sync=sync,
                error_frames=self.error_frames,
                missing=sum(row.missing for row in rows),
                late=sum(row.late for row in rows),
                malformed=sum(self.malformed.values()),
                rows=rows,
                first_frame_s=self.first_frame_s,
                last_frame_s=self.last_frame_s,
            ),
            trends=self._trends(now),
        )

    def _drive_view(self, d: _Drive, now: float | None) -> DriveView:
        scale = d.axis.scaling
        mm = scale.metres_per_increment * 1e3
        return DriveView(
            node_id=d.node_id,
            axis=d.axis.name,
            present=d.last_frame_s is not None,
            nmt=None if d.nmt is None else NMT_NAMES.get(d.nmt, f"0x{d.nmt:02X}"),
            state=None if d.statusword is None else state_from_statusword(d.statusword).value,
            statusword=d.statusword,
            mode=None if d.modes_display is None else MODE_NAMES.get(d.modes_display,
                                                                      str(d.modes_display)),
            position_mm=None if d.position_actual is None else d.position_actual * mm,
            velocity_mm_s=None if d.velocity_actual is None else d.velocity_actual * mm,
            torque_nm=(None if d.torque_actual is None
                       else scale.permille_to_nm(d.torque_actual)),
            following_error_mm=(None if d.following_error_actual is None
                                else d.following_error_actual * mm),
            i2t_pct=d.thermal_load,
            error_code=d.error_code,
            inputs=_names(DI_BITS, d.digital_inputs),
            outputs=_names(DO_BITS, d.digital_outputs),
            emcy_history=tuple(reversed(d.emcy)),
            emcy_count=d.emcy_count,
            age_s=None if d.last_frame_s is None or now is None else now - d.last_frame_s,
        )

    def _machine_view(self) -> MachineView:
        step_name = None if self.step is None else self.step_names.get(self.step, str(self.step))
        s, kp, ki, kd = self.asmpid if self.asmpid else (None, None, None, None)
        return MachineView(
            step=self.step, step_name=step_name, cycle_count=self.cycle_count,
            tracking_error_mm=self.tracking_error_mm, force_kn=self.force_kn,
            flags=_names(MACHINE_FLAG_BITS, self.machine_flags),
            sliding_surface_mm_s=s, kp=kp, ki=ki, kd=kd,
            controller_timing=self.timing, controller_nmt=self.controller_nmt,
        )

    def _trends(self, now: float | None) -> Trends:
        start = (now or 0.0) - self.trend_s

        def recent(points: deque[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
            copied = tuple(points)  # one C-level copy, before any filtering
            return tuple(p for p in copied if p[0] >= start)

        return Trends(window_s=self.trend_s, end_s=now, tracking_error_mm=recent(self.trend_error),
                      force_kn=recent(self.trend_force), speed_mm_s=recent(self.trend_speed))


__all__ = ["BusModel", "Expected", "FrameRow"]
