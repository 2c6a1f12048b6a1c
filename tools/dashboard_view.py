"""The dashboard's screen: rich renderables built from a :class:`Snapshot`, sized to the terminal.

At 80×24 a two-axis machine fits: a header line, one panel per drive (two a row), the machine
and the bus panels, three trend lines and a compact list of the COB-IDs. More rows show more
COB-IDs (and a third axis's row); 120 columns and more put a full per-ID table beside the
panels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rich import box
from rich.console import Console, ConsoleOptions, Group, RenderableType, RenderResult
from rich.panel import Panel
from rich.segment import Segment
from rich.table import Table
from rich.text import Text

from tools.dashboard_types import BusView, DriveView, FrameRow, MachineView, Snapshot, Trends

SPARK = "▁▂▃▄▅▆▇█"
SILENT_AFTER_S = 1.0
WIDE_TABLE_COLUMNS = 136
TABLE_WIDTH = 56
PANEL_PADDING = (0, 1)
PANEL_ROWS_DRIVE = 9
PANEL_ROWS_MACHINE = 7


def _num(value: float | None, fmt: str, unit: str = "") -> str:
    if value is None:
        return "—"
    return f"{value:{fmt}}{' ' + unit if unit else ''}"


def _line(text: str, style: str = "") -> Text:
    return Text(text, style=style, no_wrap=True, overflow="ellipsis")


def sparkline(points: Sequence[tuple[float, float]], width: int, start_s: float,
              end_s: float) -> str:
    """Unicode sparkline of (t, value) points over [start_s, end_s], one char per time bin.

    Each bin shows its value of largest magnitude, scaled between the minimum and maximum
    shown; bins without points are blank.
    """
    if width <= 0:
        return ""
    if not points:
        return " " * width
    data = np.asarray(points, dtype=float)
    span_s = max(end_s - start_s, 1e-9)
    index = np.floor((data[:, 0] - start_s) / span_s * width).astype(int)
    inside = (index >= 0) & (index < width)
    index, values = index[inside], data[inside, 1]
    if index.size == 0:
        return " " * width
    order = np.lexsort((np.abs(values), index))  # by bin, then by magnitude
    index, values = index[order], values[order]
    last = np.r_[index[1:] != index[:-1], True]  # the largest magnitude closes each bin
    bins, peaks = index[last], values[last]
    low, high = float(peaks.min()), float(peaks.max())
    levels = np.zeros(bins.size, dtype=int) if high <= low else np.rint(
        (peaks - low) * ((len(SPARK) - 1) / (high - low))).astype(int)
    chars = [" "] * width
    for position, level in zip(bins.tolist(), levels.tolist(), strict=True):
        chars[position] = SPARK[level]
    return "".join(chars)


class SideBySide:
    """Renderables next to each other at fixed widths, each rendered once (no measuring)."""

    def __init__(self, parts: Sequence[tuple[RenderableType, int]], gap: int = 0) -> None:
        self.parts = parts
        self.gap = gap

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        """Render every part at its width, then yield them line by line."""
        columns = [console.render_lines(part, options.update(width=width, height=None))
                   for part, width in self.parts]
        rows = max(len(lines) for lines in columns)
        blank = [Segment(" " * self.gap)] if self.gap else []
        for row in range(rows):
            for number, (lines, (_, width)) in enumerate(zip(columns, self.parts, strict=True)):
                if number:
                    yield from blank
                yield from lines[row] if row < len(lines) else [Segment(" " * width)]
            yield Segment.line()


def _state_style(state: str | None) -> str:
    if state is None:
        return "dim"
    if "fault" in state:
        return "bold red"
    if state == "operation enabled":
        return "bold green"
    if state == "quick stop active":
        return "bold yellow"
    return "yellow"


def drive_panel(d: DriveView) -> Panel:
    """One drive: NMT, CiA 402 state and mode, SI values, I²t, inputs, EMCY."""
    title = f"node {d.node_id} · {d.axis}"
    if not d.present:
        body: RenderableType = Group(_line("absent: no frame from this node", "dim"))
        return Panel(body, title=title, box=box.ROUNDED, height=PANEL_ROWS_DRIVE,
                 padding=PANEL_PADDING)
    mode = d.mode or "—"
    sw = "—" if d.statusword is None else f"{d.statusword:04X}h"
    emcy = d.last_emcy
    if emcy is None:
        last = _line("EMCY none", "dim")
    else:
        style = "dim" if emcy.code == 0 else "bold red"
        last = _line(f"EMCY {emcy.code:04X}h {emcy.meaning}", style)
    history = " ".join(f"{e.code:04X}h" for e in d.emcy_history[1:]) or "—"
    lines = [
        _line(f"NMT {d.nmt or '—'} · {mode} · SW {sw}"),
        _line(d.state or "CiA 402 state —", _state_style(d.state)),
        _line(f"pos {_num(d.position_mm, '10.3f', 'mm')}  vel {_num(d.velocity_mm_s, '7.1f')}"
              " mm/s"),
        _line(f"trq {_num(d.torque_nm, '7.2f', 'N·m')}  f.err {_num(d.following_error_mm, '.4f')}"
              " mm"),
        _line(f"I²t {_num(d.i2t_pct, '3d', '%')}  in {' '.join(d.inputs) or '—'}"
              + (f"  out {' '.join(d.outputs)}" if d.outputs else "")),
        last,
        _line(f"history ({d.emcy_count}) {history}", "dim" if d.emcy_count == 0 else ""),
    ]
    return Panel(Group(*lines), title=title, box=box.ROUNDED, height=PANEL_ROWS_DRIVE,
                 padding=PANEL_PADDING)


def machine_panel(m: MachineView) -> Panel:
    """Cycle step and count, force estimate, tracking error, ASMPID internals."""
    step = "—" if m.step is None else f"{m.step} {m.step_name}"
    timing = m.controller_timing
    timing_text = ("ctrl timing —" if timing is None else
                   f"ctrl p99 {timing[0]}µs max {timing[1]}µs ovr {timing[2]} miss {timing[3]}")
    lines = [
        _line(f"step {step} · cycles {_num(m.cycle_count, 'd')}",
              "bold red" if m.step_name == "fault" else ""),
        _line(f"force {_num(m.force_kn, '6.2f', 'kN')} · track {_num(m.tracking_error_mm, '.4f')}"
              " mm"),
        _line(f"ASMPID KP {_num(m.kp, '.2f')} KI {_num(m.ki, '.1f')} KD {_num(m.kd, '.4f')}"),
        _line(f"s {_num(m.sliding_surface_mm_s, '.2f', 'mm/s')} · "
              f"flags {' '.join(m.flags) or '—'}"),
        _line(timing_text, "dim" if timing is None else ""),
    ]
    return Panel(Group(*lines), title="machine", box=box.ROUNDED, height=PANEL_ROWS_MACHINE,
                 padding=PANEL_PADDING)


def bus_panel(b: BusView, lost: int | None = None) -> Panel:
    """Load, rate, SYNC period and jitter, missing and late PDOs, error frames, lost frames."""
    s = b.sync
    load_style = "bold red" if b.load_worst_pct > 60.0 else ""
    lines = [
        _line(f"load {b.load_worst_pct:5.1f} % worst · {b.load_nominal_pct:5.1f} % nominal",
              load_style),
        _line(f"{b.frames_per_s:.0f} frames/s · total {b.frames_total} · "
              f"{b.bitrate_bit_s / 1e6:g} Mbit/s"),
        _line(f"SYNC {_num(s.mean_period_us, '.1f')}µs jitter p99 "
              f"{_num(s.jitter_p99_us, '.0f')} max {_num(s.jitter_max_us, '.0f')}µs"),
        _line(f"missing {b.missing} · late {b.late} · SYNC gaps {s.gaps}",
              "bold yellow" if b.missing or b.late or s.gaps else ""),
        _line(f"err frames {b.error_frames} · malformed {b.malformed}"
              + ("" if lost is None else f" · lost {lost}"),
              "bold red" if b.error_frames or b.malformed or lost else ""),
    ]
    return Panel(Group(*lines), title="bus", box=box.ROUNDED, height=PANEL_ROWS_MACHINE,
                 padding=PANEL_PADDING)


def trend_lines(tr: Trends, width: int) -> list[Text]:
    """Tracking error, force and speed over the last seconds, one line each."""
    end = tr.end_s or 0.0
    start = end - tr.window_s
    lines = []
    for label, points, unit in (("track err", tr.tracking_error_mm, "mm"),
                                ("force", tr.force_kn, "kN"), ("speed", tr.speed_mm_s, "mm/s")):
        values = np.asarray([v for _, v in points], dtype=float)
        limits = (f" {values.min():.3g}..{values.max():.3g} {unit}" if values.size
                  else f" — {unit}")
        head = f"{label:<9} "
        spark_width = max(width - len(head) - len(limits), 0)
        text = Text(head, style="bold", no_wrap=True, overflow="crop")
        text.append(sparkline(points, spark_width, start, end), style="cyan")
        text.append(limits)
        lines.append(text)
    return lines


def _row_status(row: FrameRow) -> str:
    marks = []
    if row.missing:
        marks.append(f"miss {row.missing}")
    if row.late:
        marks.append(f"late {row.late}")
    if row.duplicates:
        marks.append(f"dup {row.duplicates}")
    if row.malformed:
        marks.append(f"bad {row.malformed}")
    return " ".join(marks)


def _id_text(row: FrameRow) -> str:
    return f"{row.frame_id & 0x1FFFFFFF:08X}" if row.frame_id >> 31 else f"{row.frame_id:03X}"


def short_name(name: str) -> str:
    """A frame name in at most 10 characters (HEARTBEAT_ and CTRL_ abbreviated)."""
    return name.replace("HEARTBEAT_", "HB_").replace("CTRL_", "C_")[:10]


def frame_list(rows: Sequence[FrameRow], width: int, height: int) -> list[Text]:
    """The COB-IDs in columns of ``ID rate`` entries, busiest first, as many as fit."""
    if height <= 0:
        return []
    seen = sorted((r for r in rows if r.total), key=lambda r: (-r.frames_per_s, r.frame_id))
    cell = 20
    per_line = max(width // cell, 1)
    capacity = per_line * height
    shown = seen[:capacity]
    lines = []
    for start in range(0, len(shown), per_line):
        text = Text(no_wrap=True, overflow="crop")
        for row in shown[start:start + per_line]:
            status = _row_status(row)
            entry = f"{_id_text(row)} {short_name(row.name):<10} {row.frames_per_s:4.0f}"
            text.append(f"{entry:<{cell - 1}} ", style="bold yellow" if status else "")
        lines.append(text)
    if len(seen) > capacity and lines:
        lines[-1] = Text(f"… {len(seen) - capacity + per_line} more IDs", style="dim")
    return lines


def frame_table(rows: Sequence[FrameRow], height: int) -> Table:
    """Full per-ID table: ID, name, frames/s (expected), worst-case load, problems."""
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, padding=(0, 1), title="frames by COB-ID",
                  width=TABLE_WIDTH)
    for name, justify, width in (("ID", "left", 3), ("frame", "left", 14), ("f/s", "right", 4),
                                 ("exp", "right", 4), ("load%", "right", 5),
                                 ("issues", "left", 8)):
        table.add_column(name, justify=justify, no_wrap=True,  # type: ignore[arg-type]
                         min_width=width)
    for row in list(rows)[: max(height - 4, 0)]:
        expected = "" if row.expected_per_s is None else f"{row.expected_per_s:.0f}"
        issues = "not seen" if not row.total else _row_status(row)
        table.add_row(_id_text(row), row.name, f"{row.frames_per_s:.0f}", expected,
                      f"{row.worst_pct:.2f}", issues,
                      style="dim" if not row.total else ("bold yellow" if issues else ""))
    return table


def header(snapshot: Snapshot, source: str, silent_s: float | None,
           error: str | None = None) -> Text:
    """Title line: source, frames, load, and a plain warning when the bus is silent."""
    b = snapshot.bus
    text = Text("broach dashboard ", style="bold", no_wrap=True, overflow="ellipsis")
    text.append(f"{source} · {b.frames_total} frames ")
    if error is not None:
        text.append(f"· RECEIVE ERROR: {error}", style="bold red")
    elif b.frames_total == 0:
        text.append("· BUS SILENT: no frame received yet", style="bold red")
    elif silent_s is not None and silent_s > SILENT_AFTER_S:
        text.append(f"· BUS SILENT: no frame for {silent_s:.1f} s", style="bold red")
    else:
        text.append("· live", style="bold green")
    text.append(" · q quits", style="dim")
    return text


def render(snapshot: Snapshot, width: int, height: int, source: str,
           silent_s: float | None = None, error: str | None = None,
           lost: int | None = None) -> RenderableType:
    """The whole screen for a terminal of ``width`` × ``height``.

    ``lost`` is the count of frames the transport dropped before this receiver, if known.
    """
    wide = width >= WIDE_TABLE_COLUMNS
    main_width = width - TABLE_WIDTH - 1 if wide else width
    half = main_width // 2
    drive_rows = [SideBySide([(drive_panel(d), w) for d, w in
                              zip(snapshot.drives[i:i + 2], (half, main_width - half),
                                  strict=False)])
                  for i in range(0, len(snapshot.drives), 2)]  # two drives a row
    middle = SideBySide([(machine_panel(snapshot.machine), half),
                         (bus_panel(snapshot.bus, lost), main_width - half)])
    used = 1 + PANEL_ROWS_DRIVE * len(drive_rows) + PANEL_ROWS_MACHINE + 3
    parts: list[RenderableType] = [*drive_rows, middle,
                                   *trend_lines(snapshot.trends, main_width)]
    if not wide:
        parts.extend(frame_list(snapshot.bus.rows, width, height - used))
        return Group(header(snapshot, source, silent_s, error), *parts)
    outer = SideBySide([(Group(*parts), main_width),
                        (frame_table(snapshot.bus.rows, height - 1), TABLE_WIDTH)], gap=1)
    return Group(header(snapshot, source, silent_s, error), outer)
