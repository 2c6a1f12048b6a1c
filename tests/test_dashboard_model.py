"""The dashboard's model driven from recorded logs: every field it shows."""

from __future__ import annotations

import time
from pathlib import Path

import can
import numpy as np
import numpy.typing as npt
import pytest

from bus_observer.model import BusModel
from dbc import frame_bits_nominal, frame_bits_worst_case, load_contract, load_machine
from dbc.cia301 import SYNC_COB_ID, FunctionCode, NmtState, cob_id
from dbc.emcy import emcy_meaning, error_register_text
from drive_emulator.drive import ERROR_CODES
from rig.lockstep import BenchOptions, LockstepBench, run_bench
from rig.log_io import load_log
from tools.dashboard.command import ModelListener

MM_PER_INC = 5e-6
NM_PER_PERMILLE = 0.075
CONTROLLER_NODE_ID = load_machine().bus.controller_node_id
CTRL_STATUS_ID = cob_id(FunctionCode.TPDO1, CONTROLLER_NODE_ID)
CTRL_ASMPID_ID = cob_id(FunctionCode.TPDO2, CONTROLLER_NODE_ID)
TPDO1_1 = cob_id(FunctionCode.TPDO1, 1)
TPDO2_1 = cob_id(FunctionCode.TPDO2, 1)
TPDO3_1 = cob_id(FunctionCode.TPDO3, 1)
HEARTBEAT_1 = cob_id(FunctionCode.HEARTBEAT, 1)


class Collect(can.Listener):
    """Keeps every frame it is given."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dashboard") / "run"
    result = run_bench(BenchOptions(out_dir=out, stroke_mm=300))
    assert result.summary["faults"] == []
    return out


@pytest.fixture(scope="module")
def frames(run_dir: Path) -> list[can.Message]:
    return load_log(run_dir / "can.log")


@pytest.fixture(scope="module")
def trace(run_dir: Path) -> dict[str, npt.NDArray[np.float64]]:
    with np.load(run_dir / "trace.npz") as archive:
        return {name: archive[name] for name in archive.files}


@pytest.fixture(scope="module")
def cut_s(trace: dict[str, npt.NDArray[np.float64]]) -> float:
    """A SYNC time on the cutting plateau: 0.2 s after the force first reaches 95 % of its peak."""
    force = trace["cutting_force_n"]
    first = int(np.argmax(force >= 0.95 * force.max()))
    return float(trace["t_s"][int(np.searchsorted(trace["t_s"], trace["t_s"][first] + 0.2))])


def _row_at(trace: dict[str, npt.NDArray[np.float64]], t_s: float) -> int:
    """The trace row of the control cycle a frame at ``t_s`` belongs to (its SYNC at or before)."""
    index = int(np.searchsorted(trace["t_s"], t_s + 1e-9, side="right")) - 1
    assert 0 <= t_s - trace["t_s"][index] < 1e-3
    return index


def _between_rows(value: float, column: npt.NDArray[np.float64], row: int,
                  tolerance: float) -> bool:
    """Whether a value sampled at SYNC ``row`` lies between the plant states traced around it.

    The trace records the plant once per cycle after the controller's compute time, so a drive
    sample taken at SYNC falls between the previous row and this one.
    """
    low, high = sorted((float(column[row - 1]), float(column[row])))
    return low - tolerance <= value <= high + tolerance


def _last(frames: list[can.Message], frame_id: int, until_s: float) -> can.Message:
    return [f for f in frames if f.arbitration_id == frame_id and f.timestamp <= until_s][-1]


def test_drive_fields_in_si_from_the_log(frames: list[can.Message],
                                         trace: dict[str, npt.NDArray[np.float64]],
                                         cut_s: float) -> None:
    model = BusModel()
    model.feed_all(f for f in frames if f.timestamp <= cut_s)
    drive = model.snapshot().drive(1)
    row = _row_at(trace, cut_s)
    assert drive.present and drive.axis == "main"
    assert drive.nmt == "operational"
    assert drive.state == "operation enabled"
    assert drive.mode == "CST"
    assert drive.statusword is not None and drive.statusword & 0x6F == 0x27
    assert drive.position_mm == pytest.approx(trace["position_mm"][row], abs=1e-9)
    assert drive.torque_nm is not None
    assert _between_rows(drive.torque_nm, trace["motor_torque_nm"], row, NM_PER_PERMILLE / 2)
    tpdo2 = _last(frames, TPDO2_1, cut_s)
    speed_mm_s = trace["motor_speed_rad_s"] * 25 / 5 / (2 * np.pi)  # 5 mm of ram per rev
    assert drive.velocity_mm_s is not None
    assert _between_rows(drive.velocity_mm_s, speed_mm_s, _row_at(trace, tpdo2.timestamp),
                         MM_PER_INC)
    assert drive.velocity_mm_s == pytest.approx(100.0, abs=5.0)
    assert drive.following_error_mm == 0.0  # CST: the drive has no position loop
    assert drive.i2t_pct is not None and 0 <= drive.i2t_pct <= 100
    assert drive.error_code == 0
    assert drive.inputs == ()  # no limit or home switch mid-stroke
    assert drive.emcy_history == () and drive.last_emcy is None
    assert drive.age_s == 0.0
    lift = model.snapshot().drive(2)
    assert not lift.present and lift.state is None and lift.nmt is None


def test_machine_fields_from_the_log(frames: list[can.Message],
                                     trace: dict[str, npt.NDArray[np.float64]],
                                     cut_s: float) -> None:
    model = BusModel()
    model.feed_all(f for f in frames if f.timestamp <= cut_s)
    machine = model.snapshot().machine
    assert (machine.step, machine.step_name) == (5, "cut")
    assert machine.cycle_count == 0
    status = _last(frames, CTRL_STATUS_ID, cut_s)
    at_status = _row_at(trace, status.timestamp)
    assert machine.tracking_error_mm == pytest.approx(trace["error_mm"][at_status], abs=1e-4)
    assert machine.force_kn is not None and 50.0 < machine.force_kn < 90.0
    asmpid = _last(frames, CTRL_ASMPID_ID, cut_s)
    at_asmpid = _row_at(trace, asmpid.timestamp)
    signals = {s.name: s for s in load_contract().db.get_message_by_name("CTRL_ASMPID").signals}
    for field, column, signal in (("kp", "kp", "GainKP"), ("ki", "ki", "GainKI"),
                                  ("kd", "kd", "GainKD"), ("sliding_surface_mm_s", "s_mm_s",
                                                           "SlidingSurface")):
        half_bit = signals[signal].scale / 2 * (1 + 1e-9)  # the encoding's rounding, no more
        assert getattr(machine, field) == pytest.approx(trace[column][at_asmpid], abs=half_bit)
    assert machine.controller_nmt == NmtState.OPERATIONAL


def test_bus_rates_load_and_sync_from_the_log(frames: list[can.Message]) -> None:
    model = BusModel()
    model.feed_all(frames)
    snapshot = model.snapshot()
    bus = snapshot.bus
    assert bus.frames_total == len(frames)
    assert snapshot.row("SYNC").frames_per_s == pytest.approx(1000.0, rel=0.01)
    assert snapshot.row("TPDO1_N1").frames_per_s == pytest.approx(1000.0, rel=0.01)
    assert snapshot.row("RPDO1_N1").frames_per_s == pytest.approx(1000.0, rel=0.01)
    assert snapshot.row("TPDO2_N1").frames_per_s == pytest.approx(100.0, rel=0.02)
    assert snapshot.row("CTRL_STATUS").frames_per_s == pytest.approx(100.0, rel=0.02)
    assert snapshot.row("TPDO1_N1").expected_per_s == 1000.0
    assert snapshot.row("TPDO1_N2").total == 0  # no lift drive on this bench
    # the load of the last complete window, from its frames' DLCs
    start_s = model._window_start_s - model.window_s
    window = [f for f in frames if start_s <= f.timestamp < model._window_start_s]
    worst_bits = sum(frame_bits_worst_case(f.dlc) for f in window)
    nominal_bits = sum(frame_bits_nominal(f.dlc) for f in window)
    assert bus.load_worst_pct == pytest.approx(worst_bits / 1e6 * 100, rel=0.01)
    assert bus.load_nominal_pct == pytest.approx(nominal_bits / 1e6 * 100, rel=0.01)
    assert 25.0 < bus.load_worst_pct < 60.0
    assert bus.sync.count == sum(f.arbitration_id == SYNC_COB_ID for f in frames)
    assert bus.sync.mean_period_us == pytest.approx(1000.0, abs=0.01)
    assert bus.sync.jitter_max_us == pytest.approx(0.0, abs=0.01)  # lockstep: exact periods
    assert bus.sync.gaps == 0
    assert (bus.missing, bus.late, bus.error_frames, bus.malformed) == (0, 0, 0, 0)


def test_trends_cover_the_last_seconds(frames: list[can.Message], cut_s: float) -> None:
    model = BusModel(trend_s=2.0)
    model.feed_all(f for f in frames if f.timestamp <= cut_s)
    trends = model.snapshot().trends
    for points, per_s in ((trends.tracking_error_mm, 100), (trends.force_kn, 100),
                          (trends.speed_mm_s, 100)):
        assert len(points) == pytest.approx(2.0 * per_s, abs=2)
        assert all(cut_s - 2.0 <= t <= cut_s + 1e-3 for t, _ in points)
    assert max(v for _, v in trends.speed_mm_s) == pytest.approx(100.0, abs=5.0)
    assert max(v for _, v in trends.force_kn) > 50.0


def _copy(msg: can.Message, **changes: object) -> can.Message:
    fields: dict[str, object] = {
        "timestamp": msg.timestamp, "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id, "dlc": msg.dlc, "data": bytes(msg.data)}
    fields.update(changes)
    return can.Message(check=False, **fields)  # type: ignore[arg-type]


def test_missing_late_duplicate_malformed_and_error_frames_are_counted(
        frames: list[can.Message], cut_s: float) -> None:
    part = [f for f in frames if cut_s - 1.0 <= f.timestamp < cut_s]
    tpdo1 = [i for i, f in enumerate(part) if f.arbitration_id == TPDO1_1]
    dropped = {tpdo1[10], tpdo1[20], tpdo1[30]}
    late_from = tpdo1[40]  # TPDO1 of one SYNC comes after the next SYNC
    doubled = tpdo1[60]
    edited: list[can.Message] = []
    held: can.Message | None = None
    for i, msg in enumerate(part):
        if i in dropped:
            continue
        if i == late_from:
            held = msg
            continue
        edited.append(msg)
        if held is not None and msg.arbitration_id == SYNC_COB_ID:
            edited.append(held)
            held = None
        if i == doubled:
            edited.append(msg)
    t = part[-1].timestamp
    edited += [
        can.Message(timestamp=t, arbitration_id=TPDO1_1, is_extended_id=False, data=b"\x01\x02"),
        can.Message(timestamp=t, is_error_frame=True),
        can.Message(timestamp=t, arbitration_id=0x123, is_extended_id=False, data=b"\x00"),
        can.Message(timestamp=t, arbitration_id=0x1ABCDEF, is_extended_id=True, data=b""),
    ]
    model = BusModel()
    model.feed_all(edited)
    snapshot = model.snapshot()
    row = snapshot.row("TPDO1_N1")
    assert (row.missing, row.late, row.duplicates, row.malformed) == (3, 1, 1, 1)
    bus = snapshot.bus
    assert (bus.missing, bus.late, bus.error_frames, bus.malformed) == (3, 1, 1, 1)
    unknown = [r for r in bus.rows if r.name == "?"]
    assert {r.frame_id for r in unknown} == {0x123, 0x1ABCDEF | 1 << 31}


def test_missing_slow_frames_and_a_silent_node(frames: list[can.Message], cut_s: float) -> None:
    part = [f for f in frames if cut_s - 1.0 <= f.timestamp < cut_s + 1.0]
    tpdo2 = [f for f in part if f.arbitration_id == TPDO2_1]
    model = BusModel()
    model.feed_all(f for f in part if f is not tpdo2[50])
    assert model.snapshot().row("TPDO2_N1").missing == 1
    heartbeats = [f for f in part if f.arbitration_id == HEARTBEAT_1]
    model = BusModel()
    model.feed_all(f for f in part if f is not heartbeats[5])
    assert model.snapshot().row("HEARTBEAT_N1").missing == 1
    # a node that stops talking: everything it owes becomes missing
    model = BusModel()
    model.feed_all(f for f in part
                   if f.timestamp < cut_s or f.arbitration_id not in (TPDO1_1, TPDO2_1))
    snapshot = model.snapshot()
    assert snapshot.row("TPDO1_N1").missing == pytest.approx(1000, abs=2)
    assert snapshot.row("TPDO2_N1").missing == pytest.approx(100, abs=1)


def test_a_node_reset_restarts_what_is_expected(frames: list[can.Message], cut_s: float) -> None:
    part = [f for f in frames if cut_s - 1.0 <= f.timestamp < cut_s]
    t = part[-1].timestamp
    after = [_copy(f, timestamp=f.timestamp + 1.0) for f in part
             if f.arbitration_id not in (TPDO1_1, TPDO2_1, TPDO3_1, HEARTBEAT_1)]
    boot = can.Message(timestamp=t + 0.0005, arbitration_id=HEARTBEAT_1, is_extended_id=False,
                       data=bytes([NmtState.INITIALISING]))
    model = BusModel()
    model.feed_all([*part, boot, *after])
    snapshot = model.snapshot()
    assert snapshot.drive(1).nmt == "boot-up"
    assert snapshot.row("TPDO1_N1").missing == 0  # a booting drive owes no PDOs


def test_emcy_of_a_fault_is_decoded_with_its_history() -> None:
    bench = LockstepBench(BenchOptions(stroke_mm=300))
    collect = Collect()
    try:
        for _ in range(1500):
            bench.step([collect])
        assert bench.drive is not None
        bench.drive.fault(0x8611, "injected by the test")
        for _ in range(300):
            bench.step([collect])
    finally:
        bench.close()
    model = BusModel()
    model.feed_all(collect.frames)
    # a later reset of the error, as a drive sends it
    last_s = collect.frames[-1].timestamp
    model.feed(can.Message(timestamp=last_s, arbitration_id=cob_id(FunctionCode.EMCY, 1),
                           is_extended_id=False, data=bytes(8)))
    drive = model.snapshot().drive(1)
    assert drive.state == "fault"
    assert drive.error_code == 0x8611
    assert drive.emcy_count == 2
    assert drive.last_emcy is not None and drive.last_emcy.code == 0
    assert drive.last_emcy.meaning == "error reset or no error"
    fault = drive.emcy_history[1]
    assert (fault.code, fault.meaning, fault.node_id) == (0x8611, "following error", 1)
    assert fault.time_s == pytest.approx(1.5, abs=1e-3)  # raised after cycle 1500
    assert error_register_text(fault.register) == "generic, profile"
    assert model.snapshot().machine.step_name == "fault"


def test_emcy_meanings_cover_the_drive_and_the_standard_classes() -> None:
    for code in ERROR_CODES:
        assert not emcy_meaning(code).startswith("unknown"), hex(code)
    assert emcy_meaning(0x8611) == "following error"
    assert emcy_meaning(0x2310) == "continuous over-current (I²t)"
    assert emcy_meaning(0x8F42) == "monitoring (0x8F42)"
    assert emcy_meaning(0x3215) == "DC link over-voltage (0x3215)"
    assert emcy_meaning(0xFF7A) == "device specific (0xFF7A)"
    assert error_register_text(0) == "none"


def test_model_cost_per_frame_keeps_up_with_1khz(frames: list[can.Message]) -> None:
    listener = ModelListener(BusModel())
    best_ns = float("inf")
    for _ in range(3):
        listener.model = BusModel()
        started = time.perf_counter_ns()
        for msg in frames:
            listener.on_message_received(msg)
        best_ns = min(best_ns, (time.perf_counter_ns() - started) / len(frames))
    print(f"dashboard model: {best_ns / 1e3:.2f} µs per frame")
    # 1 kHz with two drives is about 5 frames per ms: 20 µs per frame would use 10 % of a core
    assert best_ns < 20_000
    assert listener.model.frames_total == len(frames)


def test_the_model_uses_the_contract_given() -> None:
    contract = load_contract()
    model = BusModel(contract, bitrate_bit_s=500_000)
    model.feed(can.Message(timestamp=0.0, arbitration_id=SYNC_COB_ID, is_extended_id=False))
    model.feed(can.Message(timestamp=0.0015, arbitration_id=SYNC_COB_ID, is_extended_id=False))
    snapshot = model.snapshot()
    assert snapshot.bus.bitrate_bit_s == 500_000
    assert snapshot.bus.sync.gaps == 1  # one period of 1.5 ms
    model.feed(can.Message(timestamp=1.5, arbitration_id=SYNC_COB_ID, is_extended_id=False))
    assert model.snapshot().bus.load_worst_pct == pytest.approx(100 * 2 * 55 / 1.0 / 500_000)
    silent = model.snapshot(now_s=5.0)
    assert silent.bus.frames_per_s == 0.0 and silent.bus.load_worst_pct == 0.0


def test_the_lift_drive_has_its_own_scaling() -> None:
    model = BusModel()
    frame = can.Message(timestamp=0.0, arbitration_id=cob_id(FunctionCode.TPDO1, 2),
                        is_extended_id=False,
                        data=(0x0633).to_bytes(2, "little") + (-50_000).to_bytes(4, "little",
                        signed=True) + (-500).to_bytes(2, "little", signed=True))
    model.feed(frame)
    model.feed(can.Message(timestamp=0.0, arbitration_id=cob_id(FunctionCode.HEARTBEAT, 2),
                           is_extended_id=False, data=bytes([NmtState.PRE_OPERATIONAL])))
    model.feed(can.Message(timestamp=0.0, arbitration_id=cob_id(FunctionCode.TPDO2, 2),
                           is_extended_id=False,
                           data=(1_000_000).to_bytes(4, "little") + (0x5).to_bytes(4, "little")))
    lift = model.snapshot().drive(2)
    assert lift.axis == "lift" and lift.nmt == "pre-operational"
    assert lift.state == "switched on"
    assert lift.position_mm == pytest.approx(-1.0)  # 2e-8 m per inc
    assert lift.torque_nm == pytest.approx(-11.0)  # 22 N·m rated
    assert lift.velocity_mm_s == pytest.approx(20.0)
    assert lift.inputs == ("-limit", "home")
    assert not model.snapshot().drive(1).present
