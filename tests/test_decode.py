"""``broach decode``: a bench log decoded through the DBC agrees with the run's trace."""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from dbc import DBC_PATH, load_contract, load_machine
from rig.lockstep import BenchOptions, run_bench
from rig.log_io import load_log
from tools.bus.decode import decode_log, si_factor, wide_columns
from tools.cli import main

Trace = dict[str, npt.NDArray[np.float64]]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("decode") / "run"
    run_bench(BenchOptions(out_dir=out, stroke_mm=300, log_formats=(".log", ".blf")))
    return out


@pytest.fixture(scope="module")
def trace(run_dir: Path) -> Trace:
    with np.load(run_dir / "trace.npz") as archive:
        return {name: archive[name] for name in archive.files}


@pytest.fixture(scope="module")
def wide(run_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, str]]:
    out = tmp_path_factory.mktemp("csv") / "wide.csv"
    assert main(["decode", str(run_dir / "can.log"), "-o", str(out), "--si"]) == 0
    with out.open(newline="") as f:
        return list(csv.DictReader(f))


def _column(rows: list[dict[str, str]], frame: str, signal: str) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    picked = [r for r in rows if r["frame"] == frame]
    return (np.array([float(r["time_s"]) for r in picked]),
            np.array([float(r[f"{frame}.{signal}"]) for r in picked]))


def test_one_row_per_frame_with_every_dbc_signal_as_a_column(
        wide: list[dict[str, str]], run_dir: Path) -> None:
    frames = load_log(run_dir / "can.log")
    assert len(wide) == len(frames)
    header = list(wide[0])
    assert header[:6] == ["time_s", "id", "frame", "dlc", "data", "note"]
    assert header == wide_columns(load_contract(), si=True)
    first_tpdo = next(r for r in wide if r["frame"] == "TPDO1_N1")
    assert first_tpdo["id"] == "181" and first_tpdo["dlc"] == "8"
    assert first_tpdo["TPDO1_N1.Statusword"] != ""
    assert first_tpdo["TPDO2_N1.VelocityActual"] == ""  # another frame's column stays empty
    assert {r["frame"] for r in wide} >= {"SYNC", "TPDO1_N1", "RPDO1_N1", "CTRL_STATUS",
                                          "HEARTBEAT_N1", "NMT", "SDO_RX_N1"}
    assert all(r["note"] == "" for r in wide)


def test_decoded_torque_and_positions_match_the_trace(wide: list[dict[str, str]],
                                                      trace: Trace) -> None:
    scale = load_machine().axis("main").scaling
    nm_per_permille = scale.rated_torque_nm / 1000
    times, torque_permille = _column(wide, "TPDO1_N1", "TorqueActual")
    _, position_inc = _column(wide, "TPDO1_N1", "PositionActual")
    half_quantum_nm = nm_per_permille / 2
    plant_nm = trace["motor_torque_nm"]
    # every traced cycle: the TPDO1 of that SYNC carries the firmware's position, to the inc
    index = np.searchsorted(times, trace["t_s"] - 1e-9)
    assert np.all(np.abs(times[index] - trace["t_s"]) < 1e-9)
    position_mm = position_inc[index] * scale.metres_per_increment * 1e3
    assert np.max(np.abs(position_mm - trace["position_mm"])) <= scale.metres_per_increment * 1e3
    # the torque sampled at SYNC lies between the plant torques traced before and after it
    # (the trace records the plant after the controller's compute time), within quantisation
    torque_nm = (torque_permille[index] * nm_per_permille)[1:]
    low = np.minimum(plant_nm[:-1], plant_nm[1:]) - half_quantum_nm
    high = np.maximum(plant_nm[:-1], plant_nm[1:]) + half_quantum_nm
    assert np.all((low <= torque_nm) & (torque_nm <= high))
    # so the peak on the bus is the plant's peak, within quantisation and one cycle's change
    peak_nm = float(np.max(np.abs(torque_permille))) * nm_per_permille
    at = int(np.argmax(np.abs(plant_nm)))
    one_cycle_nm = float(np.max(np.abs(np.diff(plant_nm[max(at - 1, 0):at + 2]))))
    assert peak_nm == pytest.approx(float(np.abs(plant_nm[at])),
                                    abs=half_quantum_nm + one_cycle_nm)
    # the SI columns say the same in metres and N·m
    _, position_m = _column(wide, "TPDO1_N1", "PositionActual[m]")
    assert position_m[index] * 1e3 == pytest.approx(position_mm, abs=1e-9)
    _, torque_si = _column(wide, "TPDO1_N1", "TorqueActual[N*m]")
    assert float(np.max(np.abs(torque_si))) == pytest.approx(peak_nm)


def test_the_long_layout_has_one_row_per_signal(run_dir: Path) -> None:
    out = io.StringIO()
    frames = decode_log(run_dir / "can.log", out, layout="long")
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert list(rows[0]) == ["time_s", "id", "frame", "signal", "value", "unit", "choice"]
    tpdo = [r for r in rows if r["frame"] == "TPDO1_N1"]
    assert {r["signal"] for r in tpdo} == {"Statusword", "PositionActual", "TorqueActual"}
    assert {r["unit"] for r in tpdo if r["signal"] == "TorqueActual"} == {"permille"}
    sync = [r for r in rows if r["frame"] == "SYNC"]
    assert sync and all(r["signal"] == "" and r["unit"] == "raw" for r in sync)
    assert frames == len(load_log(run_dir / "can.log"))


def test_the_long_layout_names_the_dbc_s_choices(run_dir: Path) -> None:
    out = io.StringIO()
    decode_log(run_dir / "can.log", out, layout="long")
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    states = {r["choice"] for r in rows if r["frame"] == "HEARTBEAT_N1"}
    assert {"boot_up", "operational"} <= states
    nmt = {(r["value"], r["choice"]) for r in rows if r["signal"] == "NmtCommand"}
    assert ("1", "start") in nmt and ("129", "reset_node") in nmt
    modes = {r["choice"] for r in rows if r["signal"] == "ModesDisplay"}
    assert "cst" in modes
    assert all(r["choice"] == "" for r in rows if r["signal"] == "PositionActual")


def test_statusword_and_controlword_are_hexadecimal(run_dir: Path,
                                                    wide: list[dict[str, str]]) -> None:
    words = [r["TPDO1_N1.Statusword"] for r in wide if r["frame"] == "TPDO1_N1"]
    words += [r["RPDO1_N1.Controlword"] for r in wide if r["frame"] == "RPDO1_N1"]
    assert words and all(re.fullmatch(r"0x[0-9A-F]{4}", word) for word in words)
    statuswords = {int(r["TPDO1_N1.Statusword"], 16) for r in wide if r["frame"] == "TPDO1_N1"}
    assert 0x0637 & 0x6F in {word & 0x6F for word in statuswords}  # operation enabled
    out = io.StringIO()
    decode_log(run_dir / "can.log", out, layout="long")
    long_words = [r["value"] for r in csv.DictReader(io.StringIO(out.getvalue()))
                  if r["signal"] in ("Statusword", "Controlword")]
    assert long_words and all(word.startswith("0x") for word in long_words)


def test_output_dash_is_standard_output(run_dir: Path, tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["decode", str(run_dir / "can.log"), "-o", "-", "--format", "long"]) == 0
    assert not (tmp_path / "-").exists()
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert rows[0]["frame"] and len({r["frame"] for r in rows}) > 5


def test_blf_and_candump_logs_decode_alike(run_dir: Path) -> None:
    from_log, from_blf = io.StringIO(), io.StringIO()
    decode_log(run_dir / "can.log", from_log)
    decode_log(run_dir / "can.blf", from_blf)
    log_rows = list(csv.reader(io.StringIO(from_log.getvalue())))
    blf_rows = list(csv.reader(io.StringIO(from_blf.getvalue())))
    assert len(log_rows) == len(blf_rows)
    for a, b in zip(log_rows[1:], blf_rows[1:], strict=True):
        assert float(a[0]) == pytest.approx(float(b[0]), abs=1e-6)
        assert a[1:] == b[1:]


def test_unknown_short_and_error_frames_are_rows_with_a_note(tmp_path: Path) -> None:
    log = tmp_path / "odd.log"
    log.write_text("(1.000000) can0 123#0102 R\n"
                   "(1.001000) can0 181#0102 R\n"
                   "(1.002000) can0 20000080#0000000000000000 R\n")
    out = io.StringIO()
    decode_log(log, out)
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert [(r["id"], r["frame"], r["note"]) for r in rows] == [
        ("123", "", "not in the DBC"),
        ("181", "TPDO1_N1", "short: 2 of 8 bytes"),
        ("000", "error frame", ""),
    ]
    assert rows[0]["data"] == "0102"


@pytest.mark.parametrize(("name", "content", "message"), [
    ("missing.log", None, "no such log file"),
    ("trace.xyz", "x", 'unknown log format ".xyz"'),
    ("garbage.log", "this is not candump\n", "malformed"),
])
def test_bad_input_exits_2_naming_it(tmp_path: Path, name: str, content: str | None,
                                     message: str, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    assert main(["decode", str(path)]) == 2
    err = capsys.readouterr().err
    assert message in err and name in err


def test_a_bad_dbc_exits_2(run_dir: Path, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", str(run_dir / "can.log"), "--dbc", str(tmp_path / "no.dbc")]) == 2
    assert "no.dbc" in capsys.readouterr().err


def test_si_scaling_is_the_machine_description_s_factor_group(tmp_path: Path) -> None:
    contract = load_contract()
    assert si_factor(contract, "TPDO2_N2", "VelocityActual") == (2e-8, "m/s")
    position = si_factor(contract, "TPDO1_N1", "PositionActual")
    torque = si_factor(contract, "TPDO1_N1", "TorqueActual")
    assert position is not None and position[0] == pytest.approx(5e-9) and position[1] == "m"
    assert torque is not None and torque[0] == pytest.approx(0.075) and torque[1] == "N*m"
    assert si_factor(contract, "CTRL_STATUS", "CuttingForceEstimate") == (1e3, "N")
    assert si_factor(contract, "TPDO1_N1", "Statusword") is None
    copy = tmp_path / "other.dbc"
    copy.write_text(DBC_PATH.read_text(encoding="utf-8"), encoding="utf-8")
    from_file = load_contract(copy)  # a DBC file alone has no factor group
    assert from_file.machine is None
    assert si_factor(from_file, "TPDO1_N1", "PositionActual") is None
