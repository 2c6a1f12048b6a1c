"""``broach dashboard``: a live terminal view of the bus that only listens.

A receive thread feeds every frame into the :class:`~bus_observer.model.BusModel` (about a
microsecond per frame); the main thread renders a snapshot at ``--refresh-hz``
(12 by default) with rich, reads the keyboard and quits on ``q`` or Ctrl-C, restoring the
terminal. ``--replay LOG`` feeds a log (original timing, or all at once with ``--fast``)
instead of a bus; when the log has ended the view says so and keeps its last values.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import signal
import sys
import termios
import threading
import time
import tty
from collections.abc import Iterator
from pathlib import Path
from types import FrameType

import can
from rich.console import Console
from rich.live import Live

from bus_observer.model import BusModel
from bus_observer.views import Snapshot
from dbc import ContractError, load_contract
from rig.log_io import LogError, check_log_path, read_log, transport_lost
from tools.args import positive_float
from tools.bus.options import (
    BusOpenError,
    add_bus_options,
    bitrate_bit_s,
    describe_bus,
    open_session_bus,
)
from tools.dashboard.view import render
from transports.clock import LISTENER_PRIORITY, enter_realtime

RECEIVE_TIMEOUT_S = 0.1
REFRESH_HZ = 12.0  # at least 10 screens per second even when a render runs late
SWITCH_INTERVAL_S = 0.0001  # the receive thread gets the GIL back within 0.1 ms of a frame
QUIT_KEYS = (b"q", b"Q")


class ModelListener(can.Listener):
    """Feeds frames into a model and remembers when the last one came (one feeding thread)."""

    def __init__(self, model: BusModel) -> None:
        self.model = model
        self.last_rx_monotonic_s: float | None = None
        self.error: str | None = None
        self.finished = False  # a replayed log has ended: no frame will come

    def on_message_received(self, msg: can.Message) -> None:
        """Take one frame."""
        self.model.feed(msg)
        self.last_rx_monotonic_s = time.monotonic()

    def on_error(self, exc: Exception) -> None:
        """Remember a receive error to show it."""
        self.error = f"{type(exc).__name__}: {exc}"

    def silence_s(self) -> float | None:
        """Seconds since the last frame, None before the first."""
        last = self.last_rx_monotonic_s
        return None if last is None else time.monotonic() - last

    def on_log_end(self) -> None:
        """The replayed log has ended: keep showing it as of its last frame."""
        self.finished = True

    def snapshot(self) -> tuple[Snapshot, float | None]:
        """A snapshot at the frame time of now (extrapolated), and the silence in seconds;
        after the end of a replay, the snapshot at its last frame and no silence."""
        if self.finished:
            return self.model.snapshot(), None
        silence = self.silence_s()
        last = self.model.last_frame_s
        now = None if last is None or silence is None else last + silence
        return self.model.snapshot(now), silence  # lock-free: see bus_observer.model


class Receiver(threading.Thread):
    """Reads a bus until stopped and hands every frame to the listener."""

    def __init__(self, bus: can.BusABC, listener: ModelListener) -> None:
        super().__init__(name="dashboard-rx", daemon=True)
        self.bus, self.listener = bus, listener
        self.stopping = threading.Event()

    def run(self) -> None:
        """Receive until stopped; a bus error ends the thread and is shown."""
        # Above ordinary load, below the machine's processes, where permitted (as the
        # session's recorder): a render or another process does not hold the socket unread.
        enter_realtime(LISTENER_PRIORITY)
        recv, on_frame = self.bus.recv, self.listener.on_message_received
        try:
            while not self.stopping.is_set():
                msg = recv(RECEIVE_TIMEOUT_S)
                if msg is not None:
                    on_frame(msg)
        except Exception as exc:  # shown on screen; the view keeps running
            if not self.stopping.is_set():
                self.listener.on_error(exc)


class LogFeeder(threading.Thread):
    """Feeds a log into the listener with its original timing (``--replay``)."""

    def __init__(self, log: Path, listener: ModelListener, realtime: bool) -> None:
        super().__init__(name="dashboard-replay", daemon=True)
        self.log, self.listener, self.realtime = log, listener, realtime
        self.stopping = threading.Event()
        self.log_error: LogError | None = None
        """Why the log could not be read to its end (None: it could)."""

    def run(self) -> None:
        """Feed until the log ends or the dashboard stops."""
        try:
            frames = read_log(self.log)
            source = can.MessageSync(frames, timestamps=True) if self.realtime else frames
            for msg in source:
                if self.stopping.is_set():
                    return
                self.listener.on_message_received(msg)
            self.listener.on_log_end()
        except LogError as exc:
            self.log_error = exc
            self.listener.on_error(exc)


@contextlib.contextmanager
def keyboard() -> Iterator[int | None]:
    """Put the terminal on stdin in cbreak mode (keys unbuffered, Ctrl-C still a signal)."""
    if not sys.stdin.isatty():
        yield None
        return
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield fd
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _quit_pressed(fd: int | None, timeout_s: float) -> bool:
    """Wait up to ``timeout_s`` for a key; True if it was a quit key."""
    if fd is None:
        time.sleep(timeout_s)  # no keyboard: only the signals end the view
        return False
    readable, _, _ = select.select([fd], [], [], max(timeout_s, 0.0))
    if not readable:
        return False
    keys = os.read(fd, 64)
    return any(key in keys for key in QUIT_KEYS)


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def show(listener: ModelListener, console: Console, source: str, refresh_hz: float,
         bus: can.BusABC | None = None) -> float:
    """Render until ``q`` or Ctrl-C; return the achieved screens per second."""
    period_s = 1.0 / refresh_hz
    screens = 0
    started = time.monotonic()
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        with keyboard() as fd, Live(console=console, screen=True, auto_refresh=False,
                                    redirect_stdout=False, redirect_stderr=False) as live:
            next_s = time.monotonic()
            while True:
                snapshot, silence = listener.snapshot()
                width, height = console.size
                live.update(render(snapshot, width, height, source, silence, listener.error,
                                   transport_lost(bus), listener.finished), refresh=True)
                screens += 1
                next_s += period_s
                now = time.monotonic()
                if next_s < now:  # rendering fell behind: do not try to catch up
                    next_s = now
                if _quit_pressed(fd, next_s - now):
                    break
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
    elapsed_s = time.monotonic() - started
    return screens / elapsed_s if elapsed_s > 0 else 0.0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``dashboard`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "dashboard", help="live terminal view of the bus (listens only)",
        description="Show the drives (NMT, CiA 402 state and mode, position, velocity, torque, "
        "following error, I²t, inputs, EMCY), the machine (cycle step and count, force, ASMPID) "
        "and the bus (frames/s per COB-ID, load, SYNC jitter, missing and late PDOs, error "
        "frames) of a live CAN bus. Only listens. q or Ctrl-C quits.",
    )
    add_bus_options(parser)
    parser.add_argument("--replay", type=Path, default=None, metavar="LOG",
                        help="show a log instead of a bus, with its original timing")
    parser.add_argument("--fast", action="store_true",
                        help="with --replay: feed the whole log at once")
    parser.add_argument("--refresh-hz", type=positive_float("refresh-hz", 60.0),
                        default=REFRESH_HZ, help=f"screens per second (default {REFRESH_HZ:g})")
    parser.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the contract)")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace, console: Console) -> int:
    """Open the bus (or the log) and show it; 2 if it cannot be opened."""
    try:
        contract = load_contract(args.dbc)
    except ContractError as exc:
        print(f"broach dashboard: error: {exc}", file=sys.stderr)
        return 2
    model = BusModel(contract, bitrate_bit_s=bitrate_bit_s(args))
    listener = ModelListener(model)
    worker: Receiver | LogFeeder
    bus: can.BusABC | None = None
    if args.replay is not None:
        try:
            check_log_path(args.replay)
        except LogError as exc:
            print(f"broach dashboard: error: {exc}", file=sys.stderr)
            return 2
        worker, source = LogFeeder(args.replay, listener, not args.fast), str(args.replay)
    else:
        try:
            bus = open_session_bus(args, "dashboard")
        except BusOpenError as exc:
            print(f"broach dashboard: error: {exc}", file=sys.stderr)
            return 2
        worker, source = Receiver(bus, listener), describe_bus(args)
    listener.snapshot()  # the first snapshot warms numpy up: not while frames wait on the lock
    switch_interval_s = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    worker.start()
    try:
        screens_per_s = show(listener, console, source, args.refresh_hz, bus)
    finally:
        worker.stopping.set()
        worker.join(timeout=1.0)
        lost = transport_lost(bus)
        if bus is not None:
            bus.shutdown()
        sys.setswitchinterval(switch_interval_s)
    dropped = f", {lost} lost by the transport" if lost else ""
    console.print(f"broach dashboard: {model.frames_total} frames from {source}{dropped}, "
                  f"{screens_per_s:.1f} screens/s")
    if isinstance(worker, LogFeeder) and worker.log_error is not None:
        print(f"broach dashboard: error: {worker.log_error}", file=sys.stderr)
        return 2
    return 0
