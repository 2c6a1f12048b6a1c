"""The interface every position controller of the main axis implements.

Controllers are pure objects in the style of a discrete PID: they hold only their own state,
take the sample time explicitly and do no I/O. Positions are in mm of ram travel (measured on
the motor encoder through the factor group), the output is torque in per-mille of the drive's
rated torque, ready for 0x6071.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final, NamedTuple, Protocol

from controller_fw.errors import ConfigError


class Setpoint(NamedTuple):
    """Reference of one cycle: position mm, velocity mm/s, acceleration mm/s²."""

    position_mm: float
    velocity_mm_s: float
    acceleration_mm_s2: float


class ControlOutput(NamedTuple):
    """Result of one controller update (a named tuple: immutable, and built every cycle at a
    third of a frozen dataclass's cost).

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
    return previous + low_pass_alpha(cutoff_hz, dt_s) * (sample - previous)


def low_pass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """The weight of a new sample in :func:`low_pass` (a step of ``dt_s``)."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


TORQUE_MAX_PERMILLE: Final = 32767.0
"""The largest torque command 0x6071 (INTEGER16, ‰ of rated torque) can carry."""

GAIN_MAX: Final = 1e9
"""Upper bound of a controller gain or adaptation rate (far above any stable loop's)."""

RATE_MAX: Final = 1e6
"""Upper bound of a rate, speed or corner frequency: 1/s, mm/s, Hz."""


@dataclass(frozen=True)
class Range:
    """The values a numeric setting may take: finite, ``low``..``high``.

    Attributes:
        low: the smallest value, included unless ``low_open``.
        high: the largest value, included.
        low_open: ``low`` itself is refused (the setting must be > ``low``).
        optional: None (``"none"`` in a file) is accepted too.
    """

    low: float
    high: float
    low_open: bool = False
    optional: bool = False

    def contains(self, value: float | None) -> bool:
        """``value`` is in the range (NaN and ±inf never are)."""
        if value is None:
            return self.optional
        if not math.isfinite(value) or value > self.high:
            return False
        return value > self.low if self.low_open else value >= self.low

    def text(self) -> str:
        """The range in words, as the reference and the error messages give it."""
        words = f"{self._low_text()} and <= {_number_text(self.high)}"
        return words + (', or "none"' if self.optional else "")

    def refusal(self, value: float | None) -> str:
        """Why ``value`` is not in the range: the bound it breaks, or that it is not finite."""
        if value is None:
            return "must be a number, got None"
        if not math.isfinite(value):
            return f"must be a finite number, {self.text()}, got {value!r}"
        if value > self.high:
            return f"must be <= {_number_text(self.high)}, got {value!r}"
        return f"must be {self._low_text()}, got {value!r}"

    def _low_text(self) -> str:
        return f"{'>' if self.low_open else '>='} {_number_text(self.low)}"


def _number_text(value: float) -> str:
    return f"{value:g}".replace("e+0", "e").replace("e+", "e")


def check_ranges(params: object, ranges: Mapping[str, Range], prefix: str = "") -> None:
    """Refuse the first field of ``params`` outside its range, naming ``prefix`` + field.

    Raises:
        ConfigError: ``<prefix><field> must be <the bound it breaks>, got <value>``.
    """
    for name, allowed in ranges.items():
        value = getattr(params, name)
        if not allowed.contains(value):
            raise ConfigError(f"{prefix}{name} {allowed.refusal(value)}")
