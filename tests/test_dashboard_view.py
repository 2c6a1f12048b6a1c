"""The dashboard's screen: fits 80×24, grows with the terminal, says when the bus is silent."""

from __future__ import annotations

import io

import can
import pytest
from rich.console import Console

from dbc import load_machine
from dbc.cia301 import SYNC_COB_ID, FunctionCode, NmtState, cob_id
from tools.dashboard_model import BusModel
from tools.dashboard_types import Snapshot
from tools.dashboard_view import SPARK, render, sparkline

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
            model.feed(_frame(t, CTRL_ASMPID_ID, (12).to_bytes(2, "little", signed=True)
                              + (9300).to_bytes(2, "little") + (9300).to_bytes(2, "little")
                              + (580).to_bytes(2, "little")))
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
            lost: int | None = None) -> list[str]:
    console = Console(width=width, height=height, file=io.StringIO(), record=True,
                      color_system=None)
    console.print(render(snapshot, width, height, "unixcan:bench", silent_s, lost=lost))
    return console.export_text().splitlines()


@pytest.mark.parametrize(("width", "height"), [(80, 24), (100, 30), (140, 45)])
def test_the_screen_fits_and_shows_every_part(snapshot: Snapshot, width: int,
                                              height: int) -> None:
    lines = _screen(snapshot, width, height)
    assert len(lines) <= height
    assert max(len(line) for line in lines) <= width
    text = "\n".join(lines)
    for expected in ("node 1 · main", "node 2 · lift", "absent: no frame from this node",
                     "NMT operational", "CST", "operation enabled", "pos    199.900 mm",
                     "vel   100.0 mm/s", "trq   60.00 N·m", "f.err 0.0002 mm", "I²t  12 %",
                     "EMCY 8611h following error", "step 5 cut", "force  75.00 kN",
                     "track 0.0120 mm", "KP 93.00 KI 930.0 KD 0.0580", "s 0.12 mm/s",
                     "flags homed clamped", "load ", "% worst",
                     "SYNC 1000.0µs", "missing 0 · late 0", "err frames 0",
                     "track err", "force", "speed", "· live"):
        assert expected in text, f"{expected!r} not on the {width}x{height} screen:\n{text}"
    assert any(ch in text for ch in SPARK)


def test_more_rows_show_more_ids_and_a_wide_terminal_a_table(snapshot: Snapshot) -> None:
    small = "\n".join(_screen(snapshot, 80, 24))
    wide = "\n".join(_screen(snapshot, 140, 45))
    assert "080 SYNC" in small and "181 TPDO1_N1" in small
    assert "frames by COB-ID" in wide and "not seen" in wide  # the lift's PDOs
    assert "HEARTBEAT_CTRL" in wide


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
