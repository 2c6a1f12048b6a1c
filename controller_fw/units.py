"""Drive units to SI through the CiA 402 factor group (0x608F, 0x6091, 0x6092).

The firmware never assumes a drive's scaling: it reads the factor group (or takes it from the
configuration that also writes it) and converts every value through it, as with real drives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from controller_fw.errors import ConfigError


@dataclass(frozen=True)
class AxisScaling:
    """Factor group of one axis.

    Attributes:
        encoder_increments: 0x608F:1, increments per ``encoder_motor_revs``.
        encoder_motor_revs: 0x608F:2.
        gear_motor_revs: 0x6091:1, motor revolutions per ``gear_shaft_revs``.
        gear_shaft_revs: 0x6091:2.
        feed_um: 0x6092:1, feed in micrometres per ``feed_shaft_revs``.
        feed_shaft_revs: 0x6092:2.
        rated_torque_mnm: 0x6076, the reference of every per-mille torque value.
    """

    encoder_increments: int
    encoder_motor_revs: int
    gear_motor_revs: int
    gear_shaft_revs: int
    feed_um: int
    feed_shaft_revs: int
    rated_torque_mnm: int

    def __post_init__(self) -> None:
        for name in (
            "encoder_increments",
            "encoder_motor_revs",
            "gear_motor_revs",
            "gear_shaft_revs",
            "feed_um",
            "feed_shaft_revs",
            "rated_torque_mnm",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ConfigError(f"factor group {name} must be a positive integer, got {value!r}")

    @cached_property
    def metres_per_increment(self) -> float:
        """Load travel per encoder increment, m (the factor group is fixed: computed once)."""
        motor_revs_per_inc = self.encoder_motor_revs / self.encoder_increments
        shaft_revs_per_motor_rev = self.gear_shaft_revs / self.gear_motor_revs
        feed_m_per_shaft_rev = self.feed_um * 1e-6 / self.feed_shaft_revs
        return motor_revs_per_inc * shaft_revs_per_motor_rev * feed_m_per_shaft_rev

    @property
    def metres_per_motor_radian(self) -> float:
        """Load travel per motor radian, m/rad (the screw ratio r)."""
        increments_per_rad = self.encoder_increments / self.encoder_motor_revs / (2 * math.pi)
        return self.metres_per_increment * increments_per_rad

    @property
    def rated_torque_nm(self) -> float:
        """Rated torque, N·m."""
        return self.rated_torque_mnm / 1000.0

    def increments_to_m(self, increments: int) -> float:
        """Convert a position in increments to metres of load travel."""
        return increments * self.metres_per_increment

    def m_to_increments(self, position_m: float) -> int:
        """Convert metres of load travel to the nearest increment."""
        return round(position_m / self.metres_per_increment)

    def permille_to_nm(self, torque_permille: float) -> float:
        """Convert per-mille of rated torque to N·m."""
        return torque_permille * self.rated_torque_mnm / 1_000_000.0

    def nm_to_permille(self, torque_nm: float) -> float:
        """Convert N·m to per-mille of rated torque (not rounded)."""
        return torque_nm * 1_000_000.0 / self.rated_torque_mnm


MAIN_AXIS_SCALING = AxisScaling(1_000_000, 1, 5, 1, 25_000, 1, 75_000)
"""Factory scaling of the main axis: 1e6 inc/rev, 5:1 gear, 25 mm lead, 75 N·m rated."""

LIFT_AXIS_SCALING = AxisScaling(1_000_000, 1, 1, 1, 20_000, 1, 22_000)
"""Factory scaling of the lift axis: 1e6 inc/rev, direct drive, 20 mm lead, 22 N·m rated."""
