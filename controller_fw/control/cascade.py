"""The industrial cascade, the second baseline against ASMPID.

Per cycle of length dt (positions mm, velocities mm/s, u in per-mille of rated torque)::

    e     = x_d - x                                    position loop (P)
    v_ref = kv·e + g_v·v_d                             velocity feed-forward g_v
    e_v   = v_ref - v_f                                v_f: measured velocity, optionally filtered
    u_fb  = KVP·e_v + KVI·∫e_v dt                      velocity loop (PI)
    u_ff  = J·a_d + u_load                             acceleration and static-load feed-forward
    u     = clamp(u_fb + u_ff, ±torque_limit)

J is the inertia estimate in ‰ per mm/s² of ram acceleration, ``u_load`` the static load
(gravity of the ram, up positive). Anti-windup is conditional integration: while the command
is saturated and e_v pushes further into the limit, ∫e_v is held.

The feedback part is a PID on e with P = KVP·kv + KVI, D = KVP and I = KVI·kv; the cascade adds
the feed-forwards, which is what makes it the standard of machine-tool axes.

Default gains: the common rule of the three laws (``tools.loop_shape``, docs/control.md §2):
the velocity loop's gain that puts the peak sensitivity at Ms = 1.80 over the cut (KVP 116,
KVI 4940), and the shape (position loop kv = 42.7 1/s, Tn = KVP/KVI = 23.5 ms) with the
smallest integrated error after a 13 kN load step among those with Mt ≤ 1.5. On the model:
39.3 Hz crossover, 40.4° phase margin, 9.5 dB gain margin, Ms 1.80, Mt 1.50.
Feed-forwards from the plant data: J = (J1 + m·r²/η)·(10⁻³ m/mm)/(r·0.075 N·m) =
(0.0291 + 936.6·(7.958e-4)²/0.855)/(7.958e-4 · 75) ≈ 0.50 ‰ per mm/s², and the ram's weight
m·g·r/η = 936.6·9.81·7.958e-4/0.855 N·m ≈ 114 ‰.
"""

from __future__ import annotations

from dataclasses import dataclass

from controller_fw.control.base import (
    GAIN_MAX,
    RATE_MAX,
    TORQUE_MAX_PERMILLE,
    ControlOutput,
    Range,
    Setpoint,
    check_ranges,
    clamp,
    low_pass,
)
from controller_fw.errors import ConfigError

FEEDFORWARD_GAIN_MAX = 10.0
"""Upper bound of the velocity feed-forward share g_v (1 is full feed-forward)."""

CASCADE_RANGES = {
    "kv_1_s": Range(0.0, RATE_MAX),
    "velocity_feedforward_gain": Range(0.0, FEEDFORWARD_GAIN_MAX),
    "kvp_permille_s_per_mm": Range(0.0, GAIN_MAX, low_open=True),
    "kvi_permille_per_mm": Range(0.0, GAIN_MAX),
    "velocity_filter_hz": Range(0.0, RATE_MAX, low_open=True, optional=True),
    "inertia_permille_per_mm_s2": Range(0.0, GAIN_MAX),
    "torque_limit_permille": Range(0.0, TORQUE_MAX_PERMILLE, low_open=True),
}
"""The range of each numeric field of :class:`CascadeParams` (``static_load_permille``:
within ±``torque_limit_permille``)."""


@dataclass(frozen=True)
class CascadeParams:
    """Position P / velocity PI cascade with feed-forward.

    Attributes:
        kv_1_s: position-loop gain kv: mm/s of velocity reference per mm of error.
        velocity_feedforward_gain: share g_v of the setpoint velocity added to the velocity
            reference (1 = full feed-forward, 0 = none).
        kvp_permille_s_per_mm: velocity-loop proportional gain KVP on e_v.
        kvi_permille_per_mm: velocity-loop integral gain KVI on ∫e_v (0 = P only; the
            integral time is Tn = KVP/KVI).
        velocity_filter_hz: corner of a first-order low-pass on the measured velocity, None
            for no filter.
        inertia_permille_per_mm_s2: inertia estimate J for the acceleration feed-forward
            (0 = none).
        static_load_permille: constant feed-forward for the static load (the ram's gravity,
            up positive).
        torque_limit_permille: saturation of the command.
        anti_windup: hold ∫e_v while saturated (conditional integration).
    """

    kv_1_s: float = 42.7
    velocity_feedforward_gain: float = 1.0
    kvp_permille_s_per_mm: float = 116.0
    kvi_permille_per_mm: float = 4940.0
    velocity_filter_hz: float | None = None
    inertia_permille_per_mm_s2: float = 0.5
    static_load_permille: float = 114.0
    torque_limit_permille: float = 2800.0
    anti_windup: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, CASCADE_RANGES, "cascade.")
        if not abs(self.static_load_permille) <= self.torque_limit_permille:
            raise ConfigError(
                f"cascade.static_load_permille must be within ±torque_limit_permille "
                f"({self.torque_limit_permille:g}), got {self.static_load_permille!r}"
            )


class Cascade:
    """The position-P / velocity-PI cascade; see the module docstring for the law."""

    name = "cascade"

    def __init__(self, params: CascadeParams | None = None) -> None:
        self.params = params or CascadeParams()
        self.velocity_ref_mm_s = 0.0
        self.velocity_filtered_mm_s = 0.0
        self.velocity_error_mm_s = 0.0
        self.velocity_integral_mm = 0.0
        self.u_p_permille = 0.0
        self.u_i_permille = 0.0
        self.u_ff_permille = 0.0
        self.u_permille = 0.0
        self._fresh = True

    def reset(self, position_mm: float) -> None:
        """Clear ∫e_v and the velocity filter (it restarts from the next measurement)."""
        self.velocity_ref_mm_s = self.velocity_filtered_mm_s = self.velocity_error_mm_s = 0.0
        self.velocity_integral_mm = 0.0
        self.u_p_permille = self.u_i_permille = self.u_ff_permille = self.u_permille = 0.0
        self._fresh = True

    def update(
        self, setpoint: Setpoint, position_mm: float, velocity_mm_s: float, dt_s: float
    ) -> ControlOutput:
        """One cycle of the law; ``dt_s`` must be > 0."""
        p = self.params
        error_mm = setpoint.position_mm - position_mm
        velocity_ref = p.kv_1_s * error_mm + p.velocity_feedforward_gain * setpoint.velocity_mm_s
        if p.velocity_filter_hz is None or self._fresh:
            velocity = velocity_mm_s
        else:
            velocity = low_pass(self.velocity_filtered_mm_s, velocity_mm_s,
                                p.velocity_filter_hz, dt_s)
        self._fresh = False
        velocity_error = velocity_ref - velocity
        integral = self.velocity_integral_mm + velocity_error * dt_s

        u_p = p.kvp_permille_s_per_mm * velocity_error
        u_ff = (p.inertia_permille_per_mm_s2 * setpoint.acceleration_mm_s2
                + p.static_load_permille)
        u = u_p + p.kvi_permille_per_mm * integral + u_ff
        limit = p.torque_limit_permille
        saturated = abs(u) > limit
        if saturated and p.anti_windup and velocity_error * u > 0:
            # Conditional integration: ∫e_v does not grow further into the saturation.
            integral = self.velocity_integral_mm
            u = u_p + p.kvi_permille_per_mm * integral + u_ff

        self.velocity_ref_mm_s, self.velocity_filtered_mm_s = velocity_ref, velocity
        self.velocity_error_mm_s, self.velocity_integral_mm = velocity_error, integral
        self.u_p_permille, self.u_ff_permille = u_p, u_ff
        self.u_i_permille = p.kvi_permille_per_mm * integral
        self.u_permille = u
        return ControlOutput(clamp(u, -limit, limit), saturated, error_mm)

    def internals(self) -> dict[str, float]:
        """Velocity reference, filtered velocity, e_v, ∫e_v and the parts of u."""
        return {
            "velocity_ref_mm_s": self.velocity_ref_mm_s,
            "velocity_filtered_mm_s": self.velocity_filtered_mm_s,
            "velocity_error_mm_s": self.velocity_error_mm_s,
            "velocity_integral_mm": self.velocity_integral_mm,
            "u_p_permille": self.u_p_permille,
            "u_i_permille": self.u_i_permille,
            "u_ff_permille": self.u_ff_permille,
            "u_permille": self.u_permille,
        }
