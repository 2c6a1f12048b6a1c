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
4. :meth:`Firmware.cycle` reads the answers, updates every axis and writes the commands.

The period and the compute offset are the machine description's (``bus.sync_period_us``,
``bus.compute_offset_us``). Two wait policies:

- :class:`VirtualWait`: virtual time (lockstep). Waiting is advancing the
  :class:`~transports.clock.VirtualClock`; what lives in the same virtual time (the emulated
  drives, their plants) runs in a :class:`VirtualWorld`'s hooks while the firmware waits;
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

    def synced(self, deadline_ns: int, now_ns: int, skipped: int) -> None:
        """The cycle of ``deadline_ns`` starts at ``now_ns``, ``skipped`` slots skipped before
        it; SYNC goes out next."""
        ...

    def feedback(self, sync_ns: int, cutoff_ns: int) -> None:
        """After SYNC at ``sync_ns``: wait for the drives' answers, until ``cutoff_ns``."""
        ...


class VirtualWorld(Protocol):
    """What runs in virtual time beside the firmware (the emulated drives and their plants)."""

    def after_sync(self, sync_ns: int) -> None:
        """SYNC went out at ``sync_ns``: the world takes it and answers."""
        ...

    def before_compute(self, cutoff_ns: int) -> None:
        """The clock is at the compute offset; the firmware reads next."""
        ...


class VirtualWait:
    """Virtual time: waiting is advancing the clock, and the world runs in between.

    The clock never runs late, so no slot is ever skipped and no reserve is needed.
    """

    max_late_ns = 0
    reserve_ns = 0

    def __init__(self, clock: VirtualClock, world: VirtualWorld | None = None) -> None:
        self.clock = clock
        self.world = world

    def until(self, deadline_ns: int) -> int:
        """Advance the clock to the deadline."""
        return self.clock.advance_to_ns(deadline_ns)

    def synced(self, deadline_ns: int, now_ns: int, skipped: int) -> None:
        """Nothing to note: virtual time is never late."""

    def feedback(self, sync_ns: int, cutoff_ns: int) -> None:
        """Let the world answer SYNC, advance the clock to the cut-off, let it act again."""
        world = self.world
        if world is None:
            self.clock.advance_to_ns(cutoff_ns)
            return
        world.after_sync(sync_ns)
        self.clock.advance_to_ns(cutoff_ns)
        world.before_compute(cutoff_ns)


class CycleRunner:
    """Runs :class:`Firmware` one period at a time under a wait policy.

    Attributes:
        slot: the next cycle's slot (its deadline is ``start_ns + slot·period_ns``).
        deadline_ns, sync_ns, skipped: the last cycle's deadline, its one timestamp and the
            slots skipped before it.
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
        self.slot = 0
        self.deadline_ns = self.sync_ns = start_ns
        self.skipped = 0

    def step(self) -> int:
        """Run one cycle: wait, SYNC, wait for the answers, read → update → write; return the
        cycle's timestamp, ns."""
        wait, period, fw = self.wait, self.period_ns, self.firmware
        skipped = 0
        while True:
            deadline = self.start_ns + self.slot * period
            now = wait.until(deadline)
            late_ns = now - deadline
            if late_ns <= wait.max_late_ns:
                break
            missed = late_ns // period + 1
            self.slot += missed
            skipped += missed
        wait.synced(deadline, now, skipped)
        fw.sync()
        wait.feedback(now, min(now + self.compute_offset_ns,
                               deadline + period - wait.reserve_ns))
        fw.cycle()
        self.slot += 1
        self.deadline_ns, self.sync_ns, self.skipped = deadline, now, skipped
        return now
