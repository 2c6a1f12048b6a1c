"""Round-trip latency and 1 kHz stream loss of the `unixcan` bus between two processes.

A spawned child echoes every frame back. Two measurements:

1. ping-pong: one frame out, wait for its echo, ``--frames`` times: round trip p50/p99/max;
2. a paced stream: ``--burst`` frames at every 1 ms absolute deadline for ``--seconds``; a frame
   is late when its echo arrives more than 1 ms after its deadline (it missed its cycle) and
   lost when its echo never arrives. The sender's own lateness at the deadline is printed
   separately, so that scheduling delays are not mistaken for transport delays; a cycle whose
   deadline passed a whole period ago is skipped, as a real-time loop would, not sent late.

``--spin`` makes both processes poll with ``recv(0)`` for up to 200 us before sleeping in
``select``: in the ping-pong this takes the wake-up of an idle CPU out of the figures and leaves
the cost of the transport itself.

Usage::

    python benchmarks/unixcan_roundtrip.py [--frames 10000] [--seconds 10] [--burst 1] [--spin]
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import multiprocessing
import multiprocessing.queues
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import can

from transports.unixcan import UnixCanBus, UnixCanStats, default_directory
from transports.unixcan_wire import GENERATION_FILE

READY_ID: Final = 0x700
STOP_ID: Final = 0x000
PING_ID: Final = 0x201
ECHO_ID: Final = 0x181
PERIOD_NS: Final = 1_000_000
LATE_NS: Final = 1_000_000
SPIN_NS: Final = 150_000
POLL_NS: Final = 200_000
START_TIMEOUT_S: Final = 60.0
ECHO_TIMEOUT_S: Final = 1.0
WARMUP_FRAMES: Final = 500


@dataclass(frozen=True)
class StreamResult:
    """Outcome of the paced stream, latencies measured from each frame's deadline."""

    frames: int
    skipped_cycles: int
    lost: int
    late: int
    latency_ns: list[int]
    round_trip_ns: list[int]
    send_lateness_ns: list[int]


def _receive(bus: UnixCanBus, timeout_s: float, spin: bool) -> can.Message | None:
    if spin:
        poll_end_ns = time.perf_counter_ns() + POLL_NS
        while time.perf_counter_ns() < poll_end_ns:
            if (msg := bus.recv(0)) is not None:
                return msg
    return bus.recv(timeout_s)


def _echo(directory: str | None, channel: str, spin: bool, results: Any) -> None:
    gc.disable()
    with UnixCanBus(channel, directory=directory) as bus:
        bus.send(can.Message(arbitration_id=READY_ID, is_extended_id=False))
        while (msg := _receive(bus, START_TIMEOUT_S, spin)) and msg.arbitration_id != STOP_ID:
            msg.arbitration_id = ECHO_ID
            bus.send(msg)
        results.put(bus.stats)


def _frame(counter: int) -> can.Message:
    return can.Message(
        arbitration_id=PING_ID, is_extended_id=False, data=counter.to_bytes(4, "little") + bytes(4)
    )


def _counter(msg: can.Message) -> int:
    return int.from_bytes(msg.data[:4], "little")


def _percentile(sorted_values: Sequence[int], fraction: float) -> int:
    return sorted_values[min(len(sorted_values) - 1, int(fraction * len(sorted_values)))]


def _us(value_ns: float) -> str:
    return f"{value_ns / 1000:8.1f} us"


def ping_pong(bus: UnixCanBus, frames: int, spin: bool) -> list[int]:
    """Round-trip times of ``frames`` one-at-a-time echoes, in nanoseconds."""
    round_trips_ns: list[int] = []
    for counter in range(WARMUP_FRAMES + frames):
        start_ns = time.perf_counter_ns()
        bus.send(_frame(counter))
        echo = _receive(bus, ECHO_TIMEOUT_S, spin)
        while echo is not None and _counter(echo) != counter:  # skip echoes of earlier frames
            echo = _receive(bus, ECHO_TIMEOUT_S, spin)
        if echo is None:
            raise RuntimeError(f"no echo for frame {counter} within {ECHO_TIMEOUT_S} s")
        if counter >= WARMUP_FRAMES:
            round_trips_ns.append(time.perf_counter_ns() - start_ns)
    return round_trips_ns


def _collect_until(bus: UnixCanBus, deadline_ns: int, arrival_ns: list[int]) -> None:
    while (remaining_ns := deadline_ns - time.perf_counter_ns()) > 0:
        echo = bus.recv(remaining_ns / 1e9)
        if echo is not None and echo.arbitration_id == ECHO_ID:
            counter = _counter(echo)
            if counter < len(arrival_ns):
                arrival_ns[counter] = time.perf_counter_ns()


def paced_stream(bus: UnixCanBus, seconds: float, burst: int) -> StreamResult:
    """Send ``burst`` frames at each 1 ms deadline and time their echoes."""
    cycles = round(seconds * 1e9 / PERIOD_NS)
    arrival_ns = [0] * (cycles * burst)
    sent_ns = [0] * cycles
    send_lateness_ns: list[int] = []
    first_deadline_ns = time.perf_counter_ns() + 10 * PERIOD_NS
    for cycle in range(cycles):
        deadline_ns = first_deadline_ns + cycle * PERIOD_NS
        _collect_until(bus, deadline_ns - SPIN_NS, arrival_ns)
        while (now_ns := time.perf_counter_ns()) < deadline_ns:
            pass
        if now_ns - deadline_ns > PERIOD_NS:
            continue
        sent_ns[cycle] = now_ns
        send_lateness_ns.append(now_ns - deadline_ns)
        for index in range(burst):
            bus.send(_frame(cycle * burst + index))
    _collect_until(bus, time.perf_counter_ns() + 200 * PERIOD_NS, arrival_ns)
    latency_ns = [
        arrived_ns - (first_deadline_ns + (counter // burst) * PERIOD_NS)
        for counter, arrived_ns in enumerate(arrival_ns)
        if arrived_ns
    ]
    skipped_cycles = sent_ns.count(0)
    return StreamResult(
        frames=(cycles - skipped_cycles) * burst,
        skipped_cycles=skipped_cycles,
        lost=sum(
            1
            for counter, arrived_ns in enumerate(arrival_ns)
            if not arrived_ns and sent_ns[counter // burst]
        ),
        late=sum(1 for value_ns in latency_ns if value_ns > LATE_NS),
        latency_ns=latency_ns,
        round_trip_ns=[
            arrived_ns - sent_ns[counter // burst]
            for counter, arrived_ns in enumerate(arrival_ns)
            if arrived_ns
        ],
        send_lateness_ns=send_lateness_ns,
    )


def _print_distribution(name: str, values_ns: list[int]) -> None:
    ordered = sorted(values_ns)
    if not ordered:
        print(f"{name:<28} no samples")
        return
    print(
        f"{name:<28} p50 {_us(_percentile(ordered, 0.5))}  p99 {_us(_percentile(ordered, 0.99))}"
        f"  p99.9 {_us(_percentile(ordered, 0.999))}  max {_us(ordered[-1])}"
    )


def _print_stats(name: str, stats: UnixCanStats) -> None:
    print(
        f"{name:<28} sent {stats.frames_sent}, received {stats.frames_received}, "
        f"send_dropped {stats.send_dropped}, receive_gaps {stats.receive_gaps}"
    )


def _remove_channel_directory(directory: str | None, channel: str) -> None:
    channel_dir = (Path(directory) if directory else default_directory()) / channel
    with contextlib.suppress(OSError):
        if os.listdir(channel_dir) == [GENERATION_FILE]:
            os.unlink(channel_dir / GENERATION_FILE)
            channel_dir.rmdir()


def main(argv: Sequence[str] | None = None) -> int:
    """Run both measurements and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--frames", type=int, default=10_000, help="ping-pong round trips")
    parser.add_argument("--seconds", type=float, default=10.0, help="duration of the stream")
    parser.add_argument("--burst", type=int, default=1, help="frames per 1 ms cycle")
    parser.add_argument("--spin", action="store_true", help="poll instead of sleeping")
    parser.add_argument("--channel", default=f"bench-rt-{os.getpid()}")
    parser.add_argument("--directory", default=None, help="default: UNIXCAN_DIR or its fallbacks")
    args = parser.parse_args(argv)
    context = multiprocessing.get_context("spawn")
    results: multiprocessing.queues.Queue[UnixCanStats] = context.Queue()
    with UnixCanBus(args.channel, directory=args.directory) as bus:
        child = context.Process(
            target=_echo, args=(args.directory, args.channel, args.spin, results)
        )
        child.start()
        try:
            ready = bus.recv(START_TIMEOUT_S)
            if ready is None or ready.arbitration_id != READY_ID:
                raise RuntimeError("the echo process did not start")
            gc.collect()
            gc.disable()
            try:
                round_trips_ns = ping_pong(bus, args.frames, args.spin)
                stream = paced_stream(bus, args.seconds, args.burst)
            finally:
                gc.enable()
            bus.send(can.Message(arbitration_id=STOP_ID, is_extended_id=False))
            child_stats = results.get(timeout=START_TIMEOUT_S)
        finally:
            child.join(START_TIMEOUT_S)
            if child.is_alive():
                child.kill()
        own_stats = bus.stats
    _remove_channel_directory(args.directory, args.channel)
    mode = "polling" if args.spin else "sleeping in select"
    print(f"unixcan round trip, 2 processes {mode}, {os.cpu_count()} CPUs")
    _print_distribution(f"ping-pong ({args.frames} frames)", round_trips_ns)
    print(
        f"1 kHz stream: {args.seconds:g} s, {args.burst} frame(s)/cycle, {stream.frames} frames "
        f"sent, {stream.skipped_cycles} cycles skipped by a late sender"
    )
    print(
        f"{'':<28} lost {stream.lost} ({100 * stream.lost / stream.frames:.3f} %), "
        f"late >1 ms {stream.late} ({100 * stream.late / stream.frames:.3f} %)"
    )
    _print_distribution("echo after deadline", stream.latency_ns)
    _print_distribution("echo after actual send", stream.round_trip_ns)
    _print_distribution("sender lateness at deadline", stream.send_lateness_ns)
    _print_stats("stats, measuring process", own_stats)
    _print_stats("stats, echo process", child_stats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
