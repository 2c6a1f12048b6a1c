"""``broach plot``: PNG figures of a bench run folder, from its ``trace.npz``.

Figures (file name: content):

- ``position_velocity.png``: reference vs ram position, the tracking error on its own scale
  (a millimetre's hundredths do not show on a 1235 mm axis) and velocity (cf. the paper's
  Fig. 11);
- ``force.png``: broaching force over time with the 80 kN design force (cf. Fig. 15);
- ``torque_power.png``: motor torque (actual and commanded) and mechanical power;
- ``tracking_error.png``: the firmware's tracking error and the true ram deviation;
- ``asmpid_gains.png``: sliding surface and adapted KP, KI, KD over the cycle;
- ``<axis>.png``: for every other axis of the machine (the lift), its ``<axis>_*`` columns and
  its tracking error.

Legends name quantities in words, never column names; a figure's titles are unique (a figure
of one plot has its title once, above it).

Columns a trace does not have are left out; a figure with none of its columns is not drawn.
Figures are drawn with matplotlib's Agg canvas (no display, no global backend switch).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from rich.console import Console

from rig.summary import SummaryError, load_summary
from rig.trace import AXIS_COLUMNS, TraceError, load_columns
from tools.errors import ToolError

Array = npt.NDArray[np.float64]
Columns = Mapping[str, Array]
DESIGN_FORCE_KN = 80.0
FIGSIZE_IN = (10.0, 6.5)
DPI = 110
UNIT_SUFFIXES = (("_mm_s", "mm/s"), ("_rad_s", "rad/s"), ("_permille", "‰"), ("_mm", "mm"),
                 ("_nm", "N·m"), ("_kn", "kN"), ("_n", "N"), ("_kw", "kW"), ("_s", "s"))
QUANTITIES = {"mm": "position", "mm/s": "velocity", "N·m": "torque", "rad/s": "speed",
              "‰": "torque", "N": "force", "kN": "force", "kW": "power"}
AXIS_LABELS = {"ref_position_mm": "reference", "position_mm": "measured",
               "velocity_mm_s": "measured velocity", "motor_torque_nm": "motor torque"}
SHADED_PHASES = (("cut", "cut_step", "#fde2c8"), ("return", "return_step", "#d6e6f5"))


class PlotError(ToolError):
    """A run folder cannot be plotted; the message names it."""


def load_trace(run_dir: Path) -> dict[str, Array]:
    """The columns of a run folder's ``trace.npz``.

    Raises:
        PlotError: The folder or its trace is missing or unreadable.
    """
    path = Path(run_dir) / "trace.npz"
    if not path.is_file():
        raise PlotError(f"{run_dir}: no trace.npz (is it a bench run folder?)")
    try:
        return load_columns(path)
    except TraceError as exc:
        raise PlotError(str(exc)) from exc
    except OSError as exc:
        raise PlotError(f"cannot read {path}: {exc.strerror or exc}") from exc


def _unit_of(column: str) -> str:
    for suffix, unit in UNIT_SUFFIXES:
        if column.endswith(suffix):
            return unit
    return "1"


def _shade_phases(ax: Axes, columns: Columns) -> None:
    if "phase" not in columns or "t_s" not in columns:
        return
    t, phase = columns["t_s"], columns["phase"]
    for name, code, colour in SHADED_PHASES:
        if code not in columns:
            continue
        inside = np.flatnonzero(phase == float(columns[code]))
        if inside.size:
            ax.axvspan(t[inside[0]], t[inside[-1]], color=colour, alpha=0.6, lw=0,
                       label=f"{name} step", zorder=0)


def _lines(ax: Axes, columns: Columns, lines: list[tuple[str, Array | None]], title: str,
           ylabel: str) -> int:
    """Draw the lines that have data; title, labels, legend; return how many were drawn."""
    t = columns.get("t_s")
    drawn = 0
    if t is not None:
        for label, values in lines:
            if values is not None and len(values) == len(t):
                ax.plot(t, values, label=label, lw=1.0)
                drawn += 1
    ax.set_title(title)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if drawn:
        _shade_phases(ax, columns)
        ax.legend(loc="best", fontsize="small")
    else:
        ax.text(0.5, 0.5, "not in this trace", transform=ax.transAxes, ha="center",
                va="center", color="0.5")
    return drawn


def _figure(title: str, rows: int,
            height_ratios: list[float] | None = None) -> tuple[Figure, list[Axes]]:
    """A figure of ``rows`` plots one above the other, sharing the time axis."""
    width_in, height_in = FIGSIZE_IN
    ratios = height_ratios or [1.0] * rows
    fig = Figure(figsize=(width_in, height_in * max(1.0, sum(ratios) / 2.5)), dpi=DPI,
                 layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(rows, 1, height_ratios=ratios)
    axes: list[Axes] = []
    for row in range(rows):
        axes.append(fig.add_subplot(grid[row, 0], sharex=axes[0] if axes else None))
    fig.suptitle(title)
    return fig, axes


def _difference(a: Array | None, b: Array | None) -> Array | None:
    return None if a is None or b is None else a - b


def position_velocity(c: Columns) -> Figure:
    """Reference vs ram position, the tracking error beneath it, and velocity (paper Fig. 11)."""
    fig, (pos, err, vel) = _figure("Ram tracking: reference vs ram (cf. paper Fig. 11)", 3,
                                   [2.0, 1.0, 1.5])
    ref = c.get("ref_position_mm")
    _lines(pos, c, [("reference (REF)", ref), ("ram", c.get("ram_position_mm")),
                    ("motor encoder", c.get("position_mm"))],
           "a) ram position", "position [mm]")
    _lines(err, c, [("reference − motor encoder", c.get("error_mm")),
                    ("reference − ram", _difference(ref, c.get("ram_position_mm")))],
           "b) tracking error", "error [mm]")
    _lines(vel, c, [("reference (REF)", c.get("ref_velocity_mm_s")),
                    ("ram", c.get("ram_velocity_mm_s"))],
           "c) ram velocity", "velocity [mm/s]")
    return fig


def force(c: Columns) -> Figure:
    """Broaching force over time with the design force (paper Fig. 15)."""
    fig, (ax,) = _figure("Broaching force in processing time (cf. paper Fig. 15)", 1)
    force_n = c.get("cutting_force_n")
    _lines(ax, c, [("cutting force", None if force_n is None else force_n / 1e3)],
           "", "force [kN]")
    if force_n is not None:
        ax.axhline(DESIGN_FORCE_KN, color="0.3", ls="--", lw=0.8,
                   label=f"design force {DESIGN_FORCE_KN:g} kN")
        ax.legend(loc="best", fontsize="small")
    return fig


def torque_power(c: Columns) -> Figure:
    """Motor torque (actual, commanded) and mechanical power."""
    fig, (torque, power) = _figure("Main motor torque and power", 2)
    _lines(torque, c, [("motor torque", c.get("motor_torque_nm")),
                       ("torque command", c.get("torque_command_nm"))],
           "a) motor torque", "torque [N·m]")
    tq, speed = c.get("motor_torque_nm"), c.get("motor_speed_rad_s")
    power_kw = None if tq is None or speed is None else tq * speed / 1e3
    _lines(power, c, [("mechanical power T·ω", power_kw)], "b) motor power", "power [kW]")
    return fig


def tracking_error(c: Columns) -> Figure:
    """The firmware's tracking error and the true ram deviation."""
    fig, (ax,) = _figure("Tracking error of the main axis", 1)
    _lines(ax, c, [("reference − motor encoder (firmware)", c.get("error_mm")),
                   ("reference − ram (includes screw compression)",
                    _difference(c.get("ref_position_mm"), c.get("ram_position_mm")))],
           "", "error [mm]")
    return fig


def asmpid_gains(c: Columns) -> Figure:
    """Sliding surface and adapted gains over the cycle."""
    fig, axes = _figure("ASMPID: sliding surface and adapted gains", 4)
    for ax, (column, title, label, unit) in zip(axes, (
            ("s_mm_s", "a) sliding surface", "s", "s [mm/s]"),
            ("kp", "b) proportional gain", "K̂P", "K̂P [‰·s/mm]"),
            ("ki", "c) integral gain", "K̂I", "K̂I [‰/mm]"),
            ("kd", "d) derivative gain", "K̂D", "K̂D [‰·s²/mm]")), strict=True):
        _lines(ax, c, [(label, c.get(column))], title, unit)
    return fig


def axis_names(c: Columns) -> list[str]:
    """The axes whose per-axis columns the trace holds (``<axis>_ref_position_mm``...)."""
    suffix = f"_{AXIS_COLUMNS[0]}"
    return [name.removesuffix(suffix) for name in c if name.endswith(suffix)]


def axis_figure(c: Columns, axis: str) -> Figure | None:
    """Every ``<axis>_*`` column, one plot per unit, the tracking error beneath the position;
    None when all are zero."""
    groups: dict[str, list[str]] = {}
    for column in AXIS_COLUMNS:
        name = f"{axis}_{column}"
        if name in c and np.any(c[name] != 0):
            groups.setdefault(_unit_of(name), []).append(name)
    if not groups:
        return None
    order = list(QUANTITIES)
    units = sorted(groups, key=lambda unit: order.index(unit) if unit in order else len(order))
    ref, measured = c.get(f"{axis}_ref_position_mm"), c.get(f"{axis}_position_mm")
    error = _difference(ref, measured)
    panels: list[tuple[str, list[tuple[str, Array | None]], str]] = []
    for unit in units:
        quantity = QUANTITIES.get(unit, "value")
        lines: list[tuple[str, Array | None]] = [
            (AXIS_LABELS.get(name.removeprefix(f"{axis}_"), name.removeprefix(f"{axis}_")),
             c[name]) for name in groups[unit]]
        panels.append((quantity, lines, f"{quantity} [{unit}]"))
        if unit == "mm" and error is not None and len(groups[unit]) > 1:
            panels.append(("tracking error", [("reference − measured", error)], "error [mm]"))
    ratios = [1.0 if quantity == "tracking error" else 1.6 for quantity, _, _ in panels]
    fig, axes = _figure(f"{axis.capitalize()} axis", len(panels), ratios)
    for ax, (quantity, lines, ylabel) in zip(axes, panels, strict=True):
        _lines(ax, c, lines, f"{axis} {quantity}", ylabel)
    return fig


def build_figures(columns: Columns) -> dict[str, Figure]:
    """Every figure the columns allow, by file stem; a figure with no data is left out."""
    figures: dict[str, Figure] = {}
    if "t_s" not in columns or len(columns["t_s"]) == 0:
        return figures
    for stem, make in (("position_velocity", position_velocity), ("force", force),
                       ("torque_power", torque_power), ("tracking_error", tracking_error),
                       ("asmpid_gains", asmpid_gains)):
        fig = make(columns)
        if fig is not None and any(ax.lines for ax in fig.axes):
            figures[stem] = fig
    cutting = columns.get("cutting_axis_index")
    for index, axis in enumerate(axis_names(columns)):
        if cutting is not None and index == int(cutting):
            continue  # the figures above are the cutting axis's
        axis_fig = axis_figure(columns, axis)
        if axis_fig is not None and any(ax.lines for ax in axis_fig.axes):
            figures[axis] = axis_fig
    return figures


def _caption(run_dir: Path) -> str | None:
    """The caption of the run's figures from its summary (None: the run has none).

    Raises:
        PlotError: The summary is there but malformed.
    """
    try:
        summary = load_summary(run_dir / "summary.json")
    except FileNotFoundError:
        return None
    except SummaryError as exc:
        raise PlotError(str(exc)) from exc
    parts = [f"seed {summary.get('seed', '?')}"]
    for key, fmt in (("cutting_force_peak_kn", "peak force {:.1f} kN"),
                     ("tracking_error_peak_mm", "peak error {:.4f} mm"),
                     ("motor_power_peak_kw", "peak power {:.2f} kW")):
        if isinstance(summary.get(key), int | float):
            parts.append(fmt.format(summary[key]))
    return f"{run_dir.name}: " + ", ".join(parts)


def plot_run(run_dir: Path, out_dir: Path | None = None) -> list[Path]:
    """Write the PNG figures of a run folder (into ``out_dir``, default the folder itself).

    Raises:
        PlotError: The folder has no readable trace, or the figures cannot be written.
    """
    run_dir = Path(run_dir)
    target = run_dir if out_dir is None else Path(out_dir)
    columns = load_trace(run_dir)
    caption = _caption(run_dir)
    written = []
    try:
        target.mkdir(parents=True, exist_ok=True)
        for stem, fig in build_figures(columns).items():
            if caption:
                fig.text(0.005, 0.002, caption, ha="left", va="bottom", fontsize="x-small",
                         color="0.4")  # left of the centred time label, clear of it
            path = target / f"{stem}.png"
            fig.savefig(path)
            written.append(path)
    except OSError as exc:
        raise PlotError(f"cannot write figures into {target}: {exc.strerror or exc}") from exc
    return written


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``plot`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "plot", help="PNG figures of a bench run folder",
        description="Draw the figures of a bench run (position and velocity tracking, force, "
        "motor torque and power, tracking error, ASMPID gains) from its trace.npz as PNG files.",
    )
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="the bench run folder")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for the PNG files (default: RUN_DIR)")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace, console: Console) -> int:
    """Plot the run; 2 if it cannot be read, 1 if there was nothing to plot."""
    try:
        paths = plot_run(args.run_dir, args.out)
    except PlotError as exc:
        print(f"broach plot: error: {exc}", file=sys.stderr)
        return 2
    if not paths:
        console.print(f"{args.run_dir}: the trace has no rows, nothing to plot")
        return 1
    for path in paths:
        console.print(str(path))
    return 0
