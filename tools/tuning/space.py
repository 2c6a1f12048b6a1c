"""Parameter spaces of the controllers: which fields are tuned, their bounds and scale.

The optimiser works in the unit cube: coordinate ``u`` in [0, 1] maps to
``low · (high/low)^u`` on a log-scale dimension and to ``low + (high - low)·u`` on a linear
one. Every space is built by one rule, so each controller gets the same freedom: by default
gains range from a quarter to four times their default, adaptation rates from a tenth to ten
times (both factors can be changed, for every controller alike).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from controller_fw.control import (
    CONTROLLER_NAMES,
    AsmpidParams,
    CascadeParams,
    ControllerParams,
    PidParams,
)
from tools.errors import ToolError

UnitVector = npt.NDArray[np.float64]

GAIN_FACTOR = 4.0
"""Gains are searched from default / 4 to default × 4."""

RATE_FACTOR = 10.0
"""Adaptation rates are searched from default / 10 to default × 10."""


class SpaceError(ToolError, ValueError):
    """A parameter space or a point in it is not valid."""


@dataclass(frozen=True)
class Dimension:
    """One tuned field of a controller's parameter dataclass.

    Attributes:
        field: the field name in the parameter dataclass.
        low: lower bound, in the field's own unit.
        high: upper bound, in the field's own unit.
        log: search on a log scale (bounds must then be > 0).
    """

    field: str
    low: float
    high: float
    log: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise SpaceError(f"{self.field}: bounds must be finite with low < high, "
                             f"got {self.low}, {self.high}")
        if self.log and self.low <= 0:
            raise SpaceError(f"{self.field}: a log-scale dimension needs low > 0, got {self.low}")

    def value(self, unit: float) -> float:
        """The field value at unit coordinate ``unit`` (clipped to [0, 1])."""
        u = min(max(float(unit), 0.0), 1.0)
        if self.log:
            return float(self.low * (self.high / self.low) ** u)
        return float(self.low + (self.high - self.low) * u)

    def unit(self, value: float) -> float:
        """The unit coordinate of a field value (clipped to [0, 1])."""
        if self.log:
            u = math.log(value / self.low) / math.log(self.high / self.low)
        else:
            u = (value - self.low) / (self.high - self.low)
        return min(max(u, 0.0), 1.0)


def around(field: str, default: float, factor: float) -> Dimension:
    """A log-scale dimension from ``default / factor`` to ``default · factor``."""
    return Dimension(field, default / factor, default * factor)


@dataclass(frozen=True)
class ParameterSpace:
    """The tuned fields of one controller and the defaults of the fields left alone.

    Attributes:
        controller: ``"asmpid"``, ``"pid"`` or ``"cascade"``.
        dimensions: the tuned fields.
        base: the parameters every point starts from (the untuned fields keep these values).
    """

    controller: str
    dimensions: tuple[Dimension, ...]
    base: ControllerParams

    def __post_init__(self) -> None:
        names = {f.name for f in fields(self.base)}
        unknown = [d.field for d in self.dimensions if d.field not in names]
        if unknown:
            raise SpaceError(f"{self.controller}: no such parameter(s) {', '.join(unknown)}")

    @property
    def size(self) -> int:
        """Number of tuned fields."""
        return len(self.dimensions)

    @property
    def names(self) -> tuple[str, ...]:
        """The tuned field names, in order."""
        return tuple(d.field for d in self.dimensions)

    def values(self, unit: Sequence[float] | UnitVector) -> dict[str, float]:
        """Field values by name at a unit-cube point."""
        if len(unit) != self.size:
            raise SpaceError(f"{self.controller}: expected {self.size} coordinates, "
                             f"got {len(unit)}")
        return {d.field: d.value(u) for d, u in zip(self.dimensions, unit, strict=True)}

    def params(self, unit: Sequence[float] | UnitVector) -> ControllerParams:
        """The controller parameters at a unit-cube point (checked by the dataclass).

        The point of :meth:`start` gives ``base`` itself, not its round trip through the
        log scale, so the starting point is evaluated with exactly the base parameters.
        """
        if np.array_equal(np.asarray(unit, dtype=float), self.start()):
            return self.base
        return with_values(self.base, self.values(unit))

    def unit(self, params: ControllerParams) -> UnitVector:
        """The unit-cube point of a parameter set (clipped into the bounds)."""
        return np.array([d.unit(float(getattr(params, d.field))) for d in self.dimensions])

    def start(self) -> UnitVector:
        """The unit-cube point of the base parameters."""
        return self.unit(self.base)


ASMPID_GAIN_BOUNDS = {"kp0": "kp_bounds", "ki0": "ki_bounds", "kd0": "kd_bounds"}


def with_values(base: ControllerParams, values: Mapping[str, float]) -> ControllerParams:
    """``base`` with ``values`` set; ASMPID's gain bounds are widened to hold its initial gains."""
    changes: dict[str, Any] = dict(values)
    if isinstance(base, AsmpidParams):
        for gain, bounds in ASMPID_GAIN_BOUNDS.items():
            if gain in changes:
                low, high = getattr(base, bounds)
                changes[bounds] = (min(low, changes[gain]), max(high, changes[gain]))
    result: ControllerParams = replace(base, **changes)
    return result


def asmpid_space(base: AsmpidParams | None = None, gain: float = GAIN_FACTOR,
                 rate: float = RATE_FACTOR) -> ParameterSpace:
    """λ, K̂P0, K̂I0, K̂D0, η, Φ and γP/γI/γD of ASMPID (nine fields)."""
    p = base or AsmpidParams()
    if p.boundary_layer_mm_s is None:
        raise SpaceError("asmpid: tuning needs a boundary layer Φ (boundary_layer_mm_s)")
    dims = (
        around("lambda_1_s", p.lambda_1_s, gain),
        around("kp0", p.kp0, gain),
        around("ki0", p.ki0, gain),
        around("kd0", p.kd0, gain),
        around("eta_permille", p.eta_permille, gain),
        around("boundary_layer_mm_s", p.boundary_layer_mm_s, gain),
        around("gamma_p", p.gamma_p, rate),
        around("gamma_i", p.gamma_i, rate),
        around("gamma_d", p.gamma_d, rate),
    )
    return ParameterSpace("asmpid", dims, p)


def pid_space(base: PidParams | None = None, gain: float = GAIN_FACTOR,
              rate: float = RATE_FACTOR) -> ParameterSpace:
    """KP, KI and KD of the fixed-gain PID (``rate`` unused: it has no adaptation)."""
    p = base or PidParams()
    dims = (
        around("kp_permille_per_mm", p.kp_permille_per_mm, gain),
        around("ki_permille_per_mm_per_s", p.ki_permille_per_mm_per_s, gain),
        around("kd_permille_s_per_mm", p.kd_permille_s_per_mm, gain),
    )
    return ParameterSpace("pid", dims, p)


def cascade_space(base: CascadeParams | None = None, gain: float = GAIN_FACTOR,
                  rate: float = RATE_FACTOR) -> ParameterSpace:
    """kv, KVP, KVI and the inertia feed-forward J of the cascade (``rate`` unused)."""
    p = base or CascadeParams()
    dims = (
        around("kv_1_s", p.kv_1_s, gain),
        around("kvp_permille_s_per_mm", p.kvp_permille_s_per_mm, gain),
        around("kvi_permille_per_mm", p.kvi_permille_per_mm, gain),
        around("inertia_permille_per_mm_s2", p.inertia_permille_per_mm_s2, gain),
    )
    return ParameterSpace("cascade", dims, p)


def space_for(controller: str, base: ControllerParams | None = None,
              gain: float = GAIN_FACTOR, rate: float = RATE_FACTOR) -> ParameterSpace:
    """The parameter space of ``controller`` around ``base`` (or its defaults).

    Args:
        controller: ``"asmpid"``, ``"pid"`` or ``"cascade"``.
        base: the parameters the space is centred on.
        gain: gains range from ``default / gain`` to ``default · gain``.
        rate: adaptation rates range from ``default / rate`` to ``default · rate``.
    """
    if not (gain > 1 and rate > 1):
        raise SpaceError(f"range factors must be > 1, got gain {gain}, rate {rate}")
    if controller == "asmpid" and (base is None or isinstance(base, AsmpidParams)):
        return asmpid_space(base, gain, rate)
    if controller == "pid" and (base is None or isinstance(base, PidParams)):
        return pid_space(base, gain, rate)
    if controller == "cascade" and (base is None or isinstance(base, CascadeParams)):
        return cascade_space(base, gain, rate)
    if controller not in CONTROLLER_NAMES:
        raise SpaceError(f"controller must be one of {', '.join(CONTROLLER_NAMES)}, "
                         f"got {controller!r}")
    if controller == "asmpid-paper":
        raise SpaceError("asmpid-paper: the paper's plain law runs as written and has no "
                         "tuning space; tune asmpid (the same law with its practical parts)")
    raise SpaceError(f"{controller}: base parameters of the wrong type "
                     f"{type(base).__name__}")
