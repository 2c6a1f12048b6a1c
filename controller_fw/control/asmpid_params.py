"""The parameters of the adaptive sliding-mode PID (:mod:`controller_fw.control.asmpid`): the
dataclass the configuration file's ``[controller.asmpid]`` table is read into, its ranges and
b(X) of the main axis.

Kept apart from the law so that the law's module can be compiled (the optional compiled build)
while the configuration reader still reflects on these fields as a dataclass's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Final

from controller_fw.control.base import GAIN_MAX, RATE_MAX, TORQUE_MAX_PERMILLE, Range, check_ranges
from controller_fw.errors import ConfigError

Bounds = tuple[float, float]

B_MAIN_AXIS_MM_S2_PER_PERMILLE: Final = 2.003
"""b(X) of eqs. (10) and (18) on the main axis, mm/s² of ram per ‰ of rated torque.

With the rigid screw, ẍ = b·u − f with b = (T_rated/1000)·r/(J1 + m·r²/η): T_rated 75 N·m,
r = 0.025 m/(2π·5) = 7.958e-4 m/rad, J1 0.0291 kg·m², m 936.6 kg, η 0.855 in the cut:
0.075·7.958e-4/(0.0291 + 6.94e-4) m/s² = 2.003 mm/s² per ‰. The screw is linear, so b does
not depend on the state X here. ``tools.loop_analysis.LoopPlant.control_gain_mm_s2_per_permille``
computes it from the emulator's plant parameters (a test holds the two together); the
firmware does not import the emulator, so the number is restated here.
"""

_GAMMA_P: Final = 1.0 / B_MAIN_AXIS_MM_S2_PER_PERMILLE
"""γP: the adaptation rate that was 1 with b folded in as 1, over b (γ·b unchanged)."""

ASMPID_RANGES = {
    "lambda_1_s": Range(0.0, RATE_MAX, low_open=True),
    **dict.fromkeys(("kp0", "ki0", "kd0", "gamma_p", "gamma_i", "gamma_d"),
                    Range(0.0, GAIN_MAX)),
    "eta_permille": Range(0.0, TORQUE_MAX_PERMILLE),
    "boundary_layer_mm_s": Range(0.0, RATE_MAX, low_open=True, optional=True),
    "b_gain": Range(0.0, GAIN_MAX, low_open=True),
    "adaptation_dead_zone_mm_s": Range(0.0, RATE_MAX),
    "sigma_1_s": Range(0.0, RATE_MAX),
    "derivative_filter_hz": Range(0.0, RATE_MAX, low_open=True, optional=True),
    "torque_limit_permille": Range(0.0, TORQUE_MAX_PERMILLE, low_open=True),
}
"""The range of each numeric field of :class:`AsmpidParams` (each of the gain bounds: a
number or ±inf, low <= the initial gain <= high)."""


@dataclass(frozen=True)
class AsmpidParams:
    """ASMPID parameters: the design's starting point (DESIGN §6), at the common robustness.

    The gains come from the rule the PID's and the cascade's come from (``tools.loop_shape``,
    docs/control.md §2), on the linear loop with the adaptation frozen: the size puts the
    peak sensitivity at Ms = 1.80 over the cut, and the shape — λ = 52.8 s⁻¹,
    K̂I0 and K̂D0 over the proportional gain on s (K̂P0 + η/Φ = 113.5) 52.1 1/s and 0.71 ms —
    is the one with the smallest integrated error after a 13 kN load step among those with
    Mt ≤ 1.5. The proportional gain keeps the design's split between K̂P0 and the boundary
    layer's η/Φ (93 : 93.75, DESIGN §6) with η at 150 ‰ (the paper's bound on the
    disturbance), and the K̂P and K̂I bounds their ratio to the initial gains. On the model:
    40.0 Hz crossover, 45.5° phase margin, 7.8 dB gain margin, Ms 1.80 (at 123 Hz, near the
    axial mode), Mt 1.50. The design's own gains (λ 40, K̂P0 93, K̂I0 930, K̂D0 0.058, Φ 1.6)
    run a loop at Ms 2.71.

    γ is per unit of b: b(X) = 2.003 mm/s² per ‰ from the model (``b_gain``), the rates the
    old b = 1 gave over b, so that γ·b and the adaptation are as before.
    """

    lambda_1_s: float = 52.8
    kp0: float = 56.5
    ki0: float = 5910.0
    kd0: float = 0.0806
    eta_permille: float = 150.0
    boundary_layer_mm_s: float | None = 2.63
    gamma_p: float = _GAMMA_P
    gamma_i: float = 100.0 * _GAMMA_P
    gamma_d: float = 0.01 * _GAMMA_P
    b_gain: float = B_MAIN_AXIS_MM_S2_PER_PERMILLE
    adaptation_dead_zone_mm_s: float = 0.0
    kp_bounds: Bounds = (0.0, 605.0)
    ki_bounds: Bounds = (0.0, 39200.0)
    kd_bounds: Bounds = (0.0, 0.106)
    sigma_1_s: float = 0.0
    derivative_filter_hz: float | None = 200.0
    torque_limit_permille: float = 2800.0
    anti_windup: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, ASMPID_RANGES, "asmpid.")
        for name, initial in (("kp_bounds", self.kp0), ("ki_bounds", self.ki0),
                              ("kd_bounds", self.kd0)):
            low, high = getattr(self, name)
            if not low <= initial <= high:
                raise ConfigError(
                    f"asmpid.{name} {low, high} must contain the initial gain {initial}"
                )

    @classmethod
    def paper(cls, **overrides: Any) -> AsmpidParams:
        """The plain law of the paper: sgn(s), one γ (γP's), no dead zone, no leakage, raw
        ds/dt, no gain bounds, no anti-windup."""
        plain = cls(
            boundary_layer_mm_s=None,
            gamma_i=_GAMMA_P,
            gamma_d=_GAMMA_P,
            derivative_filter_hz=None,
            kp_bounds=(-math.inf, math.inf),
            ki_bounds=(-math.inf, math.inf),
            kd_bounds=(-math.inf, math.inf),
            anti_windup=False,
        )
        return replace(plain, **overrides)
