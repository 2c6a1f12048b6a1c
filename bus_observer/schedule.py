"""Bus statistics of the dashboard: SYNC period jitter and frames expected by the DBC schedule."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from bus_observer.views import FrameRow, SyncView
from dbc import Contract, frame_bits_worst_case
from dbc.busload import sync_multiple

SYNC_PERIODS_KEPT = 5000


class SyncStats:
    """SYNC count and the most recent periods between SYNC timestamps."""

    def __init__(self, nominal_period_s: float, keep: int = SYNC_PERIODS_KEPT) -> None:
        self.nominal_period_s = nominal_period_s
        self.count = 0
        self.last_s: float | None = None
        self.periods_s: deque[float] = deque(maxlen=keep)

    def on_sync(self, t: float) -> None:
        """One SYNC at frame time ``t``."""
        self.count += 1
        last = self.last_s
        if last is not None:
            self.periods_s.append(t - last)
        self.last_s = t


def sync_view(stats: SyncStats) -> SyncView:
    """Period and jitter figures of the kept SYNC periods."""
    nominal_us = stats.nominal_period_s * 1e6
    if not stats.periods_s:
        return SyncView(stats.count, nominal_us, None, None, None, None, 0)
    periods_us = np.asarray(tuple(stats.periods_s)) * 1e6  # one C-level copy first
    deviation_us = np.abs(periods_us - nominal_us)
    gaps = int(np.sum(np.maximum(np.round(periods_us / nominal_us) - 1, 0)))
    return SyncView(
        count=stats.count,
        nominal_period_us=nominal_us,
        mean_period_us=float(np.mean(periods_us)),
        jitter_p50_us=float(np.percentile(deviation_us, 50)),
        jitter_p99_us=float(np.percentile(deviation_us, 99)),
        jitter_max_us=float(np.max(deviation_us)),
        gaps=gaps,
    )


@dataclass
class Expected:
    """A cyclic frame of the DBC schedule and how well the bus keeps it.

    SYNC-synchronous frames (CANopenTransmissionType 1..240) are due every ``every_n_syncs``
    SYNCs; the others every ``period_s`` of frame time: a gap of about k periods between two
    arrivals misses k - 1 frames, and after the last arrival a frame counts as missing half a
    period after it was due. Counting starts at the frame's first appearance (and again after its
    node left operational), so a node that is not there is "not seen", not "missing".
    """

    key: int
    name: str
    node_id: int | None
    every_n_syncs: int | None
    period_s: float
    is_heartbeat: bool
    active: bool = False
    first_sync: int = 0
    first_time_s: float = 0.0
    last_time_s: float = 0.0  # last arrival; kept by the model for clock-timed frames only
    total_before: int = 0
    last_total: int = 0
    owed: int = 0
    empty_streak: int = 0
    late: int = 0
    duplicates: int = 0
    missing_closed: int = 0

    def activate(self, sync_count: int, t: float, count_before: int) -> None:
        """The frame appeared: due times start from here."""
        self.active = True
        self.first_sync, self.first_time_s = sync_count, t
        self.last_time_s = t
        self.total_before = self.last_total = count_before
        self.owed = self.empty_streak = 0

    def deactivate(self, total: int, sync_count: int, now_s: float) -> None:
        """The node left operational: keep what was missing, stop expecting."""
        if self.active:
            self.missing_closed = self.missing(total, sync_count, now_s)
        self.active = False
        self.owed = self.empty_streak = 0

    def on_sync(self, total: int) -> None:
        """A SYNC closed a period of an every-SYNC frame: was its frame there?"""
        arrived = total - self.last_total
        self.last_total = total
        if arrived == 0:
            self.owed += 1
            self.empty_streak += 1
            return
        extra = arrived - 1
        settled = min(extra, self.empty_streak)  # late frames of the periods just before
        self.late += settled
        self.owed -= settled
        self.duplicates += extra - settled
        self.empty_streak = 0

    def missing(self, total: int, sync_count: int, now_s: float | None) -> int:
        """Frames due by now that have not come."""
        if not self.active:
            return self.missing_closed
        if self.every_n_syncs == 1:
            return self.missing_closed + self.owed
        seen = total - self.total_before
        if self.every_n_syncs is not None:
            done = sync_count - 1 - self.first_sync
            due = done // self.every_n_syncs + 1 if done >= 0 else 0
        else:
            # gaps between arrivals, to the nearest period (arrival jitter below half a
            # period is no loss), then the frames overdue by more than half a period since
            # the last arrival
            due = round((self.last_time_s - self.first_time_s) / self.period_s) + 1
            if now_s is not None:
                due += max(0, math.floor((now_s - self.last_time_s) / self.period_s - 0.5))
        return self.missing_closed + max(0, due - seen)

    @property
    def per_s(self) -> float:
        """The rate the schedule asks for."""
        return 1.0 / self.period_s


def expected_frames(contract: Contract, sync_period_s: float) -> dict[int, Expected]:
    """The cyclic frames of the contract (GenMsgCycleTime > 0, SYNC itself excepted), by ID."""
    expected: dict[int, Expected] = {}
    for codec in contract.codecs:
        cycle_ms = contract.cycle_time_ms(codec.name)
        if cycle_ms <= 0 or codec.name == "SYNC":
            continue
        every_n = sync_multiple(contract, codec.name)
        period_s = every_n * sync_period_s if every_n else cycle_ms / 1e3
        head, _, node = codec.name.rpartition("_N")
        node_id = int(node) if head and node.isdigit() else None
        expected[codec.frame_id] = Expected(codec.frame_id, codec.name, node_id, every_n,
                                            period_s, codec.name.startswith("HEARTBEAT"))
    return expected


class FrameCounts(Protocol):
    """What :func:`frame_rows` reads of a bus model (the dashboard's ``BusModel``)."""

    contract: Contract
    bitrate_bit_s: int
    totals: dict[int, int]
    dlc: dict[int, int]
    malformed: dict[int, int]
    expected: dict[int, Expected]
    sync: SyncStats


def frame_rows(model: FrameCounts, rates: dict[int, float], now_s: float | None
               ) -> tuple[FrameRow, ...]:
    """One row per COB-ID seen or expected, by ID."""
    contract, bitrate = model.contract, model.bitrate_bit_s
    keys = sorted(set(model.totals) | set(model.expected))
    rows = []
    for key in keys:
        total = model.totals.get(key, 0)
        codec = None if key >> 31 else contract.codec_for_id(key)
        dlc = model.dlc.get(key, codec.length if codec is not None and total else None)
        rate = rates.get(key, 0.0)
        expected = model.expected.get(key)
        worst_bits = frame_bits_worst_case(min(dlc, 8)) if dlc is not None else 0
        worst_pct = 100.0 * rate * worst_bits / bitrate
        rows.append(FrameRow(
            frame_id=key,
            name=codec.name if codec is not None else "?",
            dlc=dlc,
            frames_per_s=rate,
            total=total,
            worst_pct=worst_pct,
            expected_per_s=expected.per_s if expected is not None else None,
            missing=expected.missing(total, model.sync.count, now_s) if expected else 0,
            late=expected.late if expected else 0,
            duplicates=expected.duplicates if expected else 0,
            malformed=model.malformed.get(key, 0),
        ))
    return tuple(rows)
