"""The dashboard's screen: rich renderables built from a :class:`Snapshot`, sized to the terminal.

At 80×24 a two-axis machine fits: a header line, one panel per drive (two a row), the machine
and the bus panels, three trend lines and a compact list of the COB-IDs; every line of a panel
fits its 36 columns whole, with counters and timings of several digits. More rows show every
COB-ID, then the full per-ID table, then taller trend charts (and a third axis's row);
137 columns and more put the per-ID table beside the panels.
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

from bus_observer.views import BusView, DriveView, FrameRow, MachineView, Snapshot, Trends

SPARK = "▁▂▃▄▅▆▇█"
SILENT_AFTER_S = 1.0
TABLE_WIDTH = 56
NARROW_COLUMNS = 80
WIDE_TABLE_COLUMNS = NARROW_COLUMNS + 1 + TABLE_WIDTH  # the panels keep their 80 columns
PANEL_PADDING = (0, 1)
PANEL_ROWS_DRIVE = 9
PANEL_ROWS_MACHINE = 9
TREND_COUNT = 3
TREND_ROWS_MAX = 6
FRAME_TABLE_EXTRA_ROWS = 4  # title, header, rule, bottom margin
SHORT_FLAGS = {"drives enabled": "enabled"}


def _num(value: float | None, fmt: str, unit: str = "") -> str:
    if value is None:
        return "—"
    return f"{value:{fmt}}{' ' + unit if unit else ''}"


def _line(text: str, style: str = "") -> Text:
    return Text(text, style=style, no_wrap=True, overflow="ellipsis")


def _bin_levels(points: Sequence[tuple[float, float]], width: int, start_s: float,
                end_s: float, top_level: int) -> tuple[list[int], list[int]]:
    """The time bins over [start_s, end_s] that have points, and each one's level in
    0..``top_level``: its value of largest magnitude, scaled between the minimum and maximum
    of those shown."""
    if not points or width <= 0:
        return [], []
    data = np.asarray(points, dtype=float)
    span_s = max(end_s - start_s, 1e-9)
    index = np.floor((data[:, 0] - start_s) / span_s * width).astype(int)
    inside = (index >= 0) & (index < width)
    index, values = index[inside], data[inside, 1]
    if index.size == 0:
        return [], []
    order = np.lexsort((np.abs(values), index))  # by bin, then by magnitude
    index, values = index[order], values[order]
    last = np.r_[index[1:] != index[:-1], True]  # the largest magnitude closes each bin
    bins, peaks = index[last], values[last]
    low, high = float(peaks.min()), float(peaks.max())
    levels = np.zeros(bins.size, dtype=int) if high <= low else np.rint(
        (peaks - low) * (top_level / (high - low))).astype(int)
    return bins.tolist(), levels.tolist()


def sparkline(points: Sequence[tuple[float, float]], width: int, start_s: float,
              end_s: float) -> str:
    """Unicode sparkline of (t, value) points over [start_s, end_s], one char per time bin.

    Each bin shows its value of largest magnitude, scaled between the minimum and maximum
    shown; bins without points are blank.
    """
    if width <= 0:
        return ""
    chars = [" "] * width
    for position, level in zip(*_bin_levels(points, width, start_s, end_s, len(SPARK) - 1),
                               strict=True):
        chars[position] = SPARK[level]
    return "".join(chars)


def spark_chart(points: Sequence[tuple[float, float]], width: int, rows: int, start_s: float,
                end_s: float) -> list[str]:
    """A sparkline ``rows`` characters tall, top row first: ``8·rows`` levels per time bin.

    One row is :func:`sparkline`; each bin is scaled as there and blank bins stay blank.
    """
    if rows <= 1:
        return [sparkline(points, width, start_s, end_s)]
    grid = [[" "] * max(width, 0) for _ in range(rows)]
    top_level = len(SPARK) * rows - 1
    for position, level in zip(*_bin_levels(points, width, start_s, end_s, top_level),
                               strict=True):
        for row in range(rows):
            base = len(SPARK) * (rows - 1 - row)
            if level >= base + len(SPARK):
                grid[row][position] = SPARK[-1]
            elif level >= base:
                grid[row][position] = SPARK[level - base]
    return ["".join(line) for line in grid]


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
    state = _line(d.state or "CiA 402 state —", _state_style(d.state))
    state.append(f" · I²t {_num(d.i2t_pct, 'd', '%')}", style="")
    lines = [
        _line(f"NMT {d.nmt or '—'} · {mode} · SW {sw}"),
        state,
        _line(f"pos {_num(d.position_mm, '10.3f', 'mm')}  vel {_num(d.velocity_mm_s, '7.1f')}"
              " mm/s"),
        _line(f"trq {_num(d.torque_nm, '7.2f', 'N·m')}  f.err {_num(d.following_error_mm, '.4f')}"
              " mm"),
        _line(f"DI {' '.join(d.inputs) or '—'}"
              + (f" · DO {' '.join(d.outputs)}" if d.outputs else "")),
        last,
        _line(f"history ({d.emcy_count}) {history}", "dim" if d.emcy_count == 0 else ""),
    ]
    return Panel(Group(*lines), title=title, box=box.ROUNDED, height=PANEL_ROWS_DRIVE,
                 padding=PANEL_PADDING)


def machine_panel(m: MachineView) -> Panel:
    """Cycle step and count, force estimate, tracking error, ASMPID internals."""
    step = "—" if m.step is None else f"{m.step} {m.step_name}"
    timing = m.controller_timing
    flags = " ".join(SHORT_FLAGS.get(flag, flag) for flag in m.flags) or "—"
    lines = [
        _line(f"step {step} · cycles {_num(m.cycle_count, 'd')}",
              "bold red" if m.step_name == "fault" else ""),
        _line(f"force {_num(m.force_kn, '.2f', 'kN')} · track {_num(m.tracking_error_mm, '.4f')}"
              " mm"),
        _line(f"ASMPID KP {_num(m.kp, '.2f')} KI {_num(m.ki, '.0f')} KD {_num(m.kd, '.5f')}"),
        _line(f"s {_num(m.sliding_surface_mm_s, '.2f', 'mm/s')}"),
        _line(f"flags {flags}"),
        _line("ctrl timing —" if timing is None else
              f"ctrl p99 {timing[0]} µs · max {timing[1]} µs", "dim" if timing is None else ""),
        _line("" if timing is None else f"overruns {timing[2]} · TPDO missed {timing[3]}",
              "bold yellow" if timing is not None and (timing[2] or timing[3]) else ""),
    ]
    return Panel(Group(*lines), title="machine", box=box.ROUNDED, height=PANEL_ROWS_MACHINE,
                 padding=PANEL_PADDING)


def bus_panel(b: BusView, lost: int | None = None) -> Panel:
    """Load, rate, SYNC period and jitter, missing and late PDOs, error frames, lost frames."""
    s = b.sync
    load_style = "bold red" if b.load_worst_pct > 60.0 else ""
    lines = [
        _line(f"load {b.load_worst_pct:.1f} % worst · {b.load_nominal_pct:.1f} % nominal",
              load_style),
        _line(f"{b.frames_per_s:.0f} frames/s · total {b.frames_total}"),
        _line(f"SYNC {_num(s.mean_period_us, '.1f', 'µs')} · SYNC gaps {s.gaps}",
              "bold yellow" if s.gaps else ""),
        _line(f"jitter p99 {_num(s.jitter_p99_us, '.0f', 'µs')} · "
              f"max {_num(s.jitter_max_us, '.0f', 'µs')}"),
        _line(f"missing {b.missing} · late {b.late}",
              "bold yellow" if b.missing or b.late else ""),
        _line(f"err frames {b.error_frames} · malformed {b.malformed}",
              "bold red" if b.error_frames or b.malformed else ""),
        _line(f"{b.bitrate_bit_s / 1e6:g} Mbit/s" + ("" if lost is None else f" · lost {lost}"),
              "bold red" if lost else ""),
    ]
    return Panel(Group(*lines), title="bus", box=box.ROUNDED, height=PANEL_ROWS_MACHINE,
                 padding=PANEL_PADDING)


def trend_lines(tr: Trends, width: int, rows: int = 1) -> list[Text]:
    """Tracking error, force and speed over the last seconds, ``rows`` lines each: the label
    and the range shown on the first, the chart over all of them."""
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
        chart = spark_chart(points, spark_width, rows, start, end)
        for number, chart_line in enumerate(chart):
            text = Text(head if number == 0 else " " * len(head), style="bold", no_wrap=True,
                        overflow="crop")
            text.append(chart_line, style="cyan")
            if number == 0:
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
    shown = seen if len(seen) <= capacity else seen[:capacity - 1]  # a cell says what is not
    lines = []
    for start in range(0, len(shown), per_line):
        text = Text(no_wrap=True, overflow="crop")
        for row in shown[start:start + per_line]:
            status = _row_status(row)
            entry = f"{_id_text(row)} {short_name(row.name):<10} {row.frames_per_s:4.0f}"
            text.append(f"{entry:<{cell - 1}} ", style="bold yellow" if status else "")
        lines.append(text)
    if len(shown) < len(seen):
        more = Text(f"… {len(seen) - len(shown)} more IDs", style="dim")
        if lines and len(shown) % per_line:
            lines[-1].append_text(more)
        else:
            lines.append(more)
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


def _shortened(text: str, width: int) -> str:
    """``text`` in at most ``width`` characters, its start cut (a path keeps its file name)."""
    if len(text) <= width:
        return text
    return "…" + text[len(text) - width + 1:] if width > 1 else text[:max(width, 0)]


def header(snapshot: Snapshot, source: str, silent_s: float | None,
           error: str | None = None, finished: bool = False, width: int | None = None) -> Text:
    """Title line: source, frames, and the state of the feed — live, silent, a receive error
    or a replay that has finished — said plainly; a long source is cut, never the state."""
    b = snapshot.bus
    if error is not None:
        state, style = f"RECEIVE ERROR: {error}", "bold red"
    elif finished:
        state, style = "replay finished", "bold cyan"
    elif b.frames_total == 0:
        state, style = "BUS SILENT: no frame received yet", "bold red"
    elif silent_s is not None and silent_s > SILENT_AFTER_S:
        state, style = f"BUS SILENT: no frame for {silent_s:.1f} s", "bold red"
    else:
        state, style = "live", "bold green"
    title, frames, quits = "broach dashboard ", f" · {b.frames_total} frames · ", " · q quits"
    if width is not None:
        room = width - len(title) - len(frames) - len(quits) - len(state)
        source = _shortened(source, max(room, 8))
    text = Text(title, style="bold", no_wrap=True, overflow="ellipsis")
    text.append(source + frames)
    text.append(state, style=style)
    text.append(quits, style="dim")
    return text


def _trend_rows(spare_rows: int) -> int:
    """Rows per trend chart for the rows left over (at least one each)."""
    return 1 + min(max(spare_rows, 0) // TREND_COUNT, TREND_ROWS_MAX - 1)


def render(snapshot: Snapshot, width: int, height: int, source: str,
           silent_s: float | None = None, error: str | None = None,
           lost: int | None = None, finished: bool = False) -> RenderableType:
    """The whole screen for a terminal of ``width`` × ``height``.

    ``lost`` is the count of frames the transport dropped before this receiver, if known;
    ``finished`` says that a replayed log has ended (the values shown are its last).
    Rows beyond the panels go to the COB-IDs first (every ID seen, then the full table when
    it fits), then to taller trend charts.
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
    used = 1 + PANEL_ROWS_DRIVE * len(drive_rows) + PANEL_ROWS_MACHINE + TREND_COUNT
    top = header(snapshot, source, silent_s, error, finished, width)
    rows = snapshot.bus.rows
    if wide:
        parts: list[RenderableType] = [
            *drive_rows, middle, *trend_lines(snapshot.trends, main_width,
                                              _trend_rows(height - used))]
        outer = SideBySide([(Group(*parts), main_width),
                            (frame_table(rows, height - 1), TABLE_WIDTH)], gap=1)
        return Group(top, outer)
    spare = height - used
    ids: list[RenderableType]
    table_rows = len(rows) + FRAME_TABLE_EXTRA_ROWS
    if spare >= table_rows and width >= TABLE_WIDTH:
        ids, spare = [frame_table(rows, table_rows)], spare - table_rows
    else:
        ids = list(frame_list(rows, width, spare))
        spare -= len(ids)
    return Group(top, *drive_rows, middle,
                 *trend_lines(snapshot.trends, main_width, _trend_rows(spare)), *ids)
