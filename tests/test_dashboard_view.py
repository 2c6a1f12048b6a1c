"""The dashboard's screen: fits 80×24, grows with the terminal, says when the bus is silent."""

from __future__ import annotations

import dataclasses
import io
import time
from pathlib import Path

import can
import pytest
from rich.console import Console

from bus_observer.model import BusModel
from bus_observer.views import Snapshot
from dbc import load_machine
from dbc.cia301 import SYNC_COB_ID, FunctionCode, NmtState, cob_id
from tools.dashboard.command import LogFeeder, ModelListener
from tools.dashboard.view import SPARK, render, spark_chart, sparkline

CONTROLLER_NODE_ID = load_machine().bus.controller_node_id
CTRL_STATUS_ID = cob_id(FunctionCode.TPDO1, CONTROLLER_NODE_ID)
CTRL_ASMPID_ID = cob_id(FunctionCode.TPDO2, CONTROLLER_NODE_ID)
OPERATIONAL_BEAT = bytes([NmtState.OPERATIONAL])


def _frame(t: float, frame_id: int, data: bytes) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=frame_id, is_extended_id=False, data=data)


@pytest.fixture(scope="module")
def snapshot() -> Snapshot:
    """Two seconds of a synthetic bus: SYNC, TPDO1/2/3, status, ASMPID, heartbeats, an EMCY."""
    model = BusModel()
    for cycle in range(2000):
        t = cycle / 1000
        model.feed(_frame(t, SYNC_COB_ID, b""))
        position_inc = 20_000 * cycle
        model.feed(_frame(t, cob_id(FunctionCode.TPDO1, 1), (0x1237).to_bytes(2, "little")
                          + position_inc.to_bytes(4, "little", signed=True)
                          + (800).to_bytes(2, "little", signed=True)))
        model.feed(_frame(t, cob_id(FunctionCode.RPDO1, 1), bytes(4)))
        if cycle % 10 == 0:
            model.feed(_frame(t, cob_id(FunctionCode.TPDO2, 1),
                              (20_000_000).to_bytes(4, "little") + bytes(4)))
            model.feed(_frame(t, CTRL_STATUS_ID, bytes([5, 0, 0]) + (120).to_bytes(2, "little")
                              + (7500).to_bytes(2, "little") + b"\x07"))
        if cycle % 20 == 0:
            # raw: s 0.01 mm/s, KP 0.02, KI 2, KD 5e-6 per bit
            model.feed(_frame(t, CTRL_ASMPID_ID, (12).to_bytes(2, "little", signed=True)
                              + (4650).to_bytes(2, "little") + (465).to_bytes(2, "little")
                              + (11600).to_bytes(2, "little")))
        if cycle % 100 == 0:
            model.feed(_frame(t, cob_id(FunctionCode.TPDO3, 1),
                              bytes(2) + (40).to_bytes(4, "little") + b"\x0a\x0c"))
            model.feed(_frame(t, cob_id(FunctionCode.HEARTBEAT, 1), OPERATIONAL_BEAT))
            model.feed(_frame(t, cob_id(FunctionCode.HEARTBEAT, CONTROLLER_NODE_ID),
                              OPERATIONAL_BEAT))
    model.feed(_frame(1.9995, cob_id(FunctionCode.EMCY, 1),
                      (0x8611).to_bytes(2, "little") + b"\x21" + bytes(5)))
    return model.snapshot()


def _screen(snapshot: Snapshot, width: int, height: int, silent_s: float | None = 0.1,
            lost: int | None = None, finished: bool = False,
            source: str = "unixcan:bench") -> list[str]:
    console = Console(width=width, height=height, file=io.StringIO(), record=True,
                      color_system=None)
    console.print(render(snapshot, width, height, source, silent_s, lost=lost,
                         finished=finished))
    return console.export_text().splitlines()


def _busy(snapshot: Snapshot) -> Snapshot:
    """The snapshot with counters and timings of many digits, as a long troubled run has."""
    bus = snapshot.bus
    sync = dataclasses.replace(bus.sync, jitter_p99_us=1234.0, jitter_max_us=34567.0,
                               gaps=12345)
    busy_bus = dataclasses.replace(bus, sync=sync, frames_total=123_456_789,
                                   frames_per_s=12345.0, missing=123_456, late=12_345,
                                   error_frames=1234, malformed=123, load_worst_pct=100.0,
                                   load_nominal_pct=100.0)
    machine = dataclasses.replace(snapshot.machine, cycle_count=12345,
                                  controller_timing=(1234, 34567, 12345, 6789),
                                  flags=("homed", "clamped", "drives enabled", "warning"),
                                  force_kn=-123.45, tracking_error_mm=-1.2345)
    main = dataclasses.replace(snapshot.drives[0], inputs=("home", "clamp"),
                               outputs=("brake", "clamp valve"), i2t_pct=100,
                               position_mm=-1235.0, velocity_mm_s=-200.0, torque_nm=-215.0,
                               following_error_mm=-1.2345)
    return dataclasses.replace(snapshot, bus=busy_bus, machine=machine,
                               drives=(main, *snapshot.drives[1:]))


@pytest.mark.parametrize(("width", "height"), [(80, 24), (100, 30), (140, 45)])
def test_the_screen_fits_and_shows_every_part(snapshot: Snapshot, width: int,
                                              height: int) -> None:
    lines = _screen(snapshot, width, height)
    assert len(lines) <= height
    assert max(len(line) for line in lines) <= width
    text = "\n".join(lines)
    for expected in ("node 1 · main", "node 2 · lift", "absent: no frame from this node",
                     "NMT operational", "CST", "operation enabled", "pos    199.900 mm",
                     "vel   100.0 mm/s", "trq   60.00 N·m", "f.err 0.0002 mm", "I²t 12 %",
                     "EMCY 8611h following error", "step 5 cut", "force 75.00 kN",
                     "track 0.0120 mm", "KP 93.00 KI 930 KD 0.05800", "s 0.12 mm/s",
                     "flags homed clamped", "load ", "% worst",
                     "SYNC 1000.0 µs", "missing 0 · late 0", "err frames 0",
                     "track err", "force", "speed", "· live"):
        assert expected in text, f"{expected!r} not on the {width}x{height} screen:\n{text}"
    assert any(ch in text for ch in SPARK)


def test_more_rows_show_more_ids_and_a_wide_terminal_a_table(snapshot: Snapshot) -> None:
    small = "\n".join(_screen(snapshot, 80, 24))
    wide = "\n".join(_screen(snapshot, 140, 45))
    assert "080 SYNC" in small and "181 TPDO1_N1" in small
    assert "381 TPDO3_N1" in small and "… 3 more IDs" in small  # the last cell counts the rest
    assert "frames by COB-ID" in wide and "not seen" in wide  # the lift's PDOs
    assert "HEARTBEAT_CTRL" in wide


def test_at_80x24_no_field_is_cut_even_with_long_numbers(snapshot: Snapshot) -> None:
    lines = _screen(_busy(snapshot), 80, 24, lost=23_456)
    print("\n".join(lines))
    assert len(lines) <= 24 and max(len(line) for line in lines) <= 80
    panels = [line for line in lines if line.startswith(("│", "╭"))]
    assert len(panels) == 16  # two rows of panels: a top border and seven lines each
    for line in panels:
        assert "…" not in line, f"cut: {line!r}"
    text = "\n".join(lines)
    for whole in ("1 Mbit/s · lost 23456", "jitter p99 1234 µs · max 34567 µs",
                  "SYNC gaps 12345", "missing 123456 · late 12345",
                  "err frames 1234 · malformed 123", "12345 frames/s · total 123456789",
                  "load 100.0 % worst · 100.0 % nominal", "ctrl p99 1234 µs · max 34567 µs",
                  "overruns 12345 · TPDO missed 6789", "flags homed clamped enabled warning",
                  "step 5 cut · cycles 12345", "force -123.45 kN · track -1.2345 mm",
                  "DI home clamp · DO brake clamp valve", "operation enabled · I²t 100 %",
                  "pos  -1235.000 mm  vel  -200.0 mm/s", "trq -215.00 N·m  f.err -1.2345 mm",
                  "080 SYNC"):
        assert whole in text, f"{whole!r} not whole on the 80x24 screen:\n{text}"


def test_a_long_source_is_cut_and_the_state_is_not(snapshot: Snapshot) -> None:
    source = "/tmp/pytest-of-someone/pytest-123/test_replay0/runs/bench-20261217-101500/can.log"
    top = _screen(snapshot, 80, 24, silent_s=None, finished=True, source=source)[0]
    assert len(top) <= 80
    assert top.startswith("broach dashboard …") and "can.log · 6561 frames" in top
    assert top.endswith("replay finished · q quits")


def test_a_taller_terminal_shows_every_id_and_taller_trends(snapshot: Snapshot) -> None:
    small, tall = _screen(snapshot, 80, 24), _screen(snapshot, 80, 50)
    assert len(tall) > len(small) + 20  # the rows are used
    tall_text = "\n".join(tall)
    assert "frames by COB-ID" in tall_text and "HEARTBEAT_CTRL" in tall_text
    assert "not seen" in tall_text and "more IDs" not in tall_text
    assert "more IDs" in "\n".join(small)
    chart_rows = len(tall) - len(small)
    assert chart_rows > 0
    track = next(i for i, line in enumerate(tall) if line.startswith("track err"))
    force = next(i for i, line in enumerate(tall) if line.startswith("force "))
    assert force - track > 1  # each trend is a chart several rows tall


def test_a_finished_replay_says_so_instead_of_bus_silent(snapshot: Snapshot) -> None:
    text = "\n".join(_screen(snapshot, 80, 24, silent_s=None, finished=True))
    assert "· replay finished ·" in text
    assert "BUS SILENT" not in text and "· live" not in text
    assert "step 5 cut" in text and "3280 frames/s" in text


def _write_log(path: Path) -> int:
    logger = can.Logger(path)
    count = 0
    for cycle in range(3000):
        logger.on_message_received(_frame(cycle / 1000, SYNC_COB_ID, b""))
        logger.on_message_received(_frame(
            cycle / 1000, cob_id(FunctionCode.TPDO1, 1),
            (0x1237).to_bytes(2, "little") + (20 * cycle).to_bytes(4, "little") + bytes(2)))
        count += 2
    logger.stop()
    return count


@pytest.mark.parametrize("finished", [True, False])
def test_after_a_replay_the_last_values_stay(tmp_path: Path, finished: bool) -> None:
    log = tmp_path / "short.log"
    frames = _write_log(log)
    listener = ModelListener(BusModel())
    feeder = LogFeeder(log, listener, realtime=False)
    feeder.run()  # in this thread: the whole log, then its end
    assert listener.finished
    listener.finished = finished  # False: what a live bus gone quiet looks like
    assert listener.last_rx_monotonic_s is not None
    listener.last_rx_monotonic_s = time.monotonic() - 10.0  # ten seconds after the last frame
    view, silence = listener.snapshot()
    text = "\n".join(_screen(view, 80, 24, silent_s=silence, finished=listener.finished))
    assert view.bus.frames_total == frames
    if finished:
        assert silence is None
        assert view.bus.frames_per_s == pytest.approx(2000.0, rel=0.05)
        assert "replay finished" in text and "BUS SILENT" not in text
        assert "2000 frames/s" in text
    else:
        assert silence is not None and silence >= 10.0
        assert view.bus.frames_per_s == 0.0
        assert "BUS SILENT: no frame for 10.0 s" in text


def test_silence_and_losses_are_said_plainly(snapshot: Snapshot) -> None:
    silent = "\n".join(_screen(snapshot, 80, 24, silent_s=3.2, lost=7))
    assert "BUS SILENT: no frame for 3.2 s" in silent
    assert "lost 7" in silent
    empty = "\n".join(_screen(BusModel().snapshot(), 80, 24, silent_s=None))
    assert "BUS SILENT: no frame received yet" in empty
    assert "CiA 402 state" not in empty  # drives without frames are "absent"


def test_sparkline_scales_bins_and_leaves_gaps() -> None:
    points = [(0.0, 0.0), (0.5, 1.0), (0.9, -1.0)]
    line = sparkline(points, 10, 0.0, 1.0)
    assert len(line) == 10
    assert line[0] == SPARK[4] and line[5] == SPARK[-1] and line[9] == SPARK[0]
    assert line[1:5] == "    "
    assert sparkline([], 5, 0.0, 1.0) == "     "
    assert sparkline([(0.5, 2.0)], 3, 0.0, 1.0) == f" {SPARK[0]} "


def test_a_tall_chart_stacks_blocks_and_matches_the_line() -> None:
    points = [(0.0, 0.0), (0.5, 1.0), (0.9, 0.5)]
    rows = spark_chart(points, 10, 3, 0.0, 1.0)
    assert len(rows) == 3 and all(len(row) == 10 for row in rows)
    assert [row[5] for row in rows] == [SPARK[-1]] * 3  # the maximum fills the column
    assert [row[0] for row in rows] == [" ", " ", SPARK[0]]  # the minimum: the bottom eighth
    assert rows[2][9] == SPARK[-1] and rows[0][9] == " "  # half way: the bottom rows
    assert all(row[1:5] == "    " for row in rows)  # no points, no blocks
    assert spark_chart(points, 10, 1, 0.0, 1.0) == [sparkline(points, 10, 0.0, 1.0)]
