"""Drive units to SI through the CiA 402 factor group (0x608F, 0x6091, 0x6092, 0x6076).

The machine description gives each axis's factor group; the master checks it against the
drive's own objects at bring-up, and every tool converts through it, as with real drives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from dbc.errors import ContractError

__all__ = ["FACTOR_GROUP_OBJECTS", "AxisScaling"]

FACTOR_GROUP_OBJECTS = (
    ("encoder_increments", 0x608F, 1), ("encoder_motor_revs", 0x608F, 2),
    ("gear_motor_revs", 0x6091, 1), ("gear_shaft_revs", 0x6091, 2),
    ("feed_um", 0x6092, 1), ("feed_shaft_revs", 0x6092, 2),
    ("rated_torque_mnm", 0x6076, 0),
)
"""Each field of :class:`AxisScaling` and the object (index, sub-index) that holds it."""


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
        rated_torque_mnm: 0x6076, mN·m: the reference of every per-mille torque value.
    """

    encoder_increments: int
    feed_um: int
    rated_torque_mnm: int
    encoder_motor_revs: int = 1
    gear_motor_revs: int = 1
    gear_shaft_revs: int = 1
    feed_shaft_revs: int = 1

    def __post_init__(self) -> None:
        for name, _, _ in FACTOR_GROUP_OBJECTS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ContractError(f"{name} must be a positive integer, got {value!r}")

    @cached_property
    def metres_per_increment(self) -> float:
        """Load travel per encoder increment, m (the factor group is fixed: computed once)."""
        motor_revs_per_inc = self.encoder_motor_revs / self.encoder_increments
        shaft_revs_per_motor_rev = self.gear_shaft_revs / self.gear_motor_revs
        feed_m_per_shaft_rev = self.feed_um * 1e-6 / self.feed_shaft_revs
        return motor_revs_per_inc * shaft_revs_per_motor_rev * feed_m_per_shaft_rev

    @property
    def increments_per_motor_rev(self) -> float:
        """Encoder increments per motor revolution."""
        return self.encoder_increments / self.encoder_motor_revs

    @property
    def metres_per_motor_radian(self) -> float:
        """Load travel per motor radian, m/rad (the screw ratio r)."""
        return self.metres_per_increment * self.increments_per_motor_rev / (2 * math.pi)

    @property
    def gear_ratio(self) -> float:
        """Motor revolutions per output shaft revolution."""
        return self.gear_motor_revs / self.gear_shaft_revs

    @property
    def lead_m(self) -> float:
        """Load travel per output shaft revolution, m."""
        return self.feed_um * 1e-6 / self.feed_shaft_revs

    @property
    def rated_torque_nm(self) -> float:
        """Rated torque, N·m."""
        return self.rated_torque_mnm / 1000.0

    def increments_to_m(self, increments: float) -> float:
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

    def describe(self) -> str:
        """``5e-09 m per inc (1,000,000 inc/rev, gear 5:1, lead 25 mm), rated 75 N*m``."""
        gear = ("direct drive" if self.gear_ratio == 1
                else f"gear {self.gear_motor_revs}:{self.gear_shaft_revs}")
        return (f"{self.metres_per_increment:g} m per inc ({self.increments_per_motor_rev:,.0f} "
                f"inc/rev, {gear}, lead {self.lead_m * 1e3:g} mm), rated "
                f"{self.rated_torque_nm:g} N*m")
