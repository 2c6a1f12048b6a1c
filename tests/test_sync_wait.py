"""The plants wait for an expected SYNC, as a drive locked to SYNC would, but not for long.

The service thread runs round by round on a fake wall clock and a scripted bus
(:mod:`sync_rig`), the main drive moving at a constant speed. The plants do not run past the
time the next SYNC is expected until the thread has read it, for at most
``SYNC_WAIT_NS`` past that time: then they run on with the wall clock, so a lost SYNC still
lets the drives free-run and their SYNC-loss watchdog fire; a late SYNC read after that is
sampled where the plants stand, and counted. The command a SYNC read late latches drives the
plant from the SYNC's time on, as if the SYNC had been read on time.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import sync_rig
from sync_rig import (
    FREE_ROUND_NS,
    MAIN_NODE,
    OFF_GRID_NS,
    PERIOD_NS,
    SUBSTEP_MOTION_INC,
    SUBSTEP_NS,
    VELOCITY_INC_S,
    Rig,
    at_speed_inc,
    bring_up,
    download,
    master_heartbeat,
    position_inc,
    tpdo1,
)

from dbc.cia301 import FunctionCode, cob_id
from drive_emulator.attach import SYNC_WAIT_NS
from drive_emulator.emcy import EMCY_SYNC_LOST

SYNC_PERIOD_US = PERIOD_NS // 1000
SYNC_LOSS_PERIODS = 3  # the main drive's default sync_loss_factor
EMCY_ID = cob_id(FunctionCode.EMCY, MAIN_NODE)


@pytest.fixture
def rig() -> Iterator[Rig]:
    """The drives, powered on, their service thread not started."""
    drives = Rig()
    yield drives
    drives.close()


def test_a_sync_read_after_the_plants_stopped_waiting_is_sampled_late_and_counted(
        rig: Rig) -> None:
    """A SYNC sent 430 µs late and slow on its way is not in the socket when the plants stop
    waiting for it (800 µs after its expected time): a round brings them to the present
    first, so its sample is late, by the time from the SYNC to that round's last whole
    substep, and counted; it is still answered (read within 800 µs of its time)."""
    last_sync_ns, last_position_inc = bring_up(rig)
    expected_ns = last_sync_ns + PERIOD_NS
    sync_ns = expected_ns + 430_000
    rig.sync(sync_ns, arrival_ns=expected_ns + 900_000)
    assert not rig.round_at(expected_ns + SYNC_WAIT_NS + 50_000)
    frames = rig.round_at(expected_ns + 900_000)
    plant_ns = expected_ns + SYNC_WAIT_NS  # the whole substep the plants had reached
    expected_inc = at_speed_inc(last_sync_ns, last_position_inc, plant_ns)
    assert position_inc(frames) == pytest.approx(expected_inc, abs=SUBSTEP_MOTION_INC / 2)
    summary = rig.drives.summary()
    assert summary["sync_waits_given_up"] == 1
    assert summary["late_samples"] == 1
    assert summary["max_sample_late_us"] == (plant_ns - sync_ns) // 1000
    assert summary["late_answers_dropped"] == 0


def test_without_sync_the_plants_run_on_and_the_sync_loss_watchdog_fires(rig: Rig) -> None:
    """SYNC stops: the plants wait at the expected time for 800 µs of wall time, then run
    with the wall clock again (one wait given up, not one per missing SYNC), and the main
    drive's SYNC monitor (0x1006 written) reports the loss after its three periods."""
    last_sync_ns, last_position_inc = bring_up(rig, sync_period_us=SYNC_PERIOD_US)
    main = rig.drives.drives[0]
    expected_ns = last_sync_ns + PERIOD_NS
    rig.round_at(expected_ns + FREE_ROUND_NS)
    held_inc = at_speed_inc(last_sync_ns, last_position_inc, expected_ns)
    assert main.position_increments() == pytest.approx(held_inc, abs=SUBSTEP_MOTION_INC / 2)
    at_ns = expected_ns + SYNC_WAIT_NS + SUBSTEP_NS
    rig.round_at(at_ns)
    free_inc = at_speed_inc(last_sync_ns, last_position_inc, at_ns)
    assert main.position_increments() == pytest.approx(free_inc, abs=SUBSTEP_MOTION_INC / 2)
    lost_ns = last_sync_ns + SYNC_LOSS_PERIODS * PERIOD_NS
    emcy: list[bytes] = []
    while at_ns < lost_ns + PERIOD_NS:
        at_ns += FREE_ROUND_NS // 2
        emcy += [bytes(msg.data) for msg in rig.round_at(at_ns) if msg.arbitration_id == EMCY_ID]
        if at_ns < lost_ns:
            assert not emcy, "SYNC loss reported before its three periods"
    assert [int.from_bytes(payload[:2], "little") for payload in emcy] == [EMCY_SYNC_LOST]
    assert rig.drives.summary()["sync_waits_given_up"] == 1


def _next_sync_after_a_faster_command(read_late: bool) -> tuple[int, int]:
    """Double the main drive's target velocity before a SYNC, read on time or after a round
    past its time; the position and torque in the TPDO1 of the SYNC after it, read on time."""
    rig = Rig()
    try:
        last_sync_ns, _ = bring_up(rig)
        rig.send(download(0x60FF, 0, 2 * VELOCITY_INC_S, 4, signed=True))
        rig.round_at(last_sync_ns + FREE_ROUND_NS + SUBSTEP_NS)
        sync_ns = last_sync_ns + PERIOD_NS + OFF_GRID_NS
        if read_late:
            rig.sync(sync_ns, arrival_ns=sync_ns + 300_000)
            rig.round_at(sync_ns + 250_000)
            rig.round_at(sync_ns + 300_000)
        else:
            rig.sync(sync_ns)
            rig.round_at(sync_ns)
        rig.round_at(sync_ns + FREE_ROUND_NS)
        next_sync_ns = last_sync_ns + 2 * PERIOD_NS
        rig.sync(next_sync_ns)
        return tpdo1(rig.round_at(next_sync_ns))
    finally:
        rig.close()


def test_the_command_a_sync_read_late_latches_drives_the_plant_from_the_syncs_time() -> None:
    """A new command latched by a SYNC the thread read 300 µs late (after a round past its
    time) takes effect from the SYNC's time: the next SYNC's samples are those of a run in
    which the SYNC was read on time (the speed loop's response to it starts at the same
    moment of the plant), not 300 µs behind them."""
    on_time_inc, on_time_permille = _next_sync_after_a_faster_command(read_late=False)
    late_inc, late_permille = _next_sync_after_a_faster_command(read_late=True)
    assert late_inc == pytest.approx(on_time_inc, abs=1)
    assert late_permille == pytest.approx(on_time_permille, abs=1)


def test_a_late_sync_after_the_drive_s_own_cycle_is_no_encoder_fault(
        rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    """A SYNC 700 µs late, and a frame 20 µs before it that wakes the thread: at that frame
    the drive runs its own cycle (no SYNC for a period) on a plant that waits at the SYNC's
    expected time, then the late SYNC runs the plant on over the 700 µs. The position moved
    that much between the two samples in 20 µs of the drive's clock, but in 700 µs of the
    plant's time: the encoder plausibility check (EMCY 0x7305) goes by the plant's, so the
    drive stays operational, and the SYNC's sample is the position at the SYNC's time."""
    velocity_inc_s = 30_000_000  # 150 mm/s of the ram, below the motor's 0x6080
    monkeypatch.setattr(sync_rig, "VELOCITY_INC_S", velocity_inc_s)
    last_sync_ns, last_position_inc = bring_up(rig)
    sync_ns = last_sync_ns + PERIOD_NS
    last_position_inc = rig.on_time_period(sync_ns)
    expected_ns = sync_ns + PERIOD_NS
    frames = rig.round_at(expected_ns - 100_000)  # the round where the polling window opens
    rig.send(master_heartbeat(), expected_ns + 680_000)
    frames += rig.round_at(expected_ns + 680_000)
    rig.sync(expected_ns + 700_000)
    frames += rig.round_at(expected_ns + 700_000)
    assert [msg for msg in frames if msg.arbitration_id == EMCY_ID] == []
    drive = rig.drives.drives[0]
    assert not drive.faulted
    assert position_inc(frames) == pytest.approx(
        last_position_inc + velocity_inc_s * (expected_ns + 700_000 - sync_ns) / 1e9,
        abs=SUBSTEP_MOTION_INC * velocity_inc_s / VELOCITY_INC_S)
