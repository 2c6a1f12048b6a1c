"""The time seam: one small clock interface, two timebases.

Firmware and emulator logic read time only through a :class:`Clock`. Lockstep runs use
:class:`VirtualClock`, advanced explicitly one period at a time; real-time runs use
:class:`WallClock` over the monotonic clock; :func:`enter_realtime` asks the operating system
for SCHED_FIFO and CPU affinity and says what it granted; :class:`Histogram` counts the
durations real-time loops measure.
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from transports.virtual_clock import NS_PER_S as NS_PER_S
from transports.virtual_clock import VirtualClock as VirtualClock

LISTENER_PRIORITY = 10
"""SCHED_FIFO priority of a thread that only reads the bus (a recorder, a dashboard): above
ordinary load, below the machine's processes (firmware 80, drives 70)."""
HISTOGRAM_BINS = 20_001  # 1 µs bins over 0..20 ms; the last bin holds everything above


@runtime_checkable
class Clock(Protocol):
    """A monotonic time source in integer nanoseconds."""

    def now_ns(self) -> int:
        """Return the current time in nanoseconds."""
        ...


class WallClock:
    """Monotonic wall-clock time for real-time runs."""

    def now_ns(self) -> int:
        """Return the monotonic clock in nanoseconds."""
        return time.monotonic_ns()

    def now_s(self) -> float:
        """Return the monotonic clock in seconds."""
        return time.monotonic_ns() / NS_PER_S

    def epoch_s(self) -> float:
        """Seconds since the epoch: the timebase of received CAN frames' timestamps."""
        return time.time()

    def sleep_until_ns(self, deadline_ns: int, spin_ns: int = 200_000) -> int:
        """Sleep until ``spin_ns`` before the deadline, then spin; return the wake-up time.

        Sleeping alone overshoots by the scheduler's latency; the final spin trades a little
        CPU for a wake-up within microseconds of the absolute deadline.
        """
        remaining_ns = deadline_ns - time.monotonic_ns()
        if remaining_ns > spin_ns:
            time.sleep((remaining_ns - spin_ns) / NS_PER_S)
        now_ns = time.monotonic_ns()
        while now_ns < deadline_ns:
            now_ns = time.monotonic_ns()
        return now_ns


@dataclass(frozen=True)
class RealtimeGrant:
    """What the operating system granted a thread that asked for real-time scheduling.

    Attributes:
        priority: The SCHED_FIFO priority in force, None when the thread stayed SCHED_OTHER.
        cpus: The CPUs the thread is pinned to, None when its affinity was left alone.
        memory_locked: The process's memory is locked in RAM.
        notes: One line per request that was refused or not available, empty when all held.
    """

    priority: int | None
    cpus: tuple[int, ...] | None
    memory_locked: bool
    notes: tuple[str, ...]

    def describe(self) -> str:
        """``SCHED_FIFO 80, CPUs 1`` or ``SCHED_OTHER`` with the reasons."""
        parts = [f"SCHED_FIFO {self.priority}" if self.priority is not None else "SCHED_OTHER"]
        if self.cpus is not None:
            parts.append("CPUs " + ",".join(str(cpu) for cpu in self.cpus))
        if self.memory_locked:
            parts.append("memory locked")
        text = ", ".join(parts)
        return f"{text} ({'; '.join(self.notes)})" if self.notes else text

    def as_dict(self) -> dict[str, object]:
        """The grant as JSON-ready values."""
        return {"sched_fifo_priority": self.priority,
                "cpus": list(self.cpus) if self.cpus is not None else None,
                "memory_locked": self.memory_locked,
                "notes": list(self.notes)}


def lock_memory() -> str | None:
    """Lock the process's pages in RAM, present and future (``mlockall``); None when done.

    Without it the kernel may page out code and data of a real-time process (file-backed pages
    are dropped even without swap) and the next touch stalls it for milliseconds.

    Returns:
        None when the memory is locked, else why not.
    """
    if not sys.platform.startswith("linux"):
        return "memory locking not available on this system"
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            return f"memory locking not permitted ({os.strerror(ctypes.get_errno())})"
    except (OSError, AttributeError) as exc:
        return f"memory locking not available ({exc})"
    return None


def enter_realtime(priority: int | None, cpus: Sequence[int] | None = None,
                   lock: bool = False) -> RealtimeGrant:
    """Ask for SCHED_FIFO at ``priority``, pin the calling thread to ``cpus``, lock memory.

    Each request may be refused (no privilege, no such CPU, not Linux); the thread then keeps
    running as it was and the refusal is described in :attr:`RealtimeGrant.notes`.
    """
    notes: list[str] = []
    locked = False
    if lock:
        refusal = lock_memory()
        locked = refusal is None
        if refusal is not None:
            notes.append(refusal)
    granted: int | None = None
    if priority is not None:
        if not hasattr(os, "sched_setscheduler"):
            notes.append("SCHED_FIFO not available on this system; running SCHED_OTHER")
        else:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                granted = priority
            except (OSError, ValueError) as exc:
                notes.append(f"SCHED_FIFO priority {priority} not permitted ({exc}); "
                             "running SCHED_OTHER")
    pinned: tuple[int, ...] | None = None
    if cpus is not None:
        if not hasattr(os, "sched_setaffinity"):
            notes.append("CPU affinity not available on this system")
        else:
            try:
                os.sched_setaffinity(0, set(cpus))
                pinned = tuple(sorted(os.sched_getaffinity(0)))
            except (OSError, ValueError) as exc:
                notes.append(f"CPU affinity {sorted(cpus)} not permitted ({exc})")
    return RealtimeGrant(granted, pinned, locked, tuple(notes))


CPU_DMA_LATENCY_PATH = "/dev/cpu_dma_latency"
MCL_CURRENT, MCL_FUTURE = 1, 2


class CpuLatencyRequest:
    """A PM QoS request that keeps every CPU out of idle states slower than ``max_us`` to leave.

    Waking an idle CPU from a deep idle state (or, in a virtual machine, from a halted vCPU)
    costs tens of microseconds per wake-up; the request holds while this object is open
    (Linux ``/dev/cpu_dma_latency``, root only). :attr:`note` says why it did not hold.
    """

    def __init__(self, max_us: int) -> None:
        self.max_us = max_us
        self.granted = False
        self.note = ""
        self._fd: int | None = None
        try:
            self._fd = os.open(CPU_DMA_LATENCY_PATH, os.O_WRONLY)
            os.write(self._fd, max_us.to_bytes(4, sys.byteorder, signed=True))
            self.granted = True
        except OSError as exc:
            self.close()
            self.note = f"CPU wake-up latency limit {max_us} µs not permitted ({exc.strerror})"

    def close(self) -> None:
        """Withdraw the request."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        self.granted = False


class Histogram:
    """A histogram of non-negative integer microseconds in 1 µs bins, with an overflow bin."""

    __slots__ = ("count", "counts", "max_us", "total_us")

    def __init__(self, bins: int = HISTOGRAM_BINS) -> None:
        self.counts = [0] * bins
        self.count = 0
        self.max_us = 0
        self.total_us = 0

    def add(self, value_us: int) -> None:
        """Count one sample (negative values count as 0)."""
        value_us = max(value_us, 0)
        counts = self.counts
        counts[min(value_us, len(counts) - 1)] += 1
        self.count += 1
        self.total_us += value_us
        self.max_us = max(self.max_us, value_us)

    def percentile(self, fraction: float) -> int:
        """The smallest bin that holds ``fraction`` of the samples (0 when empty).

        In the overflow bin the answer is the largest sample.
        """
        if self.count == 0:
            return 0
        needed = max(1, math.ceil(fraction * self.count))
        seen = 0
        last_bin = len(self.counts) - 1
        for value_us, number in enumerate(self.counts):
            seen += number
            if seen >= needed:
                return self.max_us if value_us == last_bin else min(value_us, self.max_us)
        return self.max_us

    def figures(self, name: str) -> dict[str, int | float]:
        """``<name>_p50_us``, ``_p99_us``, ``_p999_us``, ``_max_us`` and ``_mean_us``."""
        mean_us = self.total_us / self.count if self.count else 0.0
        return {
            f"{name}_p50_us": self.percentile(0.50),
            f"{name}_p99_us": self.percentile(0.99),
            f"{name}_p999_us": self.percentile(0.999),
            f"{name}_max_us": self.max_us,
            f"{name}_mean_us": round(mean_us, 2),
        }

    @staticmethod
    def describe(figures: Mapping[str, int | float], name: str) -> str:
        """``p50 … µs p99 … µs p99.9 … µs max … µs``, aligned, from the ``<name>_*`` figures
        of :meth:`figures` (or of a summary that kept them)."""
        return " ".join(f"{label} {figures[f'{name}_{key}_us']:>6} µs" for label, key in
                        (("p50", "p50"), ("p99", "p99"), ("p99.9", "p999"), ("max", "max")))

    def nonzero_bins(self) -> list[list[int]]:
        """``[[bin_us, count], ...]`` of the occupied bins, for a compact JSON histogram."""
        return [[value_us, number] for value_us, number in enumerate(self.counts) if number]
