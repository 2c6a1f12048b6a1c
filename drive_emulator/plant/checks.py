"""What the plant's parameters and arguments must be, and the errors that say they are not."""

from __future__ import annotations

import math

from drive_emulator.errors import EmulatorError

__all__ = ["PlantError", "PlantParameterError", "finite", "in_range"]


class PlantError(EmulatorError):
    """Root of the errors raised by the plant (under the emulator's root)."""


class PlantParameterError(PlantError, ValueError):
    """A parameter or argument has an invalid value.

    Attributes:
        field_name: Name of the offending field or argument.
    """

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(message)
        self.field_name = field_name


def finite(owner: str, name: str, value: object) -> float:
    """Returns ``value`` as a finite float or raises naming ``owner.name``."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise PlantParameterError(name, f"{owner}.{name} must be a finite number, got {value!r}")
    return float(value)


def in_range(
    owner: str,
    name: str,
    value: object,
    low: float,
    high: float = math.inf,
    *,
    low_open: bool = False,
) -> None:
    """Raises unless ``low <= value <= high`` (``low < value`` when ``low_open``)."""
    number = finite(owner, name, value)
    too_low = number <= low if low_open else number < low
    if too_low or number > high:
        left = "(" if low_open else "["
        right = "]" if math.isfinite(high) else ")"
        raise PlantParameterError(
            name, f"{owner}.{name} must be in {left}{low:g}, {high:g}{right}, got {value!r}"
        )
