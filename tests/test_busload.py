"""Bus-load arithmetic and the default schedule's budget."""

from __future__ import annotations

from pathlib import Path

import pytest

from dbc import (
    ContractError,
    ScheduledFrame,
    bus_load,
    default_schedule,
    frame_bits_nominal,
    frame_bits_worst_case,
    load_contract,
)
from dbc.cia301 import SYNC_COB_ID

DBC_FILE = Path(__file__).resolve().parents[1] / "dbc" / "broach.dbc"


def test_frame_bits_worst_case_and_nominal() -> None:
    assert frame_bits_worst_case(0) == 55  # SYNC
    assert frame_bits_worst_case(8) == 135
    assert [frame_bits_worst_case(n) for n in range(9)] == [55, 65, 75, 85, 95, 105, 115, 125, 135]
    assert [frame_bits_nominal(n) for n in range(9)] == [47, 55, 63, 71, 79, 87, 95, 103, 111]


def test_default_schedule_holds_every_cyclic_frame() -> None:
    schedule = default_schedule(load_contract(DBC_FILE))
    periods_ms = {frame.name: round(frame.period_s * 1e3) for frame in schedule}
    assert periods_ms == {
        "SYNC": 1,
        "TPDO1_N1": 1,
        "TPDO1_N2": 1,
        "RPDO1_N1": 1,
        "RPDO2_N2": 1,
        "TPDO2_N1": 10,
        "TPDO2_N2": 10,
        "CTRL_STATUS": 10,
        "CTRL_ASMPID": 20,
        "TPDO3_N1": 100,
        "TPDO3_N2": 100,
        "HEARTBEAT_N1": 100,
        "HEARTBEAT_N2": 100,
        "HEARTBEAT_CTRL": 100,
        "CTRL_TIMING": 100,
    }


def test_default_schedule_worst_case_is_within_budget_and_matches_hand_sum() -> None:
    load = bus_load(default_schedule(load_contract()), bitrate_bit_s=1_000_000)
    # worst-case bits per frame x frames per second, from the DBC table
    every_1_ms = 1000 * (
        55 + 135 + 135 + 95 + 115
    )  # SYNC, 2x TPDO1, RPDO1_N1 (4 B), RPDO2_N2 (6 B)
    every_10_ms = 100 * (135 + 135 + 135)  # 2x TPDO2, CTRL_STATUS
    every_20_ms = 50 * 135  # CTRL_ASMPID
    every_100_ms = 10 * (135 + 135 + 135 + 65 + 65 + 65)  # 2x TPDO3, CTRL_TIMING, 3 heartbeats
    worst_case_bit_s = every_1_ms + every_10_ms + every_20_ms + every_100_ms
    assert worst_case_bit_s == 588_250
    assert load.worst_case_pct == pytest.approx(100 * worst_case_bit_s / 1_000_000)
    assert load.worst_case_pct <= 60.0
    nominal_bit_s = 1000 * (47 + 111 + 111 + 79 + 95) + 100 * 3 * 111 + 50 * 111
    nominal_bit_s += 10 * (3 * 111 + 3 * 55)
    assert load.nominal_pct == pytest.approx(100 * nominal_bit_s / 1_000_000)
    assert sum(row.worst_case_pct for row in load.rows) == pytest.approx(load.worst_case_pct)
    assert "worst case 58.83 %" in load.table()


def test_load_scales_with_bitrate() -> None:
    schedule = default_schedule(load_contract())
    fast, slow = bus_load(schedule), bus_load(schedule, bitrate_bit_s=500_000)
    assert slow.worst_case_pct == pytest.approx(2 * fast.worst_case_pct)
    row = next(row for row in fast.rows if row.frame.name == "SYNC")
    assert row.frames_per_s == pytest.approx(1000)
    assert row.worst_case_bit_s == pytest.approx(55_000)


@pytest.mark.parametrize(
    ("data_bytes", "period_s", "message"),
    [
        (9, 0.001, r"frame BAD_FRAME: 9 data bytes is outside 0\.\.8"),
        (-1, 0.001, r"frame BAD_FRAME: -1 data bytes"),
        (8, 0.0, r"frame BAD_FRAME: period 0\.0 s must be > 0"),
        (8, -0.01, r"frame BAD_FRAME: period -0\.01 s"),
        (8, float("nan"), r"frame BAD_FRAME: period nan s"),
    ],
)
def test_bad_frames_are_rejected_by_name(data_bytes: int, period_s: float, message: str) -> None:
    with pytest.raises(ContractError, match=message) as caught:
        ScheduledFrame("BAD_FRAME", 0x123, data_bytes, period_s)
    assert isinstance(caught.value, ValueError)


def test_bad_bitrate_id_and_dlc_are_rejected() -> None:
    schedule = [ScheduledFrame("SYNC", SYNC_COB_ID, 0, 0.001)]
    for bitrate_bit_s in (0, -1_000_000):
        with pytest.raises(ContractError, match="bitrate"):
            bus_load(schedule, bitrate_bit_s=bitrate_bit_s)
    with pytest.raises(ContractError, match="frame EXT: ID 0x800"):
        ScheduledFrame("EXT", 0x800, 8, 0.001)
    with pytest.raises(ContractError, match="9 data bytes"):
        frame_bits_worst_case(9)
    with pytest.raises(ValueError, match="-1 data bytes"):
        frame_bits_nominal(-1)
