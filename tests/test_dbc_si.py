"""The DBC in engineering units (``dbc/broach_si.dbc``): written from the machine description,
the raw DBC's frames and bit layout with only scale, range and unit changed, SDO frames
multiplexed on their command specifier, and a bench log decoded to mm by cantools."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest
from cantools.database.can import Database, Message, Signal

from dbc import DBC_PATH, load_machine
from dbc.cia301 import FunctionCode, SdoAbortCode, cob_id
from dbc.dbc_file import SI_DBC_PATH, render_dbc
from dbc.eds import eds_path
from rig.lockstep import BenchOptions, run_bench

MACHINE = load_machine()
SDO_KINDS = ("SDO_TX", "SDO_RX")
STROKE_MM = 20.0


def _load(path: Path) -> Database:
    db = cantools.database.load_file(path, database_format="dbc")
    assert isinstance(db, Database)
    return db


RAW = _load(DBC_PATH)
SI = _load(SI_DBC_PATH)


def _is_sdo(message: Message) -> bool:
    return message.name.startswith(SDO_KINDS)


def _expected_si(message: Message, signal: Signal) -> tuple[float, str]:
    """(factor from drive units, SI unit) the SI DBC should give ``signal`` of ``message``."""
    if message.name[:4] not in ("TPDO", "RPDO"):
        return (1000.0, "N") if signal.unit == "kN" else (1.0, signal.unit or "")
    axis = MACHINE.axis_of_node(int(message.name.rsplit("_N", 1)[-1]))
    assert axis is not None
    scaling = axis.scaling
    mm_per_inc = scaling.metres_per_increment * 1e3
    return {"inc": (mm_per_inc, "mm"), "inc/s": (mm_per_inc, "mm/s"),
            "permille": (scaling.rated_torque_nm / 1000, "N*m")}.get(
                signal.unit or "", (1.0, signal.unit or ""))


def test_the_checked_in_si_dbc_is_written_from_the_description() -> None:
    assert SI_DBC_PATH.read_text(encoding="utf-8") == render_dbc(MACHINE, si=True), (
        "dbc/broach_si.dbc is stale: run python -m dbc")


def test_python_m_dbc_check_sees_no_stale_file() -> None:
    result = subprocess.run([sys.executable, "-m", "dbc", "--check"], capture_output=True,
                            text=True, check=False)
    assert result.returncode == 0, result.stdout + result.stderr


def test_same_frames_as_the_raw_dbc() -> None:
    def frames(db: Database) -> list[tuple[object, ...]]:
        return [(m.name, m.frame_id, m.length, tuple(m.senders), m.cycle_time)
                for m in db.messages]

    assert frames(SI) == frames(RAW)


@pytest.mark.parametrize("name", [m.name for m in RAW.messages if not _is_sdo(m)])
def test_same_bit_layout_only_scale_range_and_unit_differ(name: str) -> None:
    raw, si = RAW.get_message_by_name(name), SI.get_message_by_name(name)
    assert [s.name for s in si.signals] == [s.name for s in raw.signals]
    for raw_signal, si_signal in zip(raw.signals, si.signals, strict=True):
        layout = ("start", "length", "byte_order", "is_signed", "is_float", "offset",
                  "receivers", "choices")
        assert ([getattr(si_signal, key) for key in layout]
                == [getattr(raw_signal, key) for key in layout]), si_signal.name
        factor, unit = _expected_si(raw, raw_signal)
        assert si_signal.unit == unit, si_signal.name
        assert si_signal.scale == pytest.approx(raw_signal.scale * factor, rel=1e-11)
        assert raw_signal.minimum is not None and raw_signal.maximum is not None
        assert si_signal.minimum == pytest.approx(raw_signal.minimum * factor, rel=1e-11)
        assert si_signal.maximum == pytest.approx(raw_signal.maximum * factor, rel=1e-11)


def test_positions_velocities_torques_and_force_are_in_engineering_units() -> None:
    units = {(m.name, s.name): s.unit for m in SI.messages for s in m.signals}
    assert units["TPDO1_N1", "PositionActual"] == "mm"
    assert units["TPDO1_N1", "TorqueActual"] == "N*m"
    assert units["TPDO2_N2", "VelocityActual"] == "mm/s"
    assert units["RPDO2_N2", "TargetPosition"] == "mm"
    assert units["CTRL_STATUS", "CuttingForceEstimate"] == "N"
    assert not {unit for unit in units.values()} & {"inc", "inc/s", "permille", "kN"}


@pytest.mark.parametrize("kind", SDO_KINDS)
def test_sdo_frames_are_multiplexed_on_the_command_byte_within_the_raw_layout(
        kind: str) -> None:
    for axis in MACHINE.axes:
        name = f"{kind}_N{axis.node_id}"
        raw, si = RAW.get_message_by_name(name), SI.get_message_by_name(name)
        assert not raw.is_multiplexed() and si.is_multiplexed()
        command = si.get_signal_by_name("SdoCommand")
        assert command.is_multiplexer
        assert (command.start, command.length) == (0, 8)
        for signal in si.signals:
            assert signal.byte_order == "little_endian" and not signal.is_signed
            assert signal.start >= 0 and signal.start + signal.length <= 64
            raw_twin = next((s for s in raw.signals if s.name == signal.name), None)
            if raw_twin is not None:
                assert (signal.start, signal.length) == (raw_twin.start, raw_twin.length)


def _sdo(db: Database, kind: FunctionCode, data: str) -> dict[str, object]:
    decoded = db.decode_message(cob_id(kind, 1), bytes.fromhex(data))
    assert isinstance(decoded, dict)
    return {key: (str(value) if not isinstance(value, int | float) else value)
            for key, value in decoded.items()}


def test_sdo_frames_decode_to_what_the_command_specifier_says() -> None:
    assert _sdo(SI, FunctionCode.SDO_RX, "4000100000000000") == {
        "SdoCommand": "upload_request", "SdoIndex": "0x1000 Device type", "SdoSubIndex": 0}
    assert _sdo(SI, FunctionCode.SDO_TX, "4300100092010200") == {
        "SdoCommand": "upload_4_bytes", "SdoIndex": "0x1000 Device type", "SdoSubIndex": 0,
        "SdoData": 0x00020192}
    assert _sdo(SI, FunctionCode.SDO_RX, "2B17100064000000") == {
        "SdoCommand": "download_2_bytes", "SdoIndex": "0x1017 Producer heartbeat time",
        "SdoSubIndex": 0, "SdoData2": 100}
    assert _sdo(SI, FunctionCode.SDO_TX, "6017100000000000") == {
        "SdoCommand": "download_ok", "SdoIndex": "0x1017 Producer heartbeat time",
        "SdoSubIndex": 0}
    assert _sdo(SI, FunctionCode.SDO_TX, "80021A0241000406") == {
        "SdoCommand": "abort", "SdoIndex": "0x1A02 TPDO 3 mapping parameter", "SdoSubIndex": 2,
        "SdoAbortCode": SdoAbortCode.NOT_MAPPABLE.name.lower()}
    assert _sdo(SI, FunctionCode.SDO_TX, "4108100017000000") == {
        "SdoCommand": "upload_segmented", "SdoIndex": "0x1008 Manufacturer device name",
        "SdoSubIndex": 0, "SdoSize": 23}
    assert _sdo(SI, FunctionCode.SDO_RX, "40FF5F0000000000")["SdoIndex"] == 0x5FFF  # no such
    assert _sdo(SI, FunctionCode.SDO_TX, "0B42524F41434820") == {
        "SdoCommand": "upload_segment_last",
        "SdoSegmentData": int.from_bytes(b"BROACH ", "little")}


def test_sdo_index_names_are_the_objects_of_each_drive_products_eds() -> None:
    for axis in MACHINE.axes:
        assert axis.identity.product_code is not None
        eds = eds_path(axis.identity.product_code).read_text(encoding="utf-8")
        sections = {int(line[1:5], 16) for line in eds.splitlines()
                    if len(line) == 6 and line.startswith("[") and line.endswith("]")
                    and all(c in "0123456789ABCDEFabcdef" for c in line[1:5])}
        for kind in SDO_KINDS:
            choices = SI.get_message_by_name(f"{kind}_N{axis.node_id}").get_signal_by_name(
                "SdoIndex").choices
            assert choices is not None
            assert set(choices) == sections
            assert all(str(name).startswith(f"0x{index:04X} ") for index, name in choices.items())


@pytest.fixture(scope="module")
def bench_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The candump log of a short lockstep stroke (seed 1, STROKE_MM up and back)."""
    out = tmp_path_factory.mktemp("bench")
    result = run_bench(BenchOptions(seed=1, stroke_mm=STROKE_MM, out_dir=out))
    assert result.summary["faults"] == []
    return out / "can.log"


def test_a_bench_log_decodes_to_ram_position_in_mm_within_one_increment(
        bench_log: Path) -> None:
    mm_per_inc = MACHINE.axes[0].scaling.metres_per_increment * 1e3
    tpdo1 = cob_id(FunctionCode.TPDO1, 1)
    frames = [msg for msg in can.LogReader(bench_log) if msg.arbitration_id == tpdo1]
    assert len(frames) > 1000
    positions_mm: list[float] = []
    for msg in frames:
        si = SI.decode_message(tpdo1, bytes(msg.data), decode_choices=False)
        raw = RAW.decode_message(tpdo1, bytes(msg.data), decode_choices=False)
        assert isinstance(si, dict) and isinstance(raw, dict)
        position_mm, position_inc = si["PositionActual"], raw["PositionActual"]
        assert isinstance(position_mm, float) and isinstance(position_inc, int)
        assert abs(position_mm - position_inc * mm_per_inc) <= mm_per_inc
        positions_mm.append(position_mm)
    assert max(positions_mm) == pytest.approx(STROKE_MM, abs=0.5)  # the top of the stroke
    assert min(positions_mm) == pytest.approx(0.0, abs=0.5)  # homed to the bottom


def test_cantools_decode_shows_a_bench_log_in_mm(bench_log: Path) -> None:
    lines = [line for line in bench_log.read_text().splitlines() if " 181#" in line][-3:]
    result = subprocess.run([sys.executable, "-m", "cantools", "decode", str(SI_DBC_PATH)],
                            input="\n".join(lines) + "\n", capture_output=True, text=True,
                            check=False)
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("TPDO1_N1(") == 3
    assert " mm," in result.stdout and " N*m" in result.stdout
