"""Virtual time for lockstep runs: a :class:`~transports.clock.Clock` that moves only when
told to.

Its own module, without the real-time parts of :mod:`transports.clock`, so that the optional
compiled build compiles it with the lockstep hot path, which reads it several times a cycle.
"""

from __future__ import annotations

from typing import Final

NS_PER_S: Final = 1_000_000_000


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
