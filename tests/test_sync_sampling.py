"""The drives' TPDO samples are the plant's state at the SYNC's time on the bus.

The service thread runs round by round on a fake wall clock and a scripted bus
(:mod:`sync_rig`), the main drive moving at a constant speed, so its position at any moment is
known: the position in the TPDO of a SYNC must be the one at the SYNC's timestamp (the plant's
substep nearest it: within half a substep's motion), however late the thread reached the
SYNC, also when a round had serviced the drives past the SYNC's time before the SYNC could be
read: the plants wait at the expected time of a SYNC for it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from sync_rig import (
    OFF_GRID_NS,
    PERIOD_NS,
    SUBSTEP_MOTION_INC,
    TPDO1,
    VELOCITY_INC_S,
    Rig,
    at_speed_inc,
    bring_up,
    master_heartbeat,
    position_inc,
)

from drive_emulator.attach import ANSWER_WITHIN_NS


@pytest.fixture
def rig() -> Iterator[Rig]:
    """The drives, powered on, their service thread not started."""
    drives = Rig()
    yield drives
    drives.close()


@dataclass(frozen=True)
class Delay:
    """How the service thread reaches a SYNC that is in the socket, in ns from the SYNC's time.

    Attributes:
        wake_ns: the thread's receive returns then.
        stall_ns: the thread is held up this long on its way out of its first receive that
            finds nothing.
        frame_ns: a frame that wakes the thread arrived then (None: a timeout wakes it).
    """

    wake_ns: int
    stall_ns: int = 0
    frame_ns: int | None = None


DELAYS = {
    "read late": Delay(wake_ns=600_000),
    "held up after a receive that timed out": Delay(wake_ns=-50_000, stall_ns=650_000),
    "held up after reading another frame": Delay(wake_ns=-50_000, stall_ns=650_000,
                                                 frame_ns=-60_000),
}


@pytest.mark.parametrize("delay", DELAYS.values(), ids=DELAYS.keys())
def test_the_tpdo_position_is_the_plants_at_the_syncs_timestamp(rig: Rig, delay: Delay) -> None:
    """However the thread was held up before it read the SYNC, the TPDO position is the
    constant-speed position at the SYNC's timestamp, within half a substep's motion."""
    last_sync_ns, last_position_inc = bring_up(rig)
    sync_ns = last_sync_ns + PERIOD_NS + OFF_GRID_NS
    rig.sync(sync_ns)
    if delay.frame_ns is not None:
        rig.send(master_heartbeat(), arrival_ns=sync_ns + delay.frame_ns)
    rig.bus.stall_ns = delay.stall_ns
    frames = rig.round_at(sync_ns + delay.wake_ns)
    for _ in range(2):  # the thread reads the SYNC in this round or the next
        if any(msg.arbitration_id == TPDO1.frame_id for msg in frames):
            break
        frames = rig.round()
    expected_inc = at_speed_inc(last_sync_ns, last_position_inc, sync_ns)
    assert position_inc(frames) == pytest.approx(expected_inc, abs=SUBSTEP_MOTION_INC / 2)
    assert rig.drives.summary()["late_samples"] == 0


@dataclass(frozen=True)
class OnItsWay:
    """A SYNC that reaches the socket after a round serviced the drives past its time.

    Attributes:
        after_expected_ns: the SYNC's time on the bus after the time it was expected (one
            period after the last SYNC): its sender was that late.
        on_the_way_ns: from its time on the bus until it can be read from the socket.
        rounds_ns: rounds of the thread before it can be read, from its time on the bus.
        frame_first: a frame that woke the thread for the first of those rounds.
    """

    after_expected_ns: int
    on_the_way_ns: int
    rounds_ns: tuple[int, ...]
    frame_first: bool = False


ON_ITS_WAY = {
    "a frame woke the thread past its time": OnItsWay(OFF_GRID_NS, 90_000, (80_000,), True),
    "the thread's timeout round passed its time": OnItsWay(OFF_GRID_NS, 650_000, (470_000,)),
    "sent late, then slow on its way": OnItsWay(230_000, 300_000, (100_000, 250_000)),
    "read just before the plants stop waiting": OnItsWay(
        OFF_GRID_NS, ANSWER_WITHIN_NS - OFF_GRID_NS - 10_000, (200_000, 700_000)),
}


@pytest.mark.parametrize("sync", ON_ITS_WAY.values(), ids=ON_ITS_WAY.keys())
def test_a_sync_still_on_its_way_when_a_round_passed_its_time_is_sampled_at_its_time(
        rig: Rig, sync: OnItsWay) -> None:
    """The thread services the drives past the SYNC's time before the SYNC can be read (it
    was held up on its way to the socket): the plants waited at its expected time, so the
    TPDO position is still the constant-speed position at its timestamp, and not late."""
    last_sync_ns, last_position_inc = bring_up(rig)
    sync_ns = last_sync_ns + PERIOD_NS + sync.after_expected_ns
    rig.sync(sync_ns, arrival_ns=sync_ns + sync.on_the_way_ns)
    if sync.frame_first:
        rig.send(master_heartbeat(), arrival_ns=sync_ns + sync.rounds_ns[0])
    for round_ns in sync.rounds_ns:
        assert round_ns < sync.on_the_way_ns
        frames = rig.round_at(sync_ns + round_ns)
        assert all(msg.arbitration_id != TPDO1.frame_id for msg in frames)
    frames = rig.round_at(sync_ns + sync.on_the_way_ns)
    expected_inc = at_speed_inc(last_sync_ns, last_position_inc, sync_ns)
    assert position_inc(frames) == pytest.approx(expected_inc, abs=SUBSTEP_MOTION_INC / 2)
    summary = rig.drives.summary()
    assert summary["late_samples"] == 0
    assert summary["max_sample_late_us"] == 0
    assert summary["sync_waits_given_up"] == 0


PHASE_NS = 45_000  # the SYNCs' phase on the plant's first grid: 5 µs short of rounding over
LOCK_PERIODS = 60  # the grid follows an eighth of the way each SYNC: 45 µs (7/8)^60 ≈ 0
JITTER_NS = 10_000


def test_the_substeps_come_to_pass_through_the_syncs_times(rig: Rig) -> None:
    """SYNCs 45 µs off the plant's grid of substeps, then one of them 10 µs late: the grid has
    come to pass through the SYNCs' times, so the late SYNC's sample is off by its jitter only
    (the position moved by the time between the SYNCs, within 15 µs of motion), not by the
    whole substep a grid that stayed where it was would have rounded it to."""
    last_sync_ns, _ = bring_up(rig)
    sync_ns = last_sync_ns + PHASE_NS
    positions = []
    for _ in range(LOCK_PERIODS):
        sync_ns += PERIOD_NS
        positions.append(rig.on_time_period(sync_ns))
    late_ns = sync_ns + PERIOD_NS + JITTER_NS
    moved_inc = rig.on_time_period(late_ns) - positions[-1]
    expected_inc = VELOCITY_INC_S * (late_ns - sync_ns) / 1e9
    assert moved_inc == pytest.approx(expected_inc, abs=VELOCITY_INC_S * 15e-6)
    moved_inc = rig.on_time_period(sync_ns + 2 * PERIOD_NS) - positions[-1]
    assert moved_inc == pytest.approx(VELOCITY_INC_S * 2 * PERIOD_NS / 1e9,
                                      abs=VELOCITY_INC_S * 5e-6)
