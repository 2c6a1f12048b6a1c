"""Scenario sets: the nominal machine plus seeded draws of plant, material and scatter.

A tuning set holds the nominal machine and draws inside the ranges a builder expects
(mass ± 30 %, friction ± 50 %, stiffness ± 40 %, material factor 0.8–1.3, per-tooth scatter
up to 8 %). A held-out set is drawn from another random stream over wider ranges, so a
controller tuned on one set is judged on machines it never saw.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.lockstep import BenchOptions, PlantVariation

FULL_STROKE_MM = 1235.0
TUNING_STREAM = 0
HOLDOUT_STREAM = 1
DEFAULT_TOOTH_SCATTER = 0.03
"""Relative std of the per-tooth force of the nominal workpiece (WorkpieceParams)."""


@dataclass(frozen=True)
class Ranges:
    """Uniform ranges of a scenario draw (plant factors, material factor, tooth scatter)."""

    mass: tuple[float, float]
    friction: tuple[float, float]
    stiffness: tuple[float, float]
    material_factor: tuple[float, float]
    tooth_scatter: tuple[float, float]


TUNING_RANGES = Ranges(
    mass=(0.7, 1.3), friction=(0.5, 1.5), stiffness=(0.6, 1.4),
    material_factor=(0.8, 1.3), tooth_scatter=(0.0, 0.08),
)
HOLDOUT_RANGES = Ranges(
    mass=(0.6, 1.4), friction=(0.3, 1.8), stiffness=(0.5, 1.5),
    material_factor=(0.7, 1.4), tooth_scatter=(0.0, 0.12),
)


@dataclass(frozen=True)
class Scenario:
    """One machine and workpiece a controller is run on.

    Attributes:
        name: short label (``nominal``, ``tune-1``, ``holdout-3``).
        seed: seed of the workpiece's per-tooth scatter.
        stroke_mm: main stroke, mm (stroke only, no machine cycle).
        material_factor: workpiece material factor Kw.
        plant: plant variation of the main axis.
    """

    name: str
    seed: int
    stroke_mm: float
    material_factor: float = 1.0
    plant: PlantVariation = field(default_factory=PlantVariation)

    def key(self) -> str:
        """A text that identifies the scenario's content (for the evaluation cache)."""
        p = self.plant
        return (f"{self.name}|{self.seed}|{self.stroke_mm!r}|{self.material_factor!r}|"
                f"{p.mass!r}|{p.friction!r}|{p.stiffness!r}|{p.tooth_scatter!r}")

    def options(self) -> BenchOptions:
        """The bench run of this scenario (main stroke alone, nothing written)."""
        return BenchOptions(seed=self.seed, stroke_mm=self.stroke_mm,
                            material_factor=self.material_factor, plant=self.plant,
                            machine_cycle=False, out_dir=None)

    def describe(self) -> dict[str, float | int | str]:
        """The scenario as plain values, for reports."""
        p = self.plant
        return {
            "name": self.name, "seed": self.seed, "stroke_mm": self.stroke_mm,
            "material_factor": self.material_factor, "mass": p.mass,
            "friction": p.friction, "stiffness": p.stiffness,
            "tooth_scatter": DEFAULT_TOOTH_SCATTER if p.tooth_scatter is None
            else p.tooth_scatter,
        }


def nominal(seed: int, stroke_mm: float) -> Scenario:
    """The nominal machine and workpiece."""
    return Scenario("nominal", seed, stroke_mm)


def draw(name: str, rng: np.random.Generator, stroke_mm: float, ranges: Ranges) -> Scenario:
    """One scenario drawn uniformly inside ``ranges``."""

    def uniform(bounds: tuple[float, float]) -> float:
        return float(rng.uniform(*bounds))

    plant = PlantVariation(mass=uniform(ranges.mass), friction=uniform(ranges.friction),
                           stiffness=uniform(ranges.stiffness),
                           tooth_scatter=uniform(ranges.tooth_scatter))
    material = uniform(ranges.material_factor)
    seed = int(rng.integers(1, 2**31))
    return Scenario(name, seed, stroke_mm, material, plant)


def tuning_scenarios(count: int, seed: int = 1, stroke_mm: float = 400.0) -> tuple[Scenario, ...]:
    """``count`` tuning scenarios: the nominal machine, then draws in :data:`TUNING_RANGES`."""
    if count < 1:
        raise ValueError(f"the tuning set needs at least 1 scenario, got {count}")
    rng = np.random.default_rng([seed, TUNING_STREAM])
    draws = [draw(f"tune-{k}", rng, stroke_mm, TUNING_RANGES) for k in range(1, count)]
    return (nominal(seed, stroke_mm), *draws)


def holdout_scenarios(count: int, seed: int = 1,
                      stroke_mm: float = FULL_STROKE_MM) -> tuple[Scenario, ...]:
    """``count`` held-out draws in :data:`HOLDOUT_RANGES`, from a stream tuning never uses."""
    if count < 1:
        raise ValueError(f"the held-out set needs at least 1 scenario, got {count}")
    rng = np.random.default_rng([seed, HOLDOUT_STREAM])
    return tuple(draw(f"holdout-{k}", rng, stroke_mm, HOLDOUT_RANGES)
                 for k in range(1, count + 1))
