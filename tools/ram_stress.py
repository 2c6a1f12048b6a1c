"""The ram body's stress from the screw force: a section model with its assumptions stated.

Model (E). The ball-screw nut drives the ram body; the workpiece on its jig, and with it the
cutting force, sits on the broach axis, ``e`` (the pull offset) from the screw axis. The ram
body's section between the nut and the jig carries the screw force ``F`` as

    σ = F / A + F·e / W,   W = I / (h/2)   (axial + bending, elastic, nominal)

with the section a closed rectangular box (thin plates welded into a tube, wall ``t``) whose
outer width and depth are those of the ram body. The bending takes the whole screw force at
the offset (the cutting force alone is offset, the ram's weight and inertia act nearer the
screw: conservative), about the section's weaker axis (the offset is taken across the
smaller dimension, the depth ``h``). The linear guides take the moment out of the body
above and below the section; the section itself carries it. No stress concentration, no
weld detail, no fatigue: a nominal stress, which a finite-element model exceeds at its
local peaks.

Dimensions. The paper gives the ram body's mass and principal moments of inertia (Table 2:
897.2 kg; 99.922, 106.038, 32.5 kg·m², P) but no drawing. A solid box with that mass and
those moments has sides ``a² = 6(Iyy + Izz − Ixx)/m`` and so on (:func:`equivalent_box`):
0.508 × 0.420 × 1.077 m, the long side along the stroke; the section takes the two short
sides as its width and depth (P-derived). A hollow body with the same moments is somewhat
smaller (a thin-walled square tube by up to 1/√2), which would raise σ in proportion.
Estimates (E): wall 25 mm (the box's walls then hold ≈ 41 % of the body's mass, the rest
being ribs, the nut housing, the jig seat and the guide blocks); pull offset 0.30 m (the nut
housing behind the body's back face, the broach on its centre line).

The paper's FEA peak (Table 3: 103.5 MPa at hot spot 1, node 3324, t = 1.8 s, P) is a
local peak of the flexible body, which the paper joins to the rest of the machine at two
connection points; a nominal section stress is far below it, and :func:`compare` states the
ratio instead of scaling one into the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

RAM_MASS_KG: Final = 897.2  # P: Table 2, ram body
RAM_INERTIA_KG_M2: Final = (99.922, 106.038, 32.5)  # P: Table 2, Ixx, Iyy, Izz
STEEL_DENSITY_KG_M3: Final = 7850.0  # E: structural steel
WALL_M: Final = 0.025  # E: plate of the box section
PULL_OFFSET_M: Final = 0.30  # E: screw axis to broach axis
PAPER_STRESS_MPA: Final = 103.5  # P: Table 3, hot spot 1 at t = 1.8 s
PAPER_LOAD_N: Final = 80e3  # P: the design broaching force of the FEA case


def equivalent_box(mass_kg: float, inertia_kg_m2: tuple[float, float, float]
                   ) -> tuple[float, float, float]:
    """Sides (x, y, z), m, of the solid box with this mass and these principal moments.

    ``Ixx = m(b² + c²)/12`` and so on, solved for ``a² = 6(Iyy + Izz − Ixx)/m``, ...

    Raises:
        ValueError: the moments are not those of any box (a side squared ≤ 0) or the mass is
            not positive.
    """
    if not mass_kg > 0:
        raise ValueError(f"mass must be positive, got {mass_kg}")
    ixx, iyy, izz = inertia_kg_m2
    squares = (6 * (iyy + izz - ixx) / mass_kg, 6 * (ixx + izz - iyy) / mass_kg,
               6 * (ixx + iyy - izz) / mass_kg)
    if min(squares) <= 0:
        raise ValueError(f"moments {inertia_kg_m2} are not those of a box (triangle "
                         "inequality)")
    a, b, c = (math.sqrt(square) for square in squares)
    return a, b, c


@dataclass(frozen=True)
class RamSection:
    """A closed rectangular box section and the offset of the load from its centroid.

    Attributes:
        width_m: outer size along the bending axis, m.
        depth_m: outer size across it (the direction of the offset), m.
        wall_m: plate thickness, m.
        pull_offset_m: distance of the load's line from the centroid, m.
    """

    width_m: float
    depth_m: float
    wall_m: float
    pull_offset_m: float

    def __post_init__(self) -> None:
        if not (self.width_m > 0 and self.depth_m > 0 and self.pull_offset_m >= 0):
            raise ValueError(f"not a section: {self}")
        if not 0 < 2 * self.wall_m < min(self.width_m, self.depth_m):
            raise ValueError(f"wall {self.wall_m} m does not fit a {self.width_m} x "
                             f"{self.depth_m} m box")

    @property
    def area_m2(self) -> float:
        """Cross-section area, m²."""
        inner = (self.width_m - 2 * self.wall_m) * (self.depth_m - 2 * self.wall_m)
        return self.width_m * self.depth_m - inner

    @property
    def second_moment_m4(self) -> float:
        """Second moment of area about the bending axis, m⁴: ``(b·h³ − b_i·h_i³)/12``."""
        b, h, t = self.width_m, self.depth_m, self.wall_m
        return (b * h**3 - (b - 2 * t) * (h - 2 * t) ** 3) / 12

    @property
    def section_modulus_m3(self) -> float:
        """Elastic section modulus ``I/(h/2)``, m³."""
        return self.second_moment_m4 / (self.depth_m / 2)

    def stress(self, force_n: float) -> RamStress:
        """The nominal stresses under a screw force ``force_n`` (its magnitude is used)."""
        force = abs(force_n)
        axial = force / self.area_m2 / 1e6
        bending = force * self.pull_offset_m / self.section_modulus_m3 / 1e6
        return RamStress(force, axial, bending)

    def wall_mass_kg(self, length_m: float, density_kg_m3: float = STEEL_DENSITY_KG_M3
                     ) -> float:
        """Mass of the box's walls over ``length_m``, kg (a plausibility check)."""
        return self.area_m2 * length_m * density_kg_m3


@dataclass(frozen=True)
class RamStress:
    """Nominal stresses of a section under one force.

    Attributes:
        force_n: the screw force, N.
        axial_mpa: ``F/A``, MPa.
        bending_mpa: ``F·e/W`` at the outer fibre, MPa.
    """

    force_n: float
    axial_mpa: float
    bending_mpa: float

    @property
    def total_mpa(self) -> float:
        """Axial plus bending at the outer fibre on the tension side, MPa."""
        return self.axial_mpa + self.bending_mpa


def paper_ram_section(wall_m: float = WALL_M, pull_offset_m: float = PULL_OFFSET_M
                      ) -> RamSection:
    """The ram body's section: the equivalent box's two short sides (Table 2, P-derived),
    the offset across the smaller one, and the estimated wall and offset (E)."""
    sides = sorted(equivalent_box(RAM_MASS_KG, RAM_INERTIA_KG_M2))
    depth, width = sides[0], sides[1]
    return RamSection(width, depth, wall_m, pull_offset_m)


def ram_length_m() -> float:
    """The equivalent box's long side (along the stroke), m."""
    return max(equivalent_box(RAM_MASS_KG, RAM_INERTIA_KG_M2))


def compare(section: RamSection, load_n: float = PAPER_LOAD_N + RAM_MASS_KG * 9.81) -> float:
    """The paper's FEA peak over the section model's stress under the FEA's load case (the
    80 kN design force and the ram's weight): how far the FEA's local peak lies above the
    nominal stress."""
    return PAPER_STRESS_MPA / section.stress(load_n).total_mpa


def describe(section: RamSection) -> str:
    """The model and its figures in one line, for a report's basis column."""
    length = ram_length_m()
    share = section.wall_mass_kg(length) / RAM_MASS_KG * 100
    return (f"E: σ = F/A + F·e/W, closed box {section.width_m * 1e3:.0f} × "
            f"{section.depth_m * 1e3:.0f} mm (Table 2 mass and inertias, P-derived), wall "
            f"{section.wall_m * 1e3:.0f} mm (E, {share:.0f} % of the body's mass), pull "
            f"offset e = {section.pull_offset_m * 1e3:.0f} mm (E), weak axis, whole screw "
            f"force offset; A = {section.area_m2 * 1e4:.0f} cm², W = "
            f"{section.section_modulus_m3 * 1e6:.0f} cm³; nominal, no stress concentration")
