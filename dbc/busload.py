"""Bus load of a frame schedule on classical CAN with 11-bit identifiers."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from dbc.contract import Contract
from dbc.errors import ContractError

__all__ = [
    "BusLoad",
    "BusLoadRow",
    "ScheduledFrame",
    "bus_load",
    "default_schedule",
    "frame_bits_nominal",
    "frame_bits_worst_case",
    "sync_multiple",
]

MAX_DATA_BYTES = 8
MAX_STANDARD_ID = 0x7FF
MAX_EVERY_N_SYNCS = 240
"""CiA 301: a synchronous PDO goes out every 1..240 SYNCs (its transmission type)."""


def sync_multiple(contract: Contract, name: str) -> int | None:
    """SYNCs between two sends of a SYNC-synchronous frame, None for other frames."""
    transmission = contract.transmission_type(name)
    if transmission is not None and 1 <= transmission <= MAX_EVERY_N_SYNCS:
        return transmission
    return None


def _check_data_bytes(data_bytes: int, what: str) -> None:
    if not isinstance(data_bytes, int) or not 0 <= data_bytes <= MAX_DATA_BYTES:
        raise ContractError(f"{what}: {data_bytes!r} data bytes is outside 0..{MAX_DATA_BYTES}")


def frame_bits_worst_case(data_bytes: int) -> int:
    """Bits on the wire of an 11-bit data frame with worst-case bit stuffing.

    `34 + 8n + floor((33 + 8n) / 4) + 13`: 55 bits for n = 0, 135 for n = 8
    (frame, stuffing over the 33 + 8n stuffable bits, CRC delimiter, ACK, EOF
    and the 3-bit intermission).

    Raises:
        ContractError: `data_bytes` outside 0..8.
    """
    _check_data_bytes(data_bytes, "frame")
    return 34 + 8 * data_bytes + (33 + 8 * data_bytes) // 4 + 13


def frame_bits_nominal(data_bytes: int) -> int:
    """Bits on the wire of an 11-bit data frame without stuffing: `47 + 8n`.

    Raises:
        ContractError: `data_bytes` outside 0..8.
    """
    _check_data_bytes(data_bytes, "frame")
    return 47 + 8 * data_bytes


@dataclass(frozen=True)
class ScheduledFrame:
    """A frame sent periodically.

    Attributes:
        name: Frame name.
        frame_id: 11-bit arbitration ID.
        data_bytes: DLC, 0..8.
        period_s: Send period in seconds, > 0.
    """

    name: str
    frame_id: int
    data_bytes: int
    period_s: float

    def __post_init__(self) -> None:
        _check_data_bytes(self.data_bytes, f"frame {self.name}")
        if not 0 <= self.frame_id <= MAX_STANDARD_ID:
            raise ContractError(
                f"frame {self.name}: ID 0x{self.frame_id:X} is not an 11-bit identifier"
            )
        if not (self.period_s > 0 and math.isfinite(self.period_s)):
            raise ContractError(f"frame {self.name}: period {self.period_s!r} s must be > 0")


@dataclass(frozen=True)
class BusLoadRow:
    """What one scheduled frame costs.

    Attributes:
        frame: The scheduled frame.
        frames_per_s: Send rate.
        nominal_bit_s: Bits per second without stuffing.
        worst_case_bit_s: Bits per second with worst-case stuffing.
        worst_case_pct: Worst-case share of the bitrate, in percent.
    """

    frame: ScheduledFrame
    frames_per_s: float
    nominal_bit_s: float
    worst_case_bit_s: float
    worst_case_pct: float


@dataclass(frozen=True)
class BusLoad:
    """What a whole schedule costs.

    Attributes:
        rows: One row per scheduled frame, in schedule order.
        bitrate_bit_s: Bus bitrate.
        nominal_pct: Load without stuffing, in percent of the bitrate.
        worst_case_pct: Load with worst-case stuffing, in percent of the bitrate.
    """

    rows: tuple[BusLoadRow, ...]
    bitrate_bit_s: int
    nominal_pct: float
    worst_case_pct: float

    def table(self) -> str:
        """The rows and totals as a fixed-width text table."""
        lines = [f"{'frame':<16} {'ID':>5} {'DLC':>3} {'period ms':>9} {'bit/s':>9} {'worst %':>8}"]
        for row in self.rows:
            frame, period_ms = row.frame, row.frame.period_s * 1e3
            lines.append(
                f"{frame.name:<16} {frame.frame_id:>#5x} {frame.data_bytes:>3} {period_ms:>9g} "
                f"{row.worst_case_bit_s:>9.0f} {row.worst_case_pct:>8.2f}"
            )
        lines.append(
            f"total at {self.bitrate_bit_s} bit/s: nominal {self.nominal_pct:.2f} %, "
            f"worst case {self.worst_case_pct:.2f} %"
        )
        return "\n".join(lines)


def default_schedule(contract: Contract) -> list[ScheduledFrame]:
    """Every frame of the contract with a GenMsgCycleTime above 0, in DBC order."""
    schedule = []
    for codec in contract.codecs:
        cycle_time_ms = contract.cycle_time_ms(codec.name)
        if cycle_time_ms > 0:
            schedule.append(
                ScheduledFrame(codec.name, codec.frame_id, codec.length, cycle_time_ms / 1e3)
            )
    return schedule


def bus_load(schedule: Iterable[ScheduledFrame], bitrate_bit_s: int = 1_000_000) -> BusLoad:
    """Nominal and worst-case load of a schedule.

    Args:
        schedule: The periodic frames.
        bitrate_bit_s: Bus bitrate, > 0.

    Raises:
        ContractError: A non-positive bitrate, or a frame with a bad DLC or period.
    """
    if not (bitrate_bit_s > 0 and math.isfinite(bitrate_bit_s)):
        raise ContractError(f"bitrate {bitrate_bit_s!r} bit/s must be > 0")
    rows = []
    for frame in schedule:
        frames_per_s = 1.0 / frame.period_s
        worst_case_bit_s = frames_per_s * frame_bits_worst_case(frame.data_bytes)
        rows.append(
            BusLoadRow(
                frame=frame,
                frames_per_s=frames_per_s,
                nominal_bit_s=frames_per_s * frame_bits_nominal(frame.data_bytes),
                worst_case_bit_s=worst_case_bit_s,
                worst_case_pct=100.0 * worst_case_bit_s / bitrate_bit_s,
            )
        )
    nominal_bit_s = sum(row.nominal_bit_s for row in rows)
    worst_case_bit_s = sum(row.worst_case_bit_s for row in rows)
    return BusLoad(
        rows=tuple(rows),
        bitrate_bit_s=bitrate_bit_s,
        nominal_pct=100.0 * nominal_bit_s / bitrate_bit_s,
        worst_case_pct=100.0 * worst_case_bit_s / bitrate_bit_s,
    )
