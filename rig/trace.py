"""Per-cycle trace of a bench run: what the firmware saw and what the plants really did.

The columns are those of the cutting axis's loop (reference, measured and true ram position
and velocity, cutting force, motor torque and speed, controller internals) and, for every axis
of the machine description, ``<axis>_ref_position_mm``, ``<axis>_position_mm`` (the plant's),
``<axis>_velocity_mm_s`` and ``<axis>_motor_torque_nm``.

Measured and true are apart: ``position_mm`` and ``velocity_mm_s`` are the firmware's (the
motor encoder in ram millimetres, and its difference over the cycle), ``ram_position_mm`` and
``ram_velocity_mm_s`` the plant's ram at the cycle's SYNC (screw compression and the axial
mode included, which no sensor on the bus sees).

The ``phase`` column holds the CTRL_STATUS CycleStep code the firmware sends in that cycle
(:meth:`controller_fw.telemetry.Telemetry.cycle_step`): the step's code from the description
while it runs, ``paused`` (11) in a feed hold at rest, ``idle`` (0) before the first step
and once the run is done. ``trace.npz`` carries the step names and codes with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from controller_fw.control.asmpid import Asmpid
from controller_fw.firmware import Firmware
from dbc.machine import MachineDescription
from drive_emulator.drive import ServoDrive
from rig.errors import RigError

Array = npt.NDArray[np.float64]

REQUIRED_COLUMNS = (
    "t_s", "phase", "ref_position_mm", "ref_velocity_mm_s", "position_mm", "error_mm",
    "torque_command_permille", "torque_command_nm", "ram_position_mm", "ram_velocity_mm_s",
    "cutting_force_n", "motor_torque_nm", "motor_speed_rad_s", "s_mm_s", "kp", "ki", "kd",
)
"""The loop columns a trace must have to be read (one written before ``velocity_mm_s`` was
recorded still is)."""
LOOP_COLUMNS = (
    "t_s",
    "phase",
    "ref_position_mm",
    "ref_velocity_mm_s",
    "position_mm",
    "velocity_mm_s",
    "error_mm",
    "torque_command_permille",
    "torque_command_nm",
    "ram_position_mm",
    "ram_velocity_mm_s",
    "cutting_force_n",
    "motor_torque_nm",
    "motor_speed_rad_s",
    "s_mm_s",
    "kp",
    "ki",
    "kd",
)
AXIS_COLUMNS = ("ref_position_mm", "position_mm", "velocity_mm_s", "motor_torque_nm")
"""Per-axis columns, each as ``<axis>_<column>``."""
CYCLE_INDEX = "cycle_index"
FLUSH_ROWS = 256
"""Rows a trace gathers as raw numbers before it writes them into its array in one call."""
_NO_SAMPLE = (0.0,) * 5
"""An axis without a drive: :meth:`AxisModel.trace_samples` of a plant at rest at zero."""
_RAW_LOOP = ("t_s", "phase", "ref_position_m", "ref_velocity_m_s", "position_mm",
             "velocity_mm_s", "error_mm", "torque_command_permille", "torque_command_nm",
             "s_mm_s", "kp", "ki", "kd")
"""A raw row as :meth:`Trace.record` gathers it: these, then per axis its reference position
(m) and its plant's :meth:`~drive_emulator.plant.axis.AxisModel.trace_samples` (load
position m, velocity m/s, motor torque N·m, peak cutting force N, motor speed rad/s), then
the cycles completed; metres become millimetres in the batch (:meth:`Trace._flush`)."""
_RAW_AXIS = ("ref_position_m", "position_m", "velocity_m_s", "motor_torque_nm",
             "cutting_force_n", "motor_speed_rad_s")
_LOOP_SOURCES = {"ref_position_mm": ("ref_position_m", 1e3),
                 "ref_velocity_mm_s": ("ref_velocity_m_s", 1e3)}
"""The loop's columns taken from a raw field of another name, and the factor (the others:
their own field, as they are)."""
_RAM_SOURCES = {"ram_position_mm": ("position_m", 1e3), "ram_velocity_mm_s": ("velocity_m_s", 1e3),
                "cutting_force_n": ("cutting_force_n", 1.0),
                "motor_torque_nm": ("motor_torque_nm", 1.0),
                "motor_speed_rad_s": ("motor_speed_rad_s", 1.0)}
"""The loop's columns of the cutting axis's plant: its raw field, and the factor."""
_AXIS_SOURCES = {"ref_position_mm": ("ref_position_m", 1e3), "position_mm": ("position_m", 1e3),
                 "velocity_mm_s": ("velocity_m_s", 1e3),
                 "motor_torque_nm": ("motor_torque_nm", 1.0)}
"""Each per-axis column (:data:`AXIS_COLUMNS`): its axis's raw field, and the factor."""


def axis_columns(name: str) -> tuple[str, ...]:
    """The per-axis columns of axis ``name``."""
    return tuple(f"{name}_{column}" for column in AXIS_COLUMNS)


@dataclass
class Trace:
    """Columns of equal length, one row per control cycle.

    Attributes:
        capacity: rows it can hold.
        machine: the machine it traces (its axes make the per-axis columns).
        columns: every column name, in order.
        cut_step: CycleStep code of the cut.
        return_step: CycleStep code of the return.
    """

    capacity: int
    machine: MachineDescription
    rows: int = 0
    _data: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        names = [name for axis in self.machine.axes for name in axis_columns(axis.name)]
        self.columns: tuple[str, ...] = (*LOOP_COLUMNS, *names, CYCLE_INDEX)
        self._index = {name: i for i, name in enumerate(self.columns)}
        self._data = np.zeros((len(self.columns), self.capacity))
        self._pending: list[float] = []  # raw rows recorded and not yet in _data, end to end
        self.cut_step, self.return_step = self.machine.stroke_steps()
        self._cutting = next((i for i, a in enumerate(self.machine.axes) if a.cutting), None)
        self._samples = [_NO_SAMPLE] * len(self.machine.axes)  # per axis: its drive's plant
        self._axis_names = tuple(axis.name for axis in self.machine.axes)
        self._no_loop = (0.0,) * (len(_RAW_LOOP) - 2)
        self._raw_width = len(_RAW_LOOP) + len(_RAW_AXIS) * len(self._axis_names) + 1
        self._gather, self._factors = self._raw_layout()

    def _raw_layout(self) -> tuple[npt.NDArray[np.intp], Array]:
        """For every column, where it is in a raw row (one past the row: zeros, the loop's
        plant columns without a cutting axis) and the factor it is taken with."""
        raw: dict[object, int] = {name: i for i, name in enumerate(_RAW_LOOP)}
        for a, axis in enumerate(self._axis_names):
            base = len(_RAW_LOOP) + a * len(_RAW_AXIS)
            raw.update({(axis, field): base + i for i, field in enumerate(_RAW_AXIS)})
        raw[CYCLE_INDEX] = self._raw_width - 1
        cutting = None if self._cutting is None else self._axis_names[self._cutting]
        sources: list[tuple[object, float]] = []
        for column in LOOP_COLUMNS:
            if column in _RAM_SOURCES:
                field, factor = _RAM_SOURCES[column]
                sources.append(((cutting, field), factor))
            else:
                sources.append(_LOOP_SOURCES.get(column, (column, 1.0)))
        for axis in self._axis_names:
            sources += [((axis, _AXIS_SOURCES[column][0]), _AXIS_SOURCES[column][1])
                        for column in AXIS_COLUMNS]
        sources.append((CYCLE_INDEX, 1.0))
        gather = [raw.get(source, self._raw_width) for source, _ in sources]
        return np.array(gather, dtype=np.intp), np.array([factor for _, factor in sources])

    @property
    def data(self) -> Array:
        """Every column, one row per column, ``capacity`` values each (those past
        :attr:`rows` are 0)."""
        self._flush()
        return self._data

    def column(self, name: str) -> Array:
        """One column, trimmed to the rows recorded.

        Raises:
            KeyError: no such column in this trace.
        """
        return self.data[self._index[name], : self.rows]

    def has(self, name: str) -> bool:
        """Whether the trace has a column ``name``."""
        return name in self._index

    def sample_plant(self, drives: list[ServoDrive]) -> None:
        """Keep the plants' state at SYNC, when the firmware's feedback is sampled (an axis
        without a drive keeps zeros)."""
        samples = self._samples
        for i, drive in enumerate(drives[:len(samples)]):
            samples[i] = drive.model.trace_samples()

    def record(self, t_s: float, firmware: Firmware) -> None:
        """Append one cycle: the firmware's values and the plants' at the cycle's SYNC (kept
        as raw numbers; :attr:`data` takes the rows in batches)."""
        if self.rows >= self.capacity:
            return
        seq = firmware.sequencer
        step = firmware.telemetry.cycle_step()
        references = seq.references
        loop = firmware.cutting
        pending = self._pending
        if loop is not None:
            ref = references[loop.name]
            controller = loop.controller
            output = loop.output
            command = output.torque_permille
            pending += (
                t_s, step, ref.position_m, ref.velocity_m_s, loop.position_mm,
                loop.velocity_mm_s, output.error_mm, command,
                loop.drive.scaling.permille_to_nm(command))
            if isinstance(controller, Asmpid):
                pending += controller.surface_and_gains()
            else:
                internals = controller.internals() if controller is not None else {}
                get = internals.get
                pending += (get("s_mm_s", 0.0), get("kp", 0.0), get("ki", 0.0),
                            get("kd", 0.0))
        else:
            pending.append(t_s)
            pending.append(step)
            pending += self._no_loop
        samples = self._samples  # one per axis name, from the start
        for i, name in enumerate(self._axis_names):  # compiled: native (zip(strict=) is not)
            pending.append(references[name].position_m)
            pending += samples[i]
        pending.append(seq.cycles_completed)
        self.rows += 1
        if len(pending) >= FLUSH_ROWS * self._raw_width:
            self._flush()

    def _flush(self) -> None:
        """Write the rows gathered since the last flush into the array, in one call: each
        column gathered from the raw rows, metres to millimetres (the same product, value for
        value, as one float times 1e3)."""
        pending = self._pending
        if pending:
            width = self._raw_width
            count = len(pending) // width
            raw = np.zeros((count, width + 1))  # the last column: zeros
            raw[:, :width] = np.fromiter(pending, np.float64, len(pending)).reshape(count, width)
            end = self.rows
            self._data[:, end - count:end] = (raw[:, self._gather] * self._factors).T
            pending.clear()

    def save_npz(self, path: str) -> None:
        """Write the trace as a compressed numpy archive: one array per column, and the
        description's step names and codes (``step_names``, ``step_codes``), the codes of the
        cut and the return (``cut_step``, ``return_step``), the axis names (``axes``) and
        which of them is the cutting axis (``cutting_axis_index``, -1: none)."""
        columns: dict[str, Any] = {name: self.column(name) for name in self.columns}
        steps = self.machine.cycle.steps
        np.savez_compressed(
            path, **columns, step_names=np.array([s.name for s in steps]),
            step_codes=np.array([s.code for s in steps]),
            cut_step=np.array(self.cut_step), return_step=np.array(self.return_step),
            axes=np.array([a.name for a in self.machine.axes]),
            cutting_axis_index=np.array(-1 if self._cutting is None else self._cutting))


class TraceError(RigError, ValueError):
    """A ``trace.npz`` that cannot be read as a bench trace; the message names the file."""


def load_columns(path: Path) -> dict[str, Array]:
    """The numeric arrays of a ``trace.npz`` (the columns and the step codes; the names of
    steps and axes left out).

    Raises:
        OSError: the file cannot be opened.
        TraceError: it is not a numpy archive, is cut short or corrupt, or is not a bench
            trace (the loop's columns missing or of unequal lengths).
    """
    path = Path(path)
    if path.is_dir():
        raise TraceError(f"{path}: is a directory, not a trace")
    try:
        archive = np.load(path, allow_pickle=False)
    except OSError as exc:
        if not path.is_file():
            raise
        raise TraceError(f"{path}: not a numpy archive: {exc}") from exc
    except Exception as exc:  # a zip cut short, a text or pickle file: numpy's format errors
        with path.open("rb") as raw:
            zipped = raw.read(4) == b"PK\x03\x04"
        if zipped:
            raise TraceError(f"{path}: malformed (truncated or corrupt?): {exc}") from exc
        raise TraceError(f"{path}: not a numpy archive (.npz)") from exc
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise TraceError(f"{path}: a single numpy array, not a bench trace (.npz)")
    try:
        with archive:
            columns = {}
            for name in archive.files:
                values = archive[name]
                if values.dtype.kind in "biuf":
                    columns[name] = np.asarray(values, dtype=float)
    except Exception as exc:  # zipfile, zlib and format errors of a member cut short
        raise TraceError(f"{path}: malformed (truncated or corrupt?): {exc}") from exc
    missing = [name for name in REQUIRED_COLUMNS if name not in columns]
    if missing:
        raise TraceError(f"{path}: not a bench trace: no column {', '.join(missing[:3])}"
                         f"{' …' if len(missing) > 3 else ''}")
    rows = columns["t_s"].shape
    uneven = [name for name in LOOP_COLUMNS if name in columns and columns[name].shape != rows]
    if len(rows) != 1 or uneven:
        raise TraceError(f"{path}: not a bench trace: columns of unequal lengths "
                         f"({', '.join(uneven[:3]) or 't_s'})")
    return columns
