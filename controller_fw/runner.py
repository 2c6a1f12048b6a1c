"""The one cycle runner: wait for the deadline, then read → update → write, one timestamp.

The shape is ros2_control's controller-manager loop. Period ``k`` has its deadline at
``start + k·T`` (never "after the feedback arrived"); each cycle of :meth:`CycleRunner.step`:

1. waits for the deadline (the wait policy's :meth:`~WaitPolicy.until`); a SYNC that would go
   out more than the policy's ``max_late_ns`` after it waits for the next slot instead, so
   SYNCs stay on their grid and never come in a burst (the skipped slots are counted);
2. :meth:`Firmware.sync` takes the cycle's one timestamp and writes SYNC, at which the drives
   sample;
3. waits for the drives' answers (:meth:`~WaitPolicy.feedback`) until the compute offset after
   SYNC, never closer than the policy's ``reserve_ns`` to the next deadline;
4. :meth:`Firmware.cycle` reads the answers, updates every axis and writes the commands;
5. :meth:`Firmware.publish` then writes the telemetry due (``cycle_end_ns`` is the time between).

The period and the compute offset are the machine description's (``bus.sync_period_us``,
``bus.compute_offset_us``). Two wait policies:

- :class:`VirtualWait`: virtual time (lockstep). Waiting is advancing the
  :class:`~transports.clock.VirtualClock`; what lives in the same virtual time (the emulated
  drives, their plants) runs in its :meth:`~VirtualWait.feedback` while the firmware waits
  (``rig.lockstep`` overrides it);
- ``controller_fw.realtime.WallWait``: the wall clock. It sleeps inside the bus's receive
  until shortly before the deadline, then spins, and collects the drives' cyclic TPDOs
  until all are in or the cut-off.

The runner lives with the firmware, not in a package above it, because the firmware's own
real-time process runs it and imports neither the emulator nor the tools; the rig composes it
with the emulated drives in lockstep.
"""

from __future__ import annotations

from typing import Protocol

from controller_fw.firmware import Firmware
from transports.clock import VirtualClock


class WaitPolicy(Protocol):
    """How a runner waits: for a period's deadline, and after SYNC for the drives' answers."""

    max_late_ns: int
    """A SYNC that would go out later than this after its deadline waits for the next slot."""
    reserve_ns: int
    """The wait for the answers ends at the latest this long before the next deadline."""

    def until(self, deadline_ns: int) -> int:
        """Wait for ``deadline_ns``; return the time now, ns."""
        ...

    def feedback(self, deadline_ns: int, sync_ns: int, skipped: int, cutoff_ns: int) -> None:
        """SYNC of ``deadline_ns`` went out at ``sync_ns``, ``skipped`` slots skipped before
        it: wait for the drives' answers, until ``cutoff_ns``."""
        ...


class VirtualWait:
    """Virtual time: waiting is advancing the clock.

    The clock never runs late, so no slot is ever skipped and no reserve is needed. What lives
    in the same virtual time answers SYNC in :meth:`feedback`, which a subclass overrides (the
    emulated drives and their plants of ``rig.lockstep``); here nothing else lives.
    """

    max_late_ns = 0
    reserve_ns = 0

    def __init__(self, clock: VirtualClock) -> None:
        self.clock = clock

    def until(self, deadline_ns: int) -> int:
        """Advance the clock to the deadline."""
        return self.clock.advance_to_ns(deadline_ns)

    def feedback(self, deadline_ns: int, sync_ns: int, skipped: int, cutoff_ns: int) -> None:
        """Advance the clock to the cut-off."""
        self.clock.advance_to_ns(cutoff_ns)


class CycleRunner:
    """Runs :class:`Firmware` one period at a time under a wait policy.

    Attributes:
        deadline_ns, sync_ns, skipped: the last cycle's deadline, its one timestamp and the
            slots skipped before it.
        cycle_end_ns: when the last cycle's :meth:`Firmware.cycle` returned (its commands
            written), before its telemetry.
    """

    def __init__(self, firmware: Firmware, wait: WaitPolicy, start_ns: int,
                 compute_offset_ns: int | None = None) -> None:
        """``start_ns`` is the first deadline; ``compute_offset_ns`` None takes the machine
        description's (``bus.compute_offset_ns``)."""
        self.firmware = firmware
        self.wait = wait
        self.period_ns = firmware.period_ns
        self.compute_offset_ns = (firmware.machine.bus.compute_offset_ns
                                  if compute_offset_ns is None else compute_offset_ns)
        self.start_ns = start_ns
        firmware.next_deadline_ns = start_ns
        self.deadline_ns = self.sync_ns = self.cycle_end_ns = start_ns
        self._clock_ns = firmware.clock.now_ns
        self.skipped = 0
        self._next_ns = start_ns
        self._max_late_ns = wait.max_late_ns
        self._latest_after_ns = self.period_ns - wait.reserve_ns
        """The wait for the answers ends at the latest this long after the deadline."""

    @property
    def slot(self) -> int:
        """The next cycle's slot: its deadline is ``start_ns + slot·period_ns``."""
        return (self._next_ns - self.start_ns) // self.period_ns

    def step(self) -> int:
        """Run one cycle: wait, SYNC, wait for the answers, read → update → write; return the
        cycle's timestamp, ns."""
        wait = self.wait
        deadline = self._next_ns
        now = wait.until(deadline)
        skipped = 0
        if now - deadline > self._max_late_ns:
            deadline, now, skipped = self._next_slot(deadline, now)
        fw = self.firmware
        fw.sync()
        cutoff = now + self.compute_offset_ns
        latest = deadline + self._latest_after_ns
        wait.feedback(deadline, now, skipped, cutoff if cutoff < latest else latest)
        fw.cycle()
        self.cycle_end_ns = self._clock_ns()
        fw.publish()
        self._next_ns = deadline + self.period_ns
        self.deadline_ns = deadline
        self.sync_ns = now
        self.skipped = skipped
        return now

    def _next_slot(self, deadline_ns: int, now_ns: int) -> tuple[int, int, int]:
        """Too late for its slot: the SYNC waits for the next slot on the grid (again while
        late); the deadline, the time and the slots skipped."""
        period, skipped = self.period_ns, 0
        while now_ns - deadline_ns > self._max_late_ns:
            missed = (now_ns - deadline_ns) // period + 1
            skipped += missed
            deadline_ns += missed * period
            now_ns = self.wait.until(deadline_ns)
        return deadline_ns, now_ns, skipped
