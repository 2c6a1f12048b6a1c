"""Broaching force (DESIGN §5): teeth engage one by one while the ram moves up.

Per tooth, the full-engagement force is ``Kw · kc(h) · b · h`` with ``kc(h) = kc1.1 · h^(−mc)``
(h and b in mm, kc in N/mm²), times a seeded per-tooth scatter factor. The position and
velocity dependence lives in the numba kernel :func:`cutting_force_n`; how steeply a tooth's
force builds up is the calibration parameter ``BroachParams.engage_ramp_m`` (the tooth
engagement ramp, its sensitivity in docs/plant.md).
"""

from __future__ import annotations

import math

import numpy as np

from drive_emulator.plant.checks import PlantParameterError
from drive_emulator.plant.kernel import FloatArray, cutting_force_n
from drive_emulator.plant.params import BroachParams, WorkpieceParams

__all__ = ["CuttingLoad", "cutting_force_n", "nominal_tooth_forces_n", "tooth_forces_n"]


def nominal_tooth_forces_n(broach: BroachParams, workpiece: WorkpieceParams) -> FloatArray:
    """Returns the per-tooth full-engagement force without scatter, first tooth first."""
    rise_mm = np.asarray(broach.tooth_rises_m(), dtype=np.float64) * 1e3
    cutting = rise_mm > 0.0
    # kc(h) = kc1.1 · h^(−mc); a sizing tooth (h = 0) carries no force.
    kc_n_mm2 = np.where(
        cutting,
        broach.kc11_n_mm2 * np.power(np.where(cutting, rise_mm, 1.0), -broach.kc_exponent),
        0.0,
    )
    width_mm = broach.width_m * 1e3
    forces: FloatArray = workpiece.material_factor * kc_n_mm2 * width_mm * rise_mm
    return forces


def tooth_forces_n(broach: BroachParams, workpiece: WorkpieceParams, seed: int) -> FloatArray:
    """Returns the per-tooth full-engagement force of one part, scattered by ``seed``.

    The scatter factor of each tooth is ``max(0, 1 + σ·z)``, ``z`` standard normal from
    ``numpy.random.Generator(PCG64(seed))``, so the same seed gives the same forces.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise PlantParameterError("seed", f"seed must be an int >= 0, got {seed!r}")
    nominal = nominal_tooth_forces_n(broach, workpiece)
    rng = np.random.Generator(np.random.PCG64(seed))
    scatter = 1.0 + workpiece.tooth_scatter * rng.standard_normal(nominal.shape[0])
    forces: FloatArray = nominal * np.maximum(scatter, 0.0)
    return forces


class CuttingLoad:
    """The cutting load of one part on the main axis.

    Args:
        broach: Broach geometry and cutting law; defaults to :class:`BroachParams`.
        workpiece: The part; defaults to :class:`WorkpieceParams`.
        seed: Seed of the per-tooth scatter.
        extra_force_n: Additional resistance to upward ram motion (e.g. a tool jam), N.
    """

    __slots__ = ("_broach", "_extra_force_n", "_seed", "_tooth_forces_n", "_workpiece")

    def __init__(
        self,
        broach: BroachParams | None = None,
        workpiece: WorkpieceParams | None = None,
        seed: int = 0,
        extra_force_n: float = 0.0,
    ) -> None:
        self._broach = broach if broach is not None else BroachParams()
        self._workpiece = workpiece if workpiece is not None else WorkpieceParams()
        if 2.0 * self._broach.engage_ramp_m > self._workpiece.length_m:
            raise PlantParameterError(
                "engage_ramp_m",
                f"BroachParams.engage_ramp_m ({self._broach.engage_ramp_m:g}) must not exceed "
                f"half of WorkpieceParams.length_m ({self._workpiece.length_m:g})",
            )
        forces = tooth_forces_n(self._broach, self._workpiece, seed)
        forces.setflags(write=False)
        self._tooth_forces_n = forces
        self._seed = seed
        self._extra_force_n = 0.0
        self.extra_force_n = extra_force_n

    @property
    def broach(self) -> BroachParams:
        """Broach geometry and cutting law."""
        return self._broach

    @property
    def workpiece(self) -> WorkpieceParams:
        """The part being cut."""
        return self._workpiece

    @property
    def seed(self) -> int:
        """Seed of the per-tooth scatter."""
        return self._seed

    @property
    def tooth_forces_n(self) -> FloatArray:
        """Per-tooth full-engagement force, N (read-only array)."""
        return self._tooth_forces_n

    @property
    def extra_force_n(self) -> float:
        """Additional resistance to upward ram motion anywhere on the stroke, N (>= 0)."""
        return self._extra_force_n

    @extra_force_n.setter
    def extra_force_n(self, value: float) -> None:
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not (math.isfinite(value) and value >= 0.0)
        ):
            raise PlantParameterError(
                "extra_force_n", f"extra_force_n must be a finite number >= 0, got {value!r}"
            )
        self._extra_force_n = float(value)

    @property
    def start_position_m(self) -> float:
        """Ram position where the first tooth touches the part."""
        return self._broach.first_tooth_position_m

    @property
    def end_position_m(self) -> float:
        """Ram position where the last tooth leaves the part."""
        broach = self._broach
        return (
            broach.first_tooth_position_m
            + (broach.tooth_count - 1) * broach.pitch_m
            + self._workpiece.length_m
        )

    def force_n(self, position_m: float, velocity_m_s: float) -> float:
        """Returns the cutting force at a ram position and velocity, extra force included."""
        broach = self._broach
        teeth = cutting_force_n(
            position_m,
            velocity_m_s,
            self._tooth_forces_n,
            broach.first_tooth_position_m,
            broach.pitch_m,
            self._workpiece.length_m,
            broach.engage_ramp_m,
            broach.onset_speed_m_s,
        )
        if velocity_m_s <= 0.0 or self._extra_force_n == 0.0:
            return float(teeth)
        gate = min(velocity_m_s / broach.onset_speed_m_s, 1.0)
        return float(teeth + self._extra_force_n * gate)
