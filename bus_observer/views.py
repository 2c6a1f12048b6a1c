"""What a dashboard snapshot holds: plain frozen values in SI, ready to render or to test."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EmcyEvent:
    """One emergency message.

    Attributes:
        time_s: Frame timestamp, s.
        node_id: Sending node.
        code: Emergency error code (0 = error reset).
        register: Error register 0x1001 at the event.
        manufacturer: Manufacturer-specific field.
        meaning: What the code means (CiA 301/402).
    """

    time_s: float
    node_id: int
    code: int
    register: int
    manufacturer: int
    meaning: str


@dataclass(frozen=True)
class DriveView:
    """One drive as its frames describe it; None where no frame said yet."""

    node_id: int
    axis: str
    present: bool
    nmt: str | None
    state: str | None
    statusword: int | None
    mode: str | None
    position_mm: float | None
    velocity_mm_s: float | None
    torque_nm: float | None
    following_error_mm: float | None
    i2t_pct: int | None
    error_code: int | None
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    emcy_history: tuple[EmcyEvent, ...]  # newest first
    emcy_count: int
    age_s: float | None  # since this drive's last frame

    @property
    def last_emcy(self) -> EmcyEvent | None:
        """The newest emergency message, if any."""
        return self.emcy_history[0] if self.emcy_history else None


@dataclass(frozen=True)
class MachineView:
    """The controller's status, ASMPID internals and timing frames."""

    step: int | None
    step_name: str | None
    cycle_count: int | None
    tracking_error_mm: float | None
    force_kn: float | None
    flags: tuple[str, ...]
    sliding_surface_mm_s: float | None
    kp: float | None  # K̂P, ‰·s/mm (u in ‰ of rated torque, s in mm/s)
    ki: float | None  # K̂I, ‰/mm
    kd: float | None  # K̂D, ‰·s²/mm
    controller_timing: tuple[int, int, int, int] | None  # p99 us, max us, overruns, missed
    controller_nmt: int | None


@dataclass(frozen=True)
class SyncView:
    """SYNC period statistics from the frames' timestamps.

    Attributes:
        count: SYNC frames seen.
        nominal_period_us: The DBC's SYNC cycle time.
        mean_period_us: Mean measured period (None before two SYNCs).
        jitter_p50_us: Median of |period - nominal|.
        jitter_p99_us: 99th percentile of |period - nominal|.
        jitter_max_us: Largest |period - nominal|.
        gaps: SYNC periods missing (a period of 2.5 nominal counts 2, and so on).
    """

    count: int
    nominal_period_us: float
    mean_period_us: float | None
    jitter_p50_us: float | None
    jitter_p99_us: float | None
    jitter_max_us: float | None
    gaps: int


@dataclass(frozen=True)
class FrameRow:
    """One COB-ID on the bus.

    Attributes:
        frame_id: Arbitration ID (bit 31 set for extended IDs).
        name: DBC frame name, ``"?"`` when unknown.
        dlc: DLC as first seen, None if never seen.
        frames_per_s: Rate over the last window.
        total: Frames seen.
        worst_pct: Worst-case bus load of this ID at its rate, percent.
        expected_per_s: Rate the DBC schedule asks for, None for event frames.
        missing: Frames the schedule expected that have not come.
        late: Frames that came after the next SYNC.
        duplicates: Frames more than the schedule asked for in one SYNC period.
        malformed: Frames that could not be decoded (e.g. too short).
    """

    frame_id: int
    name: str
    dlc: int | None
    frames_per_s: float
    total: int
    worst_pct: float
    expected_per_s: float | None
    missing: int
    late: int
    duplicates: int
    malformed: int


@dataclass(frozen=True)
class BusView:
    """Traffic, load and timing of the whole bus."""

    frames_total: int
    frames_per_s: float
    load_worst_pct: float
    load_nominal_pct: float
    bitrate_bit_s: int
    sync: SyncView
    error_frames: int
    missing: int
    late: int
    malformed: int
    rows: tuple[FrameRow, ...]
    first_frame_s: float | None
    last_frame_s: float | None


@dataclass(frozen=True)
class Trends:
    """Recent (time s, value) points of the trend lines."""

    window_s: float
    end_s: float | None
    tracking_error_mm: tuple[tuple[float, float], ...]
    force_kn: tuple[tuple[float, float], ...]
    speed_mm_s: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Snapshot:
    """Everything the dashboard shows at one moment."""

    time_s: float | None
    drives: tuple[DriveView, ...]
    machine: MachineView
    bus: BusView
    trends: Trends

    def drive(self, node_id: int) -> DriveView:
        """The view of one drive.

        Raises:
            KeyError: No such node in the model.
        """
        for view in self.drives:
            if view.node_id == node_id:
                return view
        raise KeyError(f"no drive with node-ID {node_id}")

    def row(self, name: str) -> FrameRow:
        """The bus row of a frame by DBC name.

        Raises:
            KeyError: The frame is not in the table.
        """
        for row in self.bus.rows:
            if row.name == name:
                return row
        raise KeyError(f"no frame {name!r} on the bus")
