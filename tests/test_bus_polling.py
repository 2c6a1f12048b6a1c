"""Both real-time loops read the frame they wait for within µs of its arrival.

A thread asleep in a receive sees a frame only after the operating system wakes it (tens of
µs, more on a virtual machine); so around the SYNC it expects, the emulator's service thread
polls the bus without sleeping (``EmulatorConfig.sync_spin_ns``), and after SYNC the
firmware's loop polls for the drives' TPDOs (``RealtimeOptions.tpdo_spin_ns``). Here a fake
wall clock and a bus that models both costs (a sleeping receive returns ``WAKE_NS`` after the
frame's arrival, a poll takes ``POLL_NS``) show when each loop reads its frame, and that
outside the window both still sleep.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator

import can
import pytest
from sync_rig import FakeWallClock, ScriptedBus

from controller_fw.realtime import FrameBuffer, RealtimeOptions, WallWait
from controller_fw.timing import TimingStats
from dbc.cia301 import SYNC_COB_ID, FunctionCode, cob_id
from drive_emulator.attach import (
    MAX_SYNC_SPIN_NS,
    SYNC_SPIN_NS,
    EmulatedDrives,
    EmulatorConfig,
)

START_NS = 5_000_000_000
WAKE_NS = 60_000  # a sleeping receive returns this long after the frame arrived
POLL_NS = 1_000  # one receive that finds nothing takes this long
PERIOD_NS = 1_000_000
MAIN_NODE = 1
TPDO1_ID = cob_id(FunctionCode.TPDO1, MAIN_NODE)


class WaitingBus(ScriptedBus):
    """A scripted bus whose receive takes time on the fake clock as a real one does: with a
    timeout it sleeps until the next frame arrives (returning ``WAKE_NS`` after it) or the
    timeout ends; without one it polls once (``POLL_NS``). Every call is kept."""

    def __init__(self, clock: FakeWallClock) -> None:
        super().__init__(clock)
        self.calls: list[tuple[int, float | None]] = []  # (time of the call, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        clock, arriving = self.clock, self._arriving
        self.calls.append((clock.time_ns, timeout))
        if arriving and arriving[0][0] <= clock.time_ns:
            return heapq.heappop(arriving)[2]
        if not timeout:
            clock.time_ns += POLL_NS
            return None
        until_ns = clock.time_ns + round(timeout * 1e9)
        if arriving and arriving[0][0] <= until_ns:
            clock.time_ns = arriving[0][0] + WAKE_NS
            return heapq.heappop(arriving)[2]
        clock.time_ns = until_ns
        return None

    def sleeps(self) -> list[tuple[int, float | None]]:
        """The calls that slept (a timeout above 0)."""
        return [call for call in self.calls if call[1]]


def frame(arbitration_id: int, on_bus_ns: int, data: bytes = b"") -> can.Message:
    """A frame stamped with its time on the bus."""
    return can.Message(timestamp=on_bus_ns / 1e9, arbitration_id=arbitration_id, data=data,
                       is_extended_id=False)


# ------------------------------------------------------------------------- the emulator
@pytest.fixture
def clock() -> FakeWallClock:
    """The fake wall clock at ``START_NS``."""
    return FakeWallClock(START_NS)


@pytest.fixture
def bus(clock: FakeWallClock) -> Iterator[WaitingBus]:
    """The bus the loop under test reads."""
    waiting = WaitingBus(clock)
    yield waiting
    waiting.shutdown()


def emulator(bus: WaitingBus, clock: FakeWallClock, spin_ns: int,
             awaited_ns: int | None) -> EmulatedDrives:
    """The drives' service thread (not started), expecting a SYNC at ``awaited_ns``."""
    drives = EmulatedDrives(bus, EmulatorConfig(sync_spin_ns=spin_ns), clock)
    drives._awaited_sync_ns = awaited_ns
    return drives


def test_the_emulator_reads_a_sync_in_its_window_within_a_poll_of_its_arrival(
        bus: WaitingBus, clock: FakeWallClock) -> None:
    """Asleep until ``SYNC_SPIN_NS`` before the expected SYNC, where the wait returns with no
    frame (a round services the drives there); then polling: a SYNC 7 µs late is read 1 µs
    (one poll) after it arrived, not a wake-up latency later; the time polled is counted."""
    expected_ns = START_NS + 600_000
    drives = emulator(bus, clock, SYNC_SPIN_NS, expected_ns)
    bus.deliver(frame(SYNC_COB_ID, expected_ns + 7_000), expected_ns + 7_000)
    assert drives._wait_for_frame(expected_ns + 500_000) is None
    assert clock.time_ns == expected_ns - SYNC_SPIN_NS
    msg = drives._wait_for_frame(expected_ns + 500_000)
    assert msg is not None and msg.arbitration_id == SYNC_COB_ID
    assert expected_ns + 7_000 <= clock.time_ns <= expected_ns + 7_000 + POLL_NS
    ((slept_at_ns, timeout_s),) = bus.sleeps()
    assert slept_at_ns == START_NS
    assert timeout_s == pytest.approx((600_000 - SYNC_SPIN_NS) / 1e9)
    assert drives.stats.spin_ns == pytest.approx(SYNC_SPIN_NS + 7_000, abs=POLL_NS)


def test_the_round_at_the_window_s_start_brings_the_plants_next_to_the_sync(
        bus: WaitingBus, clock: FakeWallClock) -> None:
    """The round the window's start makes services the drives to that moment, so answering
    the SYNC has at most that window's substeps of plant left to run, not the whole time
    since the last frame."""
    expected_ns = START_NS + 600_000
    drives = emulator(bus, clock, SYNC_SPIN_NS, expected_ns)
    drives._power_on()
    try:
        plant_before_ns = max(drive._plant_ns for drive in drives.drives)
        assert plant_before_ns <= START_NS
        drives._round(expected_ns + 500_000)
        assert 0 <= clock.time_ns - (expected_ns - SYNC_SPIN_NS) <= POLL_NS  # and the drain
        for drive in drives.drives:
            assert expected_ns - drive._plant_ns <= SYNC_SPIN_NS + drive._substep_ns
    finally:
        drives.stop()


def test_without_a_window_the_emulator_sleeps_and_reads_the_sync_a_wake_up_later(
        bus: WaitingBus, clock: FakeWallClock) -> None:
    """``sync_spin_ns=0``: one sleeping receive to the round's end; the SYNC is read
    ``WAKE_NS`` after it arrived, and nothing is polled."""
    expected_ns = START_NS + 600_000
    drives = emulator(bus, clock, 0, expected_ns)
    bus.deliver(frame(SYNC_COB_ID, expected_ns + 7_000), expected_ns + 7_000)
    msg = drives._wait_for_frame(expected_ns + 500_000)
    assert msg is not None
    assert clock.time_ns == expected_ns + 7_000 + WAKE_NS
    ((called_at_ns, timeout_s),) = bus.calls
    assert called_at_ns == START_NS
    assert timeout_s == pytest.approx(1.1e-3)
    assert drives.stats.spin_ns == 0


def test_a_sync_that_does_not_come_ends_the_polling_at_the_window_s_end(
        bus: WaitingBus, clock: FakeWallClock) -> None:
    """No SYNC: polling from ``SYNC_SPIN_NS`` before to ``SYNC_SPIN_NS`` after its expected
    time, then asleep in the receive until the round's end."""
    expected_ns = START_NS + 600_000
    wake_ns = expected_ns + 500_000
    drives = emulator(bus, clock, SYNC_SPIN_NS, expected_ns)
    assert drives._wait_for_frame(wake_ns) is None  # to the window's start
    assert drives._wait_for_frame(wake_ns) is None
    assert clock.time_ns == wake_ns
    first, last = bus.sleeps()
    assert first[0] == START_NS
    assert last[0] >= expected_ns + SYNC_SPIN_NS
    assert last[1] == pytest.approx((wake_ns - last[0]) / 1e9)
    assert drives.stats.spin_ns == pytest.approx(2 * SYNC_SPIN_NS, abs=POLL_NS)


def test_a_round_already_late_reads_the_bus_without_waiting(bus: WaitingBus,
                                                            clock: FakeWallClock) -> None:
    """A thread that comes back after its round's end (held up), before the window: one
    receive that does not wait, never a negative timeout."""
    drives = emulator(bus, clock, SYNC_SPIN_NS, START_NS + 600_000)
    assert drives._wait_for_frame(START_NS - 50_000) is None
    assert bus.calls == [(START_NS, 0.0)]


def test_no_sync_expected_no_polling(bus: WaitingBus, clock: FakeWallClock) -> None:
    """Before the first SYNC (or once the wait for one was given up) the thread sleeps."""
    drives = emulator(bus, clock, SYNC_SPIN_NS, None)
    assert drives._wait_for_frame(START_NS + 200_000) is None
    ((called_at_ns, timeout_s),) = bus.calls
    assert called_at_ns == START_NS
    assert timeout_s == pytest.approx(200e-6)
    assert drives.stats.spin_ns == 0


def test_a_window_longer_than_half_the_shortest_period_is_refused() -> None:
    """A window that could cover the whole period between two SYNCs is a configuration
    error, named."""
    with pytest.raises(ValueError, match="sync_spin_ns"):
        EmulatorConfig(sync_spin_ns=MAX_SYNC_SPIN_NS + 1)
    with pytest.raises(ValueError, match="sync_spin_ns"):
        EmulatorConfig(sync_spin_ns=-1)


# ------------------------------------------------------------------------- the firmware
@pytest.fixture
def view(bus: WaitingBus) -> Iterator[FrameBuffer]:
    """The firmware's view of ``bus``."""
    buffered = FrameBuffer(bus)
    yield buffered
    buffered.shutdown()


def tpdo_wait(bus: WaitingBus, view: FrameBuffer, clock: FakeWallClock,
              spin_ns: int) -> WallWait:
    """The firmware loop's wait policy on ``bus``, main drive's TPDO1 expected."""
    options = RealtimeOptions(tpdo_spin_ns=spin_ns)
    return WallWait(bus, view, clock, TimingStats(PERIOD_NS), {TPDO1_ID: MAIN_NODE}, options)


def answer_period(wait: WallWait, bus: WaitingBus, clock: FakeWallClock, sync_ns: int,
                  answer_ns: int) -> int:
    """One period: SYNC at ``sync_ns``, the drive's TPDO1 on the bus ``answer_ns`` after it;
    when the firmware's ``cycle()`` starts, after the SYNC."""
    clock.time_ns = sync_ns
    bus.deliver(frame(TPDO1_ID, sync_ns + answer_ns, bytes(8)), sync_ns + answer_ns)
    wait.feedback(sync_ns, sync_ns, 0, sync_ns + 500_000)
    return wait.cycle_start_ns - sync_ns


@pytest.mark.parametrize(("spin_ns", "read_after_arrival_ns"),
                         [(RealtimeOptions().tpdo_spin_ns, 0), (0, WAKE_NS)])
def test_the_firmware_starts_its_cycle_a_poll_after_the_last_tpdo(
        bus: WaitingBus, view: FrameBuffer, clock: FakeWallClock, spin_ns: int,
        read_after_arrival_ns: int) -> None:
    """Polling after SYNC (the default), the TPDO is read within a poll of its arrival
    (150 µs after SYNC); sleeping in the receive (``tpdo_spin_ns=0``), a wake-up latency
    after it. ``cycle()`` starts after one more poll (the queue drained). The frame reaches
    the firmware's view either way."""
    wait = tpdo_wait(bus, view, clock, spin_ns)
    answer_period(wait, bus, clock, START_NS, 0)  # the drive is heard of: its TPDO expected
    assert view.recv(0.0) is not None
    started_ns = answer_period(wait, bus, clock, START_NS + PERIOD_NS, 150_000)
    read_ns = started_ns - POLL_NS - 150_000
    assert read_after_arrival_ns <= read_ns < read_after_arrival_ns + POLL_NS
    assert view.recv(0.0) is not None


def test_the_firmware_polls_no_longer_than_its_window(bus: WaitingBus, view: FrameBuffer,
                                                      clock: FakeWallClock) -> None:
    """A TPDO later than the polling window is waited for asleep: the receive after the
    window carries the time left to the cut-off."""
    spin_ns = 200_000
    wait = tpdo_wait(bus, view, clock, spin_ns)
    answer_period(wait, bus, clock, START_NS, 0)
    sync_ns = START_NS + PERIOD_NS
    bus.calls.clear()
    started_ns = answer_period(wait, bus, clock, sync_ns, 300_000)
    assert started_ns == 300_000 + WAKE_NS + POLL_NS  # read a wake-up late, then drained
    polls_ns = [at_ns for at_ns, timeout_s in bus.calls
                if not timeout_s and at_ns < sync_ns + 300_000]  # not the drain after it
    assert polls_ns and max(polls_ns) < sync_ns + spin_ns
    ((at_ns, timeout_s),) = bus.sleeps()
    assert at_ns >= sync_ns + spin_ns
    assert timeout_s == pytest.approx((sync_ns + 500_000 - at_ns) / 1e9)


def test_the_firmware_s_view_returns_at_once_and_keeps_its_filters(view: FrameBuffer) -> None:
    """The view never waits (the loop fills it), and a filter set on it still holds."""
    assert view.recv(None) is None
    view.put(frame(0x181, START_NS))
    view.put(frame(0x281, START_NS))
    view.set_filters([{"can_id": 0x281, "can_mask": 0x7FF}])
    taken = [view.recv(0.0) for _ in range(3)]
    assert [msg.arbitration_id for msg in taken if msg is not None] == [0x281]
