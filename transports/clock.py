"""The time seam: one small clock interface, two timebases.

Firmware and emulator logic read time only through a :class:`Clock`. Lockstep runs use
:class:`VirtualClock`, advanced explicitly one period at a time; real-time runs use
:class:`WallClock` over the monotonic clock.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

NS_PER_S = 1_000_000_000


@runtime_checkable
class Clock(Protocol):
    """A monotonic time source in integer nanoseconds."""

    def now_ns(self) -> int:
        """Return the current time in nanoseconds."""
        ...


class VirtualClock:
    """Virtual time that moves only when told to; deterministic by construction."""

    def __init__(self, start_ns: int = 0) -> None:
        if start_ns < 0:
            raise ValueError(f"start_ns must be >= 0, got {start_ns}")
        self._now_ns = start_ns

    def now_ns(self) -> int:
        """Return the current virtual time in nanoseconds."""
        return self._now_ns

    def now_s(self) -> float:
        """Return the current virtual time in seconds."""
        return self._now_ns / NS_PER_S

    def advance_ns(self, delta_ns: int) -> int:
        """Move time forward by ``delta_ns`` and return the new time."""
        if delta_ns < 0:
            raise ValueError(f"virtual time cannot go backwards (delta_ns={delta_ns})")
        self._now_ns += delta_ns
        return self._now_ns

    def advance_to_ns(self, deadline_ns: int) -> int:
        """Move time forward to ``deadline_ns`` (never backwards) and return it."""
        if deadline_ns < self._now_ns:
            raise ValueError(
                f"virtual time cannot go backwards (now {self._now_ns} ns, asked {deadline_ns} ns)"
            )
        self._now_ns = deadline_ns
        return self._now_ns


class WallClock:
    """Monotonic wall-clock time for real-time runs."""

    def now_ns(self) -> int:
        """Return the monotonic clock in nanoseconds."""
        return time.monotonic_ns()

    def now_s(self) -> float:
        """Return the monotonic clock in seconds."""
        return time.monotonic_ns() / NS_PER_S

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
