"""Timing statistics of the real-time loop: SYNC jitter, overruns, late and missing TPDOs.

Definitions (all figures in integer microseconds):

- **SYNC jitter**: the deviation of each SYNC period from nominal, ``|t_k − t_(k−1) − n·T|``
  (``n`` is 1 unless slots were skipped), as the DBC's CTRL_TIMING defines it;
- **lateness**: how long after its absolute deadline a SYNC went out, ``t_k − deadline_k``;
- **compute**: the duration of the firmware's ``cycle()``, from the TPDOs read to the commands
  written; **telemetry**: the time after it to the cycle's end (its telemetry frames, when due);
- an **overrun** (a missed deadline) is a deadline the loop did not meet: a SYNC slot skipped
  because the SYNC could not go out in time, or a cycle whose commands went out after the
  next deadline;
- the **worst cycles** are the ten that ended latest after their deadline;
- a drive's TPDO is **on time** when it arrived before the cycle's cut-off, **late** when it
  arrived after the cut-off but before the next SYNC, **missing** otherwise.

Recording costs a few list operations per cycle; percentiles are computed only when asked.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import asdict, dataclass
from typing import Any

from dbc import FrameCodec
from transports.clock import Histogram

U16_MAX = 0xFFFF
WORST_KEPT = 10


@dataclass
class TpdoCounts:
    """Per-drive TPDO outcome counts."""

    on_time: int = 0
    late: int = 0
    missing: int = 0


class TimingStats:
    """Everything the real-time loop measures about itself."""

    def __init__(self, period_ns: int, window_cycles: int = 100) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        self.period_ns = period_ns
        self.window_cycles = window_cycles
        self.jitter = Histogram()
        self.lateness = Histogram()
        self.compute = Histogram()
        self.telemetry = Histogram()
        self.tpdo_wait = Histogram()
        self.cycles = 0
        self.overruns = 0
        self.skipped_syncs = 0
        self.consecutive_overruns = 0
        self.max_consecutive_overruns = 0
        self.missed_tpdo_cycles = 0
        self.tpdo: dict[int, TpdoCounts] = {}
        self.skips: list[tuple[int, int]] = []
        self._worst: list[tuple[int, int, int, int, int, int]] = []
        self._last_sync_ns: int | None = None
        self._window_us: list[int] = []

    def record_sync(self, deadline_ns: int, sync_ns: int, slots: int = 1) -> None:
        """A SYNC went out at ``sync_ns`` for ``deadline_ns``, ``slots`` periods after the last."""
        self.cycles += 1
        self.lateness.add((sync_ns - deadline_ns) // 1000)
        last = self._last_sync_ns
        if last is not None:
            deviation_us = abs(sync_ns - last - slots * self.period_ns) // 1000
            self.jitter.add(deviation_us)
            self._window_us.append(deviation_us)
        self._last_sync_ns = sync_ns

    def record_cycle(self, deadline_ns: int, sync_ns: int, cycle_start_ns: int,
                     commands_ns: int, cycle_end_ns: int) -> None:
        """The firmware's ``cycle()`` ran from ``cycle_start_ns`` to ``commands_ns``, its
        telemetry from then to ``cycle_end_ns``."""
        wait_us = (cycle_start_ns - sync_ns) // 1000
        compute_us = (commands_ns - cycle_start_ns) // 1000
        telemetry_us = (cycle_end_ns - commands_ns) // 1000
        self.tpdo_wait.add(wait_us)
        self.compute.add(compute_us)
        self.telemetry.add(telemetry_us)
        end_us = (cycle_end_ns - deadline_ns) // 1000
        worst = self._worst
        if len(worst) < WORST_KEPT or end_us > worst[0][0]:
            entry = (end_us, self.cycles, (sync_ns - deadline_ns) // 1000, wait_us, compute_us,
                     telemetry_us)
            if len(worst) < WORST_KEPT:
                heapq.heappush(worst, entry)
            else:
                heapq.heapreplace(worst, entry)

    def record_deadline(self, met: bool, skipped_slots: int = 0) -> int:
        """Whether this cycle met its deadline, after ``skipped_slots`` skipped SYNC slots.

        Returns:
            The length of the run of consecutive missed deadlines this cycle reached.
        """
        self.skipped_syncs += skipped_slots
        if skipped_slots and len(self.skips) < WORST_KEPT * 10:
            self.skips.append((self.cycles, skipped_slots))
        missed = skipped_slots + (0 if met else 1)
        run_length = self.consecutive_overruns + missed if missed else 0
        self.overruns += missed
        self.max_consecutive_overruns = max(self.max_consecutive_overruns, run_length)
        self.consecutive_overruns = 0 if met else run_length
        return run_length

    def record_tpdos(self, on_time: set[int], late: set[int], expected: set[int]) -> None:
        """Outcome of one cycle's TPDOs for the drives in ``expected``."""
        all_on_time = True
        for node_id in expected:
            counts = self.tpdo.setdefault(node_id, TpdoCounts())
            if node_id in on_time:
                counts.on_time += 1
            elif node_id in late:
                counts.late += 1
                all_on_time = False
            else:
                counts.missing += 1
                all_on_time = False
        if not all_on_time:
            self.missed_tpdo_cycles += 1

    def take_window(self) -> tuple[int, int]:
        """(p99, max) of the SYNC jitter since the last call, µs; starts a new window."""
        window = sorted(self._window_us)
        self._window_us = []
        if not window:
            return 0, 0
        return window[max(0, math.ceil(0.99 * len(window)) - 1)], window[-1]

    def timing_frame(self, codec: FrameCodec) -> bytes:
        """The CTRL_TIMING payload of the window that ends now."""
        p99_us, max_us = self.take_window()
        return codec.encode((min(p99_us, U16_MAX), min(max_us, U16_MAX),
                             self.overruns % (U16_MAX + 1),
                             self.missed_tpdo_cycles % (U16_MAX + 1)))

    @property
    def deadlines(self) -> int:
        """Deadlines the loop had: every SYNC sent plus every slot skipped."""
        return self.cycles + self.skipped_syncs

    @property
    def missed_deadline_rate(self) -> float:
        """Overruns per deadline (0 before the first)."""
        return self.overruns / self.deadlines if self.deadlines else 0.0

    def summary(self) -> dict[str, Any]:
        """Every figure as JSON-ready values."""
        figures: dict[str, Any] = {
            "period_us": self.period_ns // 1000,
            "cycles": self.cycles,
            "deadlines": self.deadlines,
            "overruns": self.overruns,
            "skipped_syncs": self.skipped_syncs,
            "missed_deadline_rate": self.missed_deadline_rate,
            "max_consecutive_overruns": self.max_consecutive_overruns,
            "missed_tpdo_cycles": self.missed_tpdo_cycles,
        }
        figures |= self.jitter.figures("sync_jitter")
        figures |= self.lateness.figures("sync_lateness")
        figures |= self.tpdo_wait.figures("tpdo_wait")
        figures |= self.compute.figures("compute")
        figures |= self.telemetry.figures("telemetry")
        figures["tpdo"] = {str(node): asdict(counts) for node, counts in sorted(self.tpdo.items())}
        figures["worst_cycles"] = [
            {"cycle": cycle, "end_after_deadline_us": end_us, "sync_late_us": late_us,
             "tpdo_wait_us": wait_us, "compute_us": compute_us, "telemetry_us": telemetry_us}
            for end_us, cycle, late_us, wait_us, compute_us, telemetry_us
            in sorted(self._worst, reverse=True)
        ]
        figures["skipped_slots"] = [{"cycle": cycle, "slots": slots} for cycle, slots in self.skips]
        figures["sync_jitter_histogram_us"] = self.jitter.nonzero_bins()
        return figures
