"""``broach busload``: what a schedule costs, the 60 % warning, bad input named."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dbc import bus_load, default_schedule, frame_bits_worst_case, load_contract
from tools.bus.busload_cmd import schedule
from tools.cli import main


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["busload", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _worst_total(out: str) -> float:
    return float(re.findall(r"worst case (\d+\.\d+) %", out)[0])


def test_the_default_schedule_is_the_dbc_one_and_below_the_limit(
        capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run([], capsys)
    assert code == 0
    expected = bus_load(default_schedule(load_contract()))
    assert _worst_total(out) == pytest.approx(expected.worst_case_pct, abs=0.005)
    assert f"nominal {expected.nominal_pct:.2f} %" in out
    for row in expected.rows:
        assert row.frame.name in out
    assert "WARNING" not in out
    assert expected.worst_case_pct <= 60.0


def test_the_schedule_follows_the_sync_period() -> None:
    contract = load_contract()
    frames = {f.name: f for f in schedule(contract, period_us=2000.0)}
    assert frames["SYNC"].period_s == pytest.approx(0.002)
    assert frames["TPDO1_N1"].period_s == pytest.approx(0.002)  # every SYNC
    assert frames["TPDO2_N1"].period_s == pytest.approx(0.020)  # every 10th SYNC
    assert frames["HEARTBEAT_N1"].period_s == pytest.approx(0.1)  # its own clock
    assert frames["CTRL_STATUS"].period_s == pytest.approx(0.01)
    assert "RPDO2_N1" not in frames  # an event frame of the DBC


def test_frames_can_be_added_changed_and_removed(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["--frame", "RPDO4_N1=1", "--frame", "TPDO2_N1=1",
                         "--frame", "TPDO3_N2=0"], capsys)
    assert code == 0
    base = bus_load(default_schedule(load_contract())).worst_case_pct
    added = 100 * 1000 * frame_bits_worst_case(4) / 1e6  # RPDO4_N1 (event) every SYNC
    changed = 100 * (1000 - 100) * frame_bits_worst_case(8) / 1e6  # TPDO2_N1 was every 10th
    removed = 100 * 10 * frame_bits_worst_case(8) / 1e6  # TPDO3_N2 every 100th
    assert _worst_total(out) == pytest.approx(base + added + changed - removed, abs=0.01)
    assert "RPDO4_N1" in out and "TPDO3_N2" not in out
    assert "WARNING: worst-case load" in out and "above the 60 % limit" in out


def test_a_faster_cycle_overloads_the_bus(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["--period-us", "500"], capsys)
    assert code == 0
    assert _worst_total(out) > 100.0
    assert "more than the bus can carry" in out


def test_a_lower_bitrate_scales_the_load(capsys: pytest.CaptureFixture[str]) -> None:
    _, fast, _ = _run([], capsys)
    _, slow, _ = _run(["--bitrate", "500000", "--period-us", "2000"], capsys)
    assert _worst_total(slow) == pytest.approx(_worst_total(fast), rel=0.1)


@pytest.mark.parametrize(("argv", "message"), [
    (["--frame", "NOPE=1"], "no frame named 'NOPE'"),
    (["--frame", "SYNC=2"], "SYNC is the clock"),
    (["--frame", "TPDO1_N1"], "NAME=every_n_syncs"),
    (["--frame", "TPDO1_N1=x"], "must be an integer"),
    (["--frame", "TPDO1_N1=241"], "must be 0..240"),
    (["--period-us", "0"], "period-us must be > 0"),
    (["--bitrate", "-1"], "bitrate must be > 0"),
    (["--bitrate", "1.5"], "whole number"),
])
def test_bad_input_exits_2_naming_it(argv: list[str], message: str,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code, _, err = _run(argv, capsys)
    except SystemExit as exit_info:  # argparse rejects it before the handler runs
        code, err = int(str(exit_info.code)), capsys.readouterr().err
    assert code == 2
    assert message in err


def test_a_missing_dbc_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _run(["--dbc", str(tmp_path / "none.dbc")], capsys)
    assert code == 2 and "none.dbc" in err
