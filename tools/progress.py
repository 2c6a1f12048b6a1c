"""A progress line for long lockstep runs in a terminal: where the machine is and how fast.

The bench loop calls :meth:`BenchProgress.on_cycles` every
:data:`rig.cycle_ends.CHECK_EVERY_CYCLES` control
periods (a mask on the cycle counter it keeps anyway). The call reads the wall clock and
returns at once until :data:`SHOW_AFTER_S` has passed, then redraws the line at most
:data:`UPDATES_PER_S` times per second; it reads the firmware's state and never touches the
bus, so the frames of a run do not depend on it. The line is drawn only on a terminal
(:func:`bench_progress` gives None elsewhere) and is removed when the run ends.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

from rich.console import Console
from rich.live import Live
from rich.text import Text

from controller_fw.firmware import Firmware
from controller_fw.status import Phase

SHOW_AFTER_S = 2.0
"""Wall time before the line appears: a short run prints nothing extra."""
UPDATES_PER_S = 4.0
"""Redraws per wall second at most."""


@dataclass(frozen=True)
class ProgressState:
    """What the progress line shows.

    Attributes:
        phase: the firmware's phase (boot, configure, ..., run).
        step: the machine cycle's step while running, else None.
        cycle: the machine cycle under way, counted from 1.
        cycles_wanted: the machine cycles asked for (0: until stopped).
        simulated_s: simulated time since the start of the run.
        wall_s: wall time since the start of the run.
    """

    phase: str
    step: str | None
    cycle: int
    cycles_wanted: int
    simulated_s: float
    wall_s: float

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.simulated_s / self.wall_s if self.wall_s > 0 else 0.0


def progress_text(state: ProgressState) -> str:
    """The progress line of ``state``, e.g.
    ``cycle 1/2 · cut · 12.3 s simulated · 14.2 × real time``."""
    of = f"/{state.cycles_wanted}" if state.cycles_wanted else ""
    where = state.step if state.step is not None else state.phase
    return (f"cycle {state.cycle}{of} · {where} · {state.simulated_s:.1f} s simulated · "
            f"{state.realtime_factor:.1f} × real time")


class RunningBench(Protocol):
    """What the progress reads of a lockstep bench (``rig.lockstep.LockstepBench``)."""

    @property
    def firmware(self) -> Firmware: ...
    @property
    def cycles(self) -> int: ...
    @property
    def period_ns(self) -> int: ...


def state_of(bench: RunningBench, wall_s: float) -> ProgressState:
    """The progress state of a bench now."""
    firmware = bench.firmware
    sequencer = firmware.sequencer
    phase = firmware.status.phase
    return ProgressState(
        phase=phase.value,
        step=sequencer.step.name if phase is Phase.RUN else None,
        cycle=sequencer.cycles_completed + (0 if phase is Phase.DONE else 1),
        cycles_wanted=sequencer.cycles_wanted or 0,
        simulated_s=bench.cycles * bench.period_ns / 1e9,
        wall_s=wall_s,
    )


class BenchProgress:
    """The progress line of one lockstep run on a console (see the module docstring)."""

    def __init__(self, console: Console, show_after_s: float = SHOW_AFTER_S,
                 updates_per_s: float = UPDATES_PER_S,
                 clock_s: Callable[[], float] = time.perf_counter) -> None:
        self.console = console
        self.show_after_s = show_after_s
        self.update_period_s = 1.0 / updates_per_s
        self.clock_s = clock_s
        self.started_s = clock_s()
        self.next_update_s = self.started_s + show_after_s
        self.live: Live | None = None
        self.updates = 0

    def on_cycles(self, bench: RunningBench) -> None:
        """Called by the loop every ``CHECK_EVERY_CYCLES`` cycles; redraws when due."""
        now_s = self.clock_s()
        if now_s < self.next_update_s:
            return
        self.next_update_s = now_s + self.update_period_s
        line = Text(progress_text(state_of(bench, now_s - self.started_s)), style="dim")
        if self.live is None:  # no refresh thread: the line changes only here
            self.live = Live(line, console=self.console, auto_refresh=False, transient=True,
                             redirect_stdout=False, redirect_stderr=False)
            self.live.start()
        else:
            self.live.update(line)
        self.live.refresh()
        self.updates += 1

    def close(self) -> None:
        """Remove the line."""
        if self.live is not None:
            self.live.stop()
            self.live = None


@contextlib.contextmanager
def bench_progress(console: Console, show_after_s: float | None = None
                   ) -> Iterator[BenchProgress | None]:
    """A progress line on ``console`` if it is a terminal, else None; removed at the end
    (``show_after_s`` default :data:`SHOW_AFTER_S`)."""
    if not console.is_terminal:
        yield None
        return
    progress = BenchProgress(console, SHOW_AFTER_S if show_after_s is None else show_after_s)
    try:
        yield progress
    finally:
        progress.close()
