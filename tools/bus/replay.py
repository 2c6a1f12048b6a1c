"""``broach replay``: play a CAN log onto a bus, with its original timing or as fast as possible.

Any format python-can reads works. Pacing:

- ``--realtime`` (default): the recorded gaps between frames, through :class:`can.MessageSync`
  (sleeps; a SYNC period jitters by about as much as the OS oversleeps, ~0.1-1 ms at p99);
- ``--precise``: the recorded gaps, sleeping until shortly before each frame and spinning the
  rest (p99 jitter in the tens of µs, at the cost of a busy core);
- ``--fast``: back to back.

The two timed pacings never go faster than the wire: a log recorded in lockstep stamps all frames
of a cycle with one time, and a replay that fell behind catches up, but a real bus spaces frames
by their bit time. Up to :data:`WIRE_BURST_FRAMES` frames may go back to back; beyond that each
waits for its nominal bit time at the bus bitrate (``--bitrate``, default 1 Mbit/s). This also
keeps receivers with short queues (``unixcan``: about 10 frames) from overflowing.

Frames go out as recorded (ID, flags, data) without their old channel; ``--loop`` starts over
at the end until Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import can
from rich.console import Console

from dbc import frame_bits_nominal
from rig.log_io import LogError, load_log, plain_copy
from tools.bus.options import (
    DEFAULT_BITRATE_BIT_S,
    BusOpenError,
    add_bus_options,
    bitrate_bit_s,
    describe_bus,
    open_session_bus,
)

SKIP_GAPS_ABOVE_S = 3600.0  # MessageSync's cap on a recorded silence
SPIN_BEFORE_S = 0.0003  # --precise: spin this long before each frame instead of sleeping
PACINGS = ("realtime", "precise", "fast")
WIRE_BURST_FRAMES = 8
_WIRE_BURST_BITS = WIRE_BURST_FRAMES * frame_bits_nominal(8)


class WirePacer:
    """Holds frames back so that the bus never carries more than its bitrate allows."""

    def __init__(self, bitrate_bit_s: int = DEFAULT_BITRATE_BIT_S) -> None:
        self.bitrate_bit_s = bitrate_bit_s
        self.capacity_s = _WIRE_BURST_BITS / bitrate_bit_s
        self.credit_s = self.capacity_s
        self.last_s = time.perf_counter()

    def wait(self, msg: can.Message) -> None:
        """Return once the wire has room for ``msg`` (after a spin of at most one frame time)."""
        cost_s = frame_bits_nominal(min(msg.dlc, 8)) / self.bitrate_bit_s
        now_s = time.perf_counter()
        self.credit_s = min(self.capacity_s, self.credit_s + now_s - self.last_s)
        self.last_s = now_s
        if self.credit_s < cost_s:
            ready_s = now_s + cost_s - self.credit_s
            while time.perf_counter() < ready_s:
                pass
            self.credit_s, self.last_s = cost_s, ready_s
        self.credit_s -= cost_s


def precise_sync(frames: Sequence[can.Message], spin_s: float = SPIN_BEFORE_S
                 ) -> Iterator[can.Message]:
    """Yield frames at their recorded offsets from the first: sleep, then spin ``spin_s``."""
    if not frames:
        return
    start_s = time.perf_counter()
    first_s = frames[0].timestamp
    for msg in frames:
        target_s = start_s + (msg.timestamp - first_s)
        remaining_s = target_s - time.perf_counter()
        if remaining_s > SKIP_GAPS_ABOVE_S:  # a long recorded silence is cut short
            start_s -= remaining_s - SKIP_GAPS_ABOVE_S
            target_s = start_s + (msg.timestamp - first_s)
            remaining_s = SKIP_GAPS_ABOVE_S
        if remaining_s > spin_s:
            time.sleep(remaining_s - spin_s)
        while time.perf_counter() < target_s:
            pass
        yield msg


@dataclass
class ReplayResult:
    """What a replay did.

    Attributes:
        frames_sent: Frames the bus accepted.
        frames_failed: Frames the bus refused (counted, not fatal).
        passes: Times the log was played from start to end.
        last_error: The last send error, if any.
    """

    frames_sent: int = 0
    frames_failed: int = 0
    passes: int = 0
    last_error: str | None = None


def replay(frames: Iterable[can.Message], bus: can.BusABC, pacing: str = "realtime",
           loops: int | None = 1, stop: threading.Event | None = None,
           skip_error_frames: bool = False, result: ReplayResult | None = None,
           bitrate_bit_s: int = DEFAULT_BITRATE_BIT_S) -> ReplayResult:
    """Send frames onto a bus.

    Args:
        frames: The recorded frames, in order.
        bus: Where to send them.
        pacing: ``"realtime"`` (recorded timing, ``can.MessageSync``), ``"precise"`` (recorded
            timing, sleep then spin) or ``"fast"`` (back to back).
        loops: Passes over the frames; None for endless (until ``stop`` or Ctrl-C).
        stop: Set it to end the replay early.
        skip_error_frames: Leave error frames out (interfaces that cannot send them).
        result: Counts to update as frames go out (still right after a KeyboardInterrupt).
        bitrate_bit_s: The bus bitrate the timed pacings respect (see :class:`WirePacer`).
    """
    if pacing not in PACINGS:
        raise ValueError(f"pacing must be one of {', '.join(PACINGS)}, got {pacing!r}")
    recorded = [plain_copy(msg) for msg in frames
                if not (skip_error_frames and msg.is_error_frame)]
    result = ReplayResult() if result is None else result
    while loops is None or result.passes < loops:
        source: Iterable[can.Message] = recorded
        if pacing == "realtime":
            source = can.MessageSync(recorded, timestamps=True, skip=SKIP_GAPS_ABOVE_S)
        elif pacing == "precise":
            source = precise_sync(recorded)
        pacer = None if pacing == "fast" else WirePacer(bitrate_bit_s)
        for msg in source:
            if stop is not None and stop.is_set():
                return result
            if pacer is not None:
                pacer.wait(msg)
            try:
                bus.send(msg)
            except can.CanError as exc:
                result.frames_failed += 1
                result.last_error = str(exc)
            else:
                result.frames_sent += 1
        result.passes += 1
        if not recorded:
            break
    return result


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``replay`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "replay", help="play a CAN log onto a bus",
        description="Play a CAN log (any python-can format) onto a bus, with the recorded "
        "timing (default) or as fast as the bus takes frames.",
    )
    parser.add_argument("log", type=Path, help="the CAN log to play")
    add_bus_options(parser)
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--realtime", dest="pacing", action="store_const", const="realtime",
                        default="realtime",
                        help="keep the recorded gaps between frames (can.MessageSync, default)")
    timing.add_argument("--precise", dest="pacing", action="store_const", const="precise",
                        help="keep the recorded gaps, spinning before each frame (busy core)")
    timing.add_argument("--fast", dest="pacing", action="store_const", const="fast",
                        help="send the frames back to back")
    parser.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    parser.add_argument("--skip-error-frames", action="store_true",
                        help="leave error frames out (for interfaces that cannot send them)")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace, console: Console) -> int:
    """Replay the log; 2 if the log or the bus cannot be opened, 1 if frames were refused."""
    try:
        frames = load_log(args.log)
    except LogError as exc:
        print(f"broach replay: error: {exc}", file=sys.stderr)
        return 2
    try:
        bus = open_session_bus(args, "replay")
    except BusOpenError as exc:
        print(f"broach replay: error: {exc}", file=sys.stderr)
        return 2
    result = ReplayResult()
    try:
        replay(frames, bus, pacing=args.pacing, loops=None if args.loop else 1,
               skip_error_frames=args.skip_error_frames, result=result,
               bitrate_bit_s=bitrate_bit_s(args))
    except KeyboardInterrupt:
        console.print("replay interrupted")
    finally:
        bus.shutdown()
    console.print(f"replayed {len(frames)} frames from {args.log} onto {describe_bus(args)}: "
                  f"{result.frames_sent} sent, {result.frames_failed} refused, "
                  f"{result.passes} pass(es)")
    if result.frames_failed:
        console.print(f"last send error: {result.last_error}")
        return 1
    return 0
