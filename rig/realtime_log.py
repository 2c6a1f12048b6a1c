"""The bench session's own bus: a recorder writing the CAN log, and speeds from a log.

:class:`BusRecorder` reads one bus and hands every frame to python-can writers
(``can.Logger``), and lets the session wait for a frame that satisfies a condition.

:func:`axis_moves_from_log` measures an axis's moves from nothing but its cyclic TPDO positions and
their timestamps in a CAN log, as one would on a real machine: the longest move up and the
longest move down, each with its mean speed on the constant-speed plateau (a least-squares
slope of position over time, the acceleration ends trimmed) and its speed ripple.
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import can
import numpy as np

from dbc import AxisSpec, MachineDescription, contract_for
from dbc.codec import FrameCodec
from rig.log_io import read_log
from transports.clock import LISTENER_PRIORITY, enter_realtime

Predicate = Callable[[can.Message], bool]

MOVING_MM_S: Final = 5.0
VELOCITY_SPAN_S: Final = 0.02
HISTORY_FRAMES: Final = 20_000
RECORDER_PRIORITY: Final = LISTENER_PRIORITY
WRITER_PRIORITY: Final = 5
RECEIVE_BATCH_S: Final = 0.001
"""The recorder reads the socket empty, then sleeps this long: never waiting in the socket,
it is never woken by a frame, whose sender would pay for that wake-up in its own send (5-15 µs
on a virtual machine, on every frame of the drives' and the firmware's deadlines)."""
WRITE_POLL_S: Final = 0.05
WRITE_BATCH_FRAMES: Final = 64
STOP_TIMEOUT_S: Final = 10.0
SWITCH_INTERVAL_S: Final = 1e-4
MAX_DRAIN_FRAMES: Final = 10_000
TRIM_FRACTION: Final = 0.15
TRIM_MIN_MM: Final = 40.0
MIN_PLATEAU_FRACTION: Final = 0.3


class BusRecorder:
    """Records every frame of ``bus`` with ``writers`` (python-can listeners such as
    ``can.Logger``) from two background threads, and hands each frame to ``listeners`` too
    (in-memory consumers: a HIL rig's bus model), which need no socket of their own.

    The receive thread only drains the socket (at a real-time priority where permitted) into
    a queue, every ``RECEIVE_BATCH_S``, and serves :meth:`wait_for`; the write thread hands
    the frames to the writers, so a file write held up by the disk (writeback throttling can
    take tens of ms) never keeps the socket from being read. While it records, the
    interpreter hands its lock between threads every 0.1 ms instead of every 5 ms: the
    receive thread gives the lock up at every read from the socket, and would otherwise wait
    up to 5 ms for it each time the write thread is busy, falling behind the bus. The
    garbage collector is kept out meanwhile (objects frozen, automatic collection off): in a
    large process such as a test run, one of its full collections stops every thread for
    tens of ms.
    """

    def __init__(self, bus: can.BusABC, writers: list[can.Listener],
                 listeners: Iterable[can.Listener] = (),
                 cpus: Sequence[int] | None = None) -> None:
        """``cpus``: the CPUs the two threads run on (None: any)."""
        self.bus = bus
        self.cpus = tuple(cpus) if cpus is not None else None
        self.writers = writers
        self.listeners = tuple(listeners)
        self.frames = 0
        self.max_lag_s = 0.0
        self.max_lag_at_s = 0.0
        self.error: BaseException | None = None
        self._history: deque[can.Message] = deque(maxlen=HISTORY_FRAMES)
        self._queue: deque[can.Message] = deque()
        self._queued = threading.Condition()
        self._waiters: list[tuple[Predicate, list[can.Message], threading.Event]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._switch_interval_s = sys.getswitchinterval()
        self._gc_was_enabled = gc.isenabled()
        self._received_all = False
        self._receiver = threading.Thread(target=self._receive, name="can-recorder-rx",
                                          daemon=True)
        self._writer = threading.Thread(target=self._write, name="can-recorder-write",
                                        daemon=True)

    def start(self) -> BusRecorder:
        """Start recording."""
        self._switch_interval_s = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self._gc_was_enabled = gc.isenabled()
        gc.freeze()
        gc.disable()
        self._writer.start()
        self._receiver.start()
        return self

    def stop(self) -> None:
        """Record what is waiting on the bus, write it all, then close the writers."""
        self._stop.set()
        self._receiver.join(STOP_TIMEOUT_S)
        self._writer.join(STOP_TIMEOUT_S)
        for writer in self.writers:
            writer.stop()
        sys.setswitchinterval(self._switch_interval_s)
        gc.unfreeze()
        if self._gc_was_enabled:
            gc.enable()

    def wait_for(self, predicate: Predicate, timeout_s: float,
                 since_s: float | None = None) -> can.Message | None:
        """The first frame that satisfies ``predicate``, None after ``timeout_s``.

        Frames count from now on, or from ``since_s`` (a frame timestamp, epoch seconds) when
        given, among the last frames received. The predicate runs in the receive thread for
        every new frame; keep it cheap.
        """
        found: list[can.Message] = []
        event = threading.Event()
        waiter = (predicate, found, event)
        with self._lock:
            if since_s is not None:
                for msg in self._history:
                    if msg.timestamp >= since_s and predicate(msg):
                        return msg
            self._waiters.append(waiter)
        event.wait(timeout_s)
        with self._lock:
            if waiter in self._waiters:
                self._waiters.remove(waiter)
        return found[0] if found else None

    def _receive(self) -> None:
        bus, queue, queued = self.bus, self._queue, self._queued
        # above the machine's ordinary load, if permitted
        enter_realtime(RECORDER_PRIORITY, self.cpus)
        try:
            drained = 0
            while True:
                stopping = self._stop.is_set()  # then: what is queued in the socket, no more
                msg = bus.recv(0.0)
                if msg is None or drained > MAX_DRAIN_FRAMES:
                    if stopping:
                        return
                    time.sleep(RECEIVE_BATCH_S)
                    continue
                drained += stopping
                self.frames += 1
                lag_s = time.time() - msg.timestamp
                if lag_s > self.max_lag_s:
                    self.max_lag_s = lag_s
                    self.max_lag_at_s = msg.timestamp
                queue.append(msg)
                if len(queue) >= WRITE_BATCH_FRAMES:
                    with queued:
                        queued.notify()
                with self._lock:
                    self._history.append(msg)
                    if self._waiters:
                        self._notify(msg)
        except BaseException as exc:  # a closed bus ends the recording
            self.error = exc
        finally:
            with queued:
                self._received_all = True
                queued.notify()

    def _write(self) -> None:
        queue, queued, writers, listeners = self._queue, self._queued, self.writers, self.listeners
        # Real-time too (below the receiver): preempted by ordinary load while it holds the
        # interpreter lock, this thread would stall the receiver with it.
        enter_realtime(WRITER_PRIORITY, self.cpus)
        try:
            while True:
                with queued:
                    if not queue and not self._received_all:
                        queued.wait(WRITE_POLL_S)
                    done = self._received_all
                while queue:
                    msg = queue.popleft()
                    try:
                        for writer in writers:
                            writer.on_message_received(msg)
                    except OSError as exc:  # a full disk ends the writing, not the listening
                        self.error = exc
                        writers = []
                    for listener in listeners:
                        listener.on_message_received(msg)
                if done and not queue:
                    return
        except BaseException as exc:  # anything else ends both
            self.error = exc

    def _notify(self, msg: can.Message) -> None:
        for waiter in list(self._waiters):
            predicate, found, event = waiter
            if predicate(msg):
                found.append(msg)
                self._waiters.remove(waiter)
                event.set()


@dataclass(frozen=True)
class Move:
    """One move of an axis as the log shows it (positions in mm, speeds in mm/s)."""

    direction: str
    start_mm: float
    end_mm: float
    duration_s: float
    plateau_speed_mm_s: float
    plateau_ripple_pct: float
    plateau_samples: int

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return dict(vars(self))


def feedback_positions(frames: Iterable[can.Message], codec: FrameCodec) -> tuple[Any, Any]:
    """Timestamps (s) and positions (increments) of a drive's cyclic feedback frames (the
    codec of the TPDO that maps ``position_actual``)."""
    times: list[float] = []
    positions: list[int] = []
    frame_id, length, decode = codec.frame_id, codec.length, codec.decode
    for msg in frames:
        if msg.arbitration_id == frame_id and len(msg.data) == length and not msg.is_error_frame:
            times.append(msg.timestamp)
            positions.append(decode(msg.data).position_actual)
    return np.asarray(times, dtype=float), np.asarray(positions, dtype=float)


def _runs(mask: Any) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs of a boolean array."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _measure(direction: str, t_s: Any, x_mm: Any, velocity: Any, start: int,
             stop: int) -> Move | None:
    x_start, x_end = float(x_mm[start]), float(x_mm[stop - 1])
    length_mm = abs(x_end - x_start)
    trim_mm = min(max(TRIM_FRACTION * length_mm, TRIM_MIN_MM),
                  (1 - MIN_PLATEAU_FRACTION) / 2 * length_mm)
    low, high = sorted((x_start, x_end))
    window = slice(start, stop)
    inside = (x_mm[window] >= low + trim_mm) & (x_mm[window] <= high - trim_mm)
    t_plateau, x_plateau = t_s[window][inside], x_mm[window][inside]
    if t_plateau.size < 3:
        return None
    slope = float(np.polyfit(t_plateau - t_plateau[0], x_plateau, 1)[0])
    v_plateau = velocity[window][inside]
    ripple = float(np.ptp(v_plateau) / abs(slope) * 100) if slope else float("nan")
    return Move(direction, x_start, x_end, float(t_s[stop - 1] - t_s[start]), abs(slope),
                ripple, int(t_plateau.size))


def axis_moves(t_s: Any, position_mm: Any) -> dict[str, Move]:
    """The longest move ``up`` and the longest move ``down`` of position samples."""
    if t_s.size < 10:
        return {}
    order = np.argsort(t_s, kind="stable")
    t_s, x_mm = t_s[order], position_mm[order]
    dt = float(np.median(np.diff(t_s))) or 1e-3
    span = max(1, round(VELOCITY_SPAN_S / dt / 2))
    velocity = np.zeros_like(x_mm)
    velocity[span:-span] = (x_mm[2 * span:] - x_mm[:-2 * span]) / (t_s[2 * span:] - t_s[:-2 * span])
    moves: dict[str, Move] = {}
    for direction, mask in (("up", velocity > MOVING_MM_S), ("down", velocity < -MOVING_MM_S)):
        runs = _runs(mask)
        if not runs:
            continue
        start, stop = max(runs, key=lambda run: abs(x_mm[run[1] - 1] - x_mm[run[0]]))
        move = _measure(direction, t_s, x_mm, velocity, start, stop)
        if move is not None:
            moves[direction] = move
    return moves


def axis_moves_from_log(path: Path, machine: MachineDescription, axis: AxisSpec
                        ) -> dict[str, Move]:
    """The longest moves up and down of ``axis`` in the CAN log at ``path``."""
    pdo = axis.feedback_pdo
    assert pdo is not None  # the description checks it
    codec = contract_for(machine).pdo(f"TPDO{pdo.number}", axis.node_id)
    t_s, position_inc = feedback_positions(read_log(path), codec)
    return axis_moves(t_s, position_inc * axis.scaling.metres_per_increment * 1e3)
