"""The one cycle runner: its order, its period and offset from the description, its overruns."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import pytest

from controller_fw.firmware import Firmware
from controller_fw.runner import CycleRunner, VirtualWait
from dbc import MachineDescription, load_machine
from transports.clock import VirtualClock
from transports.lockstep import LockstepBus, free_channel


@pytest.fixture
def bus() -> Iterator[LockstepBus]:
    bus = LockstepBus(channel=free_channel("runner"))
    yield bus
    bus.shutdown()


def _machine(sync_period_us: int = 1000, compute_offset_us: int = 600) -> MachineDescription:
    machine = load_machine()
    bus = dataclasses.replace(machine.bus, sync_period_us=sync_period_us,
                              compute_offset_us=compute_offset_us)
    return dataclasses.replace(machine, bus=bus)


class _World(VirtualWait):
    """The virtual policy with a world that notes what runs when, by the virtual clock."""

    def __init__(self, clock: VirtualClock, seen: list[tuple[str, int]]) -> None:
        super().__init__(clock)
        self.seen = seen

    def feedback(self, deadline_ns: int, sync_ns: int, skipped: int, cutoff_ns: int) -> None:
        self.seen.append(("after_sync", self.clock.now_ns()))
        super().feedback(deadline_ns, sync_ns, skipped, cutoff_ns)
        self.seen.append(("before_compute", self.clock.now_ns()))


def _recorded(fw: Firmware, clock: VirtualClock, seen: list[tuple[str, int]]) -> None:
    sync, cycle = fw.sync, fw.cycle

    def timed_sync() -> None:
        seen.append(("sync", clock.now_ns()))
        sync()

    def timed_cycle() -> None:
        seen.append(("cycle", clock.now_ns()))
        cycle()

    fw.sync = timed_sync  # type: ignore[method-assign]
    fw.cycle = timed_cycle  # type: ignore[method-assign]


@pytest.mark.pure_build
@pytest.mark.parametrize(("period_us", "offset_us", "expected_us"),
                         [(1000, 600, 600), (2000, 600, 600), (1000, 300, 300), (500, 600, 300)])
def test_the_virtual_policy_runs_sync_world_and_cycle_at_the_description_s_times(
        bus: LockstepBus, period_us: int, offset_us: int, expected_us: int) -> None:
    """SYNC at k·T, the world after it, the firmware at the compute offset (at most 60 % of
    the period), all from the machine description."""
    clock = bus.clock
    fw = Firmware(bus, clock, _machine(period_us, offset_us))
    seen: list[tuple[str, int]] = []
    _recorded(fw, clock, seen)
    runner = CycleRunner(fw, _World(clock, seen), clock.now_ns())
    assert runner.compute_offset_ns == expected_us * 1000
    stamps = [runner.step() for _ in range(3)]
    period, offset = period_us * 1000, expected_us * 1000
    assert stamps == [0, period, 2 * period]
    assert seen[:8] == [("sync", 0), ("after_sync", 0), ("before_compute", offset),
                        ("cycle", offset), ("sync", period), ("after_sync", period),
                        ("before_compute", period + offset), ("cycle", period + offset)]
    assert fw.status.cycle == 3 and fw.status.sync_overruns == 0


class _LateOnce:
    """A wall-like policy whose wait overshoots one deadline by ``late_ns``."""

    max_late_ns = 500_000
    reserve_ns = 250_000

    def __init__(self, clock: VirtualClock, late_at_ns: int, late_ns: int) -> None:
        self.clock, self.late_at_ns, self.late_ns = clock, late_at_ns, late_ns
        self.cutoffs: list[int] = []
        self.synced_at: list[tuple[int, int, int]] = []

    def until(self, deadline_ns: int) -> int:
        extra = self.late_ns if deadline_ns == self.late_at_ns else 0
        return self.clock.advance_to_ns(max(deadline_ns + extra, self.clock.now_ns()))

    def feedback(self, deadline_ns: int, sync_ns: int, skipped: int, cutoff_ns: int) -> None:
        self.synced_at.append((deadline_ns, sync_ns, skipped))
        self.cutoffs.append(cutoff_ns)
        self.clock.advance_to_ns(max(cutoff_ns, self.clock.now_ns()))


def test_a_sync_too_late_for_its_slot_waits_for_the_next_on_the_grid(bus: LockstepBus) -> None:
    clock = bus.clock
    fw = Firmware(bus, clock, _machine())
    wait = _LateOnce(clock, late_at_ns=2_000_000, late_ns=1_200_000)
    runner = CycleRunner(fw, wait, 0)
    stamps = [runner.step() for _ in range(4)]
    assert stamps == [0, 1_000_000, 4_000_000, 5_000_000]  # slots 2 and 3 skipped
    assert wait.synced_at[2] == (4_000_000, 4_000_000, 2) and runner.skipped == 0
    # the wait for answers never ends closer than the reserve to the next deadline
    assert wait.cutoffs[0] == 600_000


def test_a_sync_late_within_the_tolerance_keeps_its_slot(bus: LockstepBus) -> None:
    clock = bus.clock
    fw = Firmware(bus, clock, _machine())
    wait = _LateOnce(clock, late_at_ns=1_000_000, late_ns=300_000)
    runner = CycleRunner(fw, wait, 0)
    assert [runner.step() for _ in range(2)] == [0, 1_300_000]
    assert runner.skipped == 0 and runner.deadline_ns == 1_000_000
    # late SYNC: the cut-off is the reserve before the next deadline, not SYNC + offset
    assert wait.cutoffs[1] == 2_000_000 - 250_000
