"""How late this host wakes a real-time thread that does nothing else: the floor under the
figures of ``realtime_loop.py``.

One process per CPU runs a thread at SCHED_FIFO (``--priority``, the firmware's 80 by default),
pinned to its CPU, with locked memory, the garbage collector off and the CPU wake-up latency
limit the firmware asks for, that sleeps to absolute deadlines every ``--period-us`` for
``--seconds`` and records how late each wake-up came, as ``cyclictest`` does. A loop with work
to do cannot wake earlier than this one, so on this host:

- the share of deadlines missed here (the thread not awake within a whole period of one,
  the slots it slept through counted) is the least miss rate ``realtime_loop.py`` can show;
- the wake-up lateness adds to its SYNC, TPDO and cycle figures wherever those sleep.

Nothing but the host can hold up a thread at this priority on an otherwise idle guest for
milliseconds: a virtual machine whose host takes its vCPUs away shows it here.

Usage::

    python benchmarks/host_wakeup.py [--seconds 60] [--period-us 1000] [--priority 80]
"""

from __future__ import annotations

import argparse
import gc
import multiprocessing
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from transports.clock import CpuLatencyRequest, Histogram, WallClock, enter_realtime

GOAL_MISS_RATE: Final = 1e-4
"""DESIGN §8's missed-deadline goal for the 1 kHz loop (0.01 %)."""
LATE_US: Final = 100
"""Wake-ups later than this are counted apart (the TPDO goal leaves 250 µs for everything)."""


@dataclass(frozen=True)
class CpuResult:
    """One CPU's wake-ups: their lateness and the deadlines missed."""

    cpu: int
    scheduling: str
    lateness: dict[str, int | float]
    deadlines: int
    missed: int
    late_wakeups: int

    @property
    def miss_rate(self) -> float:
        """Missed deadlines over all deadlines."""
        return self.missed / self.deadlines if self.deadlines else 0.0


def measure(cpu: int, seconds: float, period_ns: int, priority: int) -> CpuResult:
    """Sleep to every deadline of ``seconds`` on ``cpu`` at SCHED_FIFO ``priority``."""
    grant = enter_realtime(priority, [cpu], lock=True)
    latency = CpuLatencyRequest(0)
    gc.disable()
    clock, lateness = WallClock(), Histogram()
    deadline = clock.now_ns() + period_ns
    end = deadline + round(seconds * 1e9)
    deadlines = missed = late = 0
    try:
        while deadline < end:
            late_ns = clock.sleep_until_ns(deadline, 0) - deadline
            lateness.add(late_ns // 1000)
            late += late_ns > LATE_US * 1000
            slept_through = late_ns // period_ns  # the slots that passed while it slept
            missed += slept_through
            deadlines += 1 + slept_through
            deadline += (1 + slept_through) * period_ns
    finally:
        latency.close()
    scheduling = grant.describe() + (f"; {latency.note}" if latency.note else "")
    return CpuResult(cpu, scheduling, lateness.figures("lateness"), deadlines, missed, late)


def _measure_into(queue: multiprocessing.Queue[CpuResult], cpu: int, seconds: float,
                  period_ns: int, priority: int) -> None:
    queue.put(measure(cpu, seconds, period_ns, priority))


def run(cpus: Sequence[int], seconds: float, period_ns: int, priority: int) -> list[CpuResult]:
    """Measure every CPU of ``cpus`` at once, one process each."""
    queue: multiprocessing.Queue[CpuResult] = multiprocessing.Queue()
    workers = [multiprocessing.Process(target=_measure_into,
                                       args=(queue, cpu, seconds, period_ns, priority))
               for cpu in cpus]
    for worker in workers:
        worker.start()
    results = [queue.get(timeout=seconds + 60) for _ in workers]
    for worker in workers:
        worker.join()
    return sorted(results, key=lambda result: result.cpu)


def report(results: Sequence[CpuResult], seconds: float, period_us: int) -> list[str]:
    """The lines the benchmark prints."""
    lines = [f"wake-ups of an idle SCHED_FIFO thread every {period_us} µs, {seconds:g} s, "
             f"{len(results)} CPUs"]
    for result in results:
        lines += [
            f"cpu {result.cpu}  {result.scheduling}",
            f"  lateness  {Histogram.describe(result.lateness, 'lateness')}",
            f"  later than {LATE_US} µs: {result.late_wakeups}; deadlines {result.deadlines}, "
            f"missed {result.missed} ({100 * result.miss_rate:.3f} %)",
        ]
    worst = max(result.miss_rate for result in results)
    verdict = "under" if worst <= GOAL_MISS_RATE else "over"
    lines.append(f"least miss rate a loop can show here: {100 * worst:.3f} % on the worst CPU, "
                 f"{verdict} the goal of {100 * GOAL_MISS_RATE:g} %")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--period-us", type=int, default=1000)
    parser.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.period_us <= 0:
        parser.error("--seconds and --period-us must be > 0")
    if not 1 <= args.priority <= 99:
        parser.error(f"--priority must be 1..99, got {args.priority}")
    cpus = sorted(os.sched_getaffinity(0))
    results = run(cpus, args.seconds, args.period_us * 1000, args.priority)
    print("\n".join(report(results, args.seconds, args.period_us)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
