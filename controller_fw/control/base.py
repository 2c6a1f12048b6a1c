"""The interface every position controller of the main axis implements.

Controllers are pure objects in the style of a discrete PID: they hold only their own state,
take the sample time explicitly and do no I/O. Positions are in mm of ram travel (measured on
the motor encoder through the factor group), the output is torque in per-mille of the drive's
rated torque, ready for 0x6071.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Reference of one cycle: position mm, velocity mm/s, acceleration mm/s²."""

    position_mm: float
    velocity_mm_s: float
    acceleration_mm_s2: float


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """Result of one controller update.

    Attributes:
        torque_permille: the saturated command for 0x6071.
        saturated: the unsaturated command exceeded the torque limit this cycle.
        error_mm: tracking error e = x_d - x.
    """

    torque_permille: float
    saturated: bool
    error_mm: float


class PositionController(Protocol):
    """One update per control cycle; ``reset`` re-arms it at a measured position."""

    name: str

    def reset(self, position_mm: float) -> None:
        """Clear the dynamic state; the next update starts from ``position_mm``."""
        ...

    def update(
        self, setpoint: Setpoint, position_mm: float, velocity_mm_s: float, dt_s: float
    ) -> ControlOutput:
        """Compute the torque command for one cycle of length ``dt_s``."""
        ...

    def internals(self) -> dict[str, float]:
        """Named internal signals of the last update, for telemetry."""
        ...


def clamp(value: float, low: float, high: float) -> float:
    """Limit ``value`` to ``[low, high]``."""
    return low if value < low else high if value > high else value


def low_pass(previous: float, sample: float, cutoff_hz: float, dt_s: float) -> float:
    """One step of a first-order low-pass filter with cut-off ``cutoff_hz``."""
    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)
    return previous + alpha * (sample - previous)
