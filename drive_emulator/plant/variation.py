"""Scale factors on an axis's plant, for robustness runs and tuning scenarios."""

from __future__ import annotations

from dataclasses import dataclass, replace

from drive_emulator.plant.checks import PlantParameterError
from drive_emulator.plant.params import AxisParams


@dataclass(frozen=True)
class PlantVariation:
    """Scale factors on the cutting axis's plant (1.0 = nominal).

    Attributes:
        mass: moving mass of the ram, tool and workpiece.
        friction: every friction term (motor Coulomb, static, viscous; guide).
        stiffness: axial stiffness of the screw at every nut position (damping scaled to
            keep ζ).
        tooth_scatter: relative standard deviation of the per-tooth force (absolute, not a
            factor; None keeps the workpiece default).
    """

    mass: float = 1.0
    friction: float = 1.0
    stiffness: float = 1.0
    tooth_scatter: float | None = None

    def __post_init__(self) -> None:
        for name in ("mass", "friction", "stiffness"):
            if not getattr(self, name) > 0:
                raise PlantParameterError(
                    name, f"plant variation {name} must be > 0, got {getattr(self, name)}")

    def apply(self, axis: AxisParams) -> AxisParams:
        """The axis with these factors applied."""
        f = self.friction
        return replace(
            axis,
            moving_mass_kg=axis.moving_mass_kg * self.mass,
            stiffness_n_m=axis.stiffness_n_m * self.stiffness,
            shaft_rigidity_n=axis.shaft_rigidity_n * self.stiffness,
            damping_n_s_m=axis.damping_n_s_m * (self.stiffness * self.mass) ** 0.5,
            coulomb_torque_nm=axis.coulomb_torque_nm * f,
            static_torque_nm=axis.static_torque_nm * f,
            viscous_nm_s_rad=axis.viscous_nm_s_rad * f,
            guide_friction_coefficient=axis.guide_friction_coefficient * f,
            guide_friction_offset_n=axis.guide_friction_offset_n * f,
        )
