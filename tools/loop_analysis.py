"""Frequency response and stability margins of the cutting axis's linearised position loop.

The loop is the one the firmware closes at 1 kHz (docs/control.md):

* **plant** (:class:`LoopPlant`): torque command u in ‰ of rated torque → current-loop lag
  τi → motor inertia J1 with viscous friction B → screw (stiffness K, damping C) → ram mass m;
  the measured position is the motor encoder's, in mm of ram travel (r·θ). The screw's
  reaction on the motor is r·Fs/η in the cut (the motor drives the load up), as the emulator's
  kernel has it; dry friction, gravity and the cutting force do not depend on the state once
  the ram moves, so they drop out of the linear model;
* **sampling**: the command is held over the period (zero-order hold, exact for the lag and
  the mechanics) and applied one period after the sample it was computed from (the drive
  latches it on the next SYNC);
* **controller**: each law of controller_fw.control linearised exactly as it computes, with
  the velocity the firmware gives it (the backward difference of the encoder position), its
  integrals (∫ updated with the present sample), its derivative filters
  (first-order low-pass, ``base.low_pass``), and for ASMPID the boundary layer as the extra
  linear gain η/Φ on s (|s| < Φ) and the gains it has now (adaptation frozen).

All transfer functions are rational in q = z⁻¹ with coefficients in ascending powers of q.
The margins are read from the response on a dense grid up to the Nyquist frequency; the
closed-loop poles say whether the loop is stable at all.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy import optimize, signal

from controller_fw.control.asmpid import AsmpidParams
from controller_fw.control.cascade import CascadeParams
from controller_fw.control.pid import PidParams
from drive_emulator.plant.params import (
    AxisParams,
    BroachParams,
    WorkpieceParams,
    main_axis_params,
)

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]
LawParams = AsmpidParams | PidParams | CascadeParams

SAMPLE_TIME_S: Final = 1e-3
"""The control period (SYNC) of the machine, s."""

MS_TARGET: Final = 1.8
"""The robustness every default law is tuned to: peak sensitivity max |S| = 1.8 (a 5.1 dB
peak, the upper end of the usual 1.2–2 of servo loops: L stays at least 1/1.8 = 0.56 away
from −1 at every frequency)."""

MS_TOLERANCE: Final = 0.05
"""The defaults' Ms are within ±5 % of :data:`MS_TARGET`."""

GRID_POINTS: Final = 6000
"""Frequencies of the response grid, log-spaced from :data:`GRID_LOW_HZ` to just below
Nyquist."""

GRID_LOW_HZ: Final = 0.05

_BROACH, _PART = BroachParams(), WorkpieceParams()
CUT_START_M: Final = _BROACH.first_tooth_position_m
"""Ram position where the first tooth meets the part (0.150 m)."""

CUT_END_M: Final = (_BROACH.first_tooth_position_m
                    + (_BROACH.tooth_count - 1) * _BROACH.pitch_m + _PART.length_m)
"""Ram position where the last tooth leaves the part: 0.150 + 59·0.010 + 0.056 = 0.796 m."""

CUT_MID_M: Final = 0.5 * (CUT_START_M + CUT_END_M)
"""Mid-cut, where the loop is analysed unless a position is given."""


# ------------------------------------------------------------------------ rational in q
@dataclass(frozen=True)
class Rational:
    """A discrete transfer function num(q)/den(q), q = z⁻¹, coefficients ascending in q."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    @staticmethod
    def gain(value: float) -> Rational:
        """The constant ``value``."""
        return Rational((value,), (1.0,))

    def __mul__(self, other: Rational) -> Rational:
        return Rational(tuple(np.convolve(self.num, other.num)),
                        tuple(np.convolve(self.den, other.den)))

    def __add__(self, other: Rational) -> Rational:
        num = _poly_add(np.convolve(self.num, other.den), np.convolve(other.num, self.den))
        return Rational(tuple(num), tuple(np.convolve(self.den, other.den)))

    def response(self, frequency_hz: FloatArray, sample_time_s: float) -> ComplexArray:
        """The value at z = exp(jωT) for each frequency."""
        q = np.exp(-2j * np.pi * frequency_hz * sample_time_s)
        num = np.polynomial.polynomial.polyval(q, np.asarray(self.num))
        den = np.polynomial.polynomial.polyval(q, np.asarray(self.den))
        return np.asarray(num / den, dtype=np.complex128)


def _poly_add(a: FloatArray, b: FloatArray) -> FloatArray:
    size = max(len(a), len(b))
    return np.pad(a, (0, size - len(a))) + np.pad(b, (0, size - len(b)))


def difference(sample_time_s: float) -> Rational:
    """The backward difference (1 − q)/T: the firmware's velocity from two positions."""
    return Rational((1.0 / sample_time_s, -1.0 / sample_time_s), (1.0,))


def running_sum(sample_time_s: float) -> Rational:
    """T/(1 − q): an integral that adds the present sample (∫ += x·T, then used)."""
    return Rational((sample_time_s,), (1.0, -1.0))


def first_order_low_pass(cutoff_hz: float | None, sample_time_s: float) -> Rational:
    """``base.low_pass`` as a transfer function: α/(1 − (1 − α)·q); None is no filter."""
    if cutoff_hz is None:
        return Rational.gain(1.0)
    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * sample_time_s)
    return Rational((alpha,), (1.0, alpha - 1.0))


def delay(cycles: int) -> Rational:
    """q^cycles: whole periods of transport delay."""
    return Rational((0.0,) * cycles + (1.0,), (1.0,))


# ------------------------------------------------------------------------------ plant
@dataclass(frozen=True)
class LoopPlant:
    """The linear model of the cutting axis seen from the torque command to the encoder.

    Attributes:
        motor_inertia_kgm2: J1, everything on the motor side (rotor, screw, gears).
        screw_ratio_m_rad: r = lead/(2π·i), ram travel per motor radian.
        ram_mass_kg: m, the moving mass on the screw.
        stiffness_n_m: K, the screw's axial stiffness (ram against the nut).
        damping_n_s_m: C, the screw's axial damping.
        viscous_nm_s_rad: B, the motor-side viscous friction.
        reaction_factor: the screw force's torque on the motor per r·Fs: 1/η driving.
        nm_per_permille: rated torque / 1000 (0x6071 is in ‰ of 0x6076).
        current_loop_tau_s: τi, the drive's current-loop lag.
        sample_time_s: the control period T.
        delay_cycles: periods between the sample and the command taking effect.
    """

    motor_inertia_kgm2: float
    screw_ratio_m_rad: float
    ram_mass_kg: float
    stiffness_n_m: float
    damping_n_s_m: float
    viscous_nm_s_rad: float
    reaction_factor: float
    nm_per_permille: float
    current_loop_tau_s: float
    sample_time_s: float = SAMPLE_TIME_S
    delay_cycles: int = 1

    @classmethod
    def from_axis(cls, axis: AxisParams | None = None, *, position_m: float = CUT_MID_M,
                  driving: bool = True, sample_time_s: float = SAMPLE_TIME_S,
                  delay_cycles: int = 1) -> LoopPlant:
        """The model of ``axis`` (default: the emulator's main axis) with the ram at
        ``position_m`` (the screw's stiffness depends on where the nut is), carrying its
        payload if it has one, in the cut
        (``driving``: the motor lifts the load, reaction r·Fs/η) or on the way down
        (back-driven, r·Fs·η_b).
        """
        axis = axis or main_axis_params()
        reaction = 1.0 / axis.efficiency_driving if driving else axis.efficiency_backdriven
        stiffness_at = getattr(axis, "stiffness_at_n_m", None)
        stiffness = (float(stiffness_at(position_m)) if callable(stiffness_at)
                     else axis.stiffness_n_m)
        # A payload handed over to the axis (the broach, DESIGN §1) rides on the ram in the
        # cut: the pulling head holds it from engagement to retrieval.
        payload = getattr(axis, "payload", None)
        payload_kg = float(payload.handover.mass_kg) if payload is not None else 0.0
        return cls(
            motor_inertia_kgm2=axis.motor_side_inertia_kgm2,
            screw_ratio_m_rad=axis.screw_ratio_m_rad,
            ram_mass_kg=axis.moving_mass_kg + payload_kg,
            stiffness_n_m=stiffness,
            damping_n_s_m=axis.damping_n_s_m,
            viscous_nm_s_rad=axis.viscous_nm_s_rad,
            reaction_factor=reaction,
            nm_per_permille=axis.motor.rated_torque_nm / 1000.0,
            current_loop_tau_s=axis.motor.current_loop_tau_s,
            sample_time_s=sample_time_s,
            delay_cycles=delay_cycles,
        )

    @property
    def rigid_inertia_kgm2(self) -> float:
        """J1 + m·r²·(1/η): the inertia the motor accelerates with a rigid screw."""
        r = self.screw_ratio_m_rad
        return self.motor_inertia_kgm2 + self.ram_mass_kg * r * r * self.reaction_factor

    def control_gain_mm_s2_per_permille(self) -> float:
        """b(X) of the paper's eq. (10)/(18): ram acceleration per ‰ of torque, mm/s² per ‰.

        ẍ = f(X) + b(X)·u with x in mm and u in ‰ on the rigid axis:
        b = (rated torque/1000)·r/(J1 + m·r²/η)·1000 mm/m. It does not depend on the state
        on this axis (the screw is linear), so b(X) is a constant.
        """
        return self.nm_per_permille * self.screw_ratio_m_rad / self.rigid_inertia_kgm2 * 1e3

    def state_space(self, source: str = "torque") -> tuple[FloatArray, FloatArray, FloatArray,
                                                          FloatArray]:
        """Continuous (A, B, C, D): states Tm (N·m), θ (rad), θ' (rad/s), x (m), x' (m/s);
        input the torque command u in ‰ (``source = "torque"``) or a force on the ram in N,
        up positive (``"ram_force"``: the cutting force is its negative); output the encoder
        position r·θ in mm."""
        j, r, m = self.motor_inertia_kgm2, self.screw_ratio_m_rad, self.ram_mass_kg
        k, c, tau = self.stiffness_n_m, self.damping_n_s_m, self.current_loop_tau_s
        react = self.reaction_factor * r
        a = np.array([
            [-1.0 / tau, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0],
            [1.0 / j, -react * k * r / j, -(self.viscous_nm_s_rad + react * c * r) / j,
             react * k / j, react * c / j],
            [0.0, 0.0, 0.0, 0.0, 1.0],
            [0.0, k * r / m, c * r / m, -k / m, -c / m],
        ])
        b = np.zeros((5, 1))
        if source == "torque":
            b[0, 0] = self.nm_per_permille / tau
        elif source == "ram_force":
            b[4, 0] = 1.0 / m
        else:
            raise ValueError(f"source must be 'torque' or 'ram_force', got {source!r}")
        out = np.array([[0.0, 1e3 * r, 0.0, 0.0, 0.0]])
        return a, b, out, np.zeros((1, 1))

    def discrete(self, source: str = "torque") -> Rational:
        """Zero-order-hold model from ``source`` (see :meth:`state_space`) to the encoder
        position in mm; the torque command with its delay of ``delay_cycles``."""
        a, b, c, d = self.state_space(source)
        ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), self.sample_time_s, method="zoh")
        num, den = signal.ss2tf(ad, bd, cd, dd)
        # ss2tf gives descending powers of z of equal length n + 1: the same numbers are the
        # coefficients in ascending powers of q once divided by zⁿ.
        held = Rational(tuple(np.atleast_1d(np.squeeze(num))), tuple(den))
        return held * delay(self.delay_cycles) if source == "torque" else held

    def axial_mode_hz(self) -> float:
        """The first axial mode with the motor free (motor and ram swing against each
        other): √(K·(1/m + r²/(J1·η)))/2π."""
        r = self.screw_ratio_m_rad
        stiffness = self.stiffness_n_m * (1.0 / self.ram_mass_kg
                                          + r * r * self.reaction_factor / self.motor_inertia_kgm2)
        return math.sqrt(stiffness) / (2.0 * math.pi)


# ----------------------------------------------------------------------- the three laws
def asmpid_controller(params: AsmpidParams, sample_time_s: float = SAMPLE_TIME_S,
                      gains: tuple[float, float, float] | None = None) -> Rational:
    """ASMPID from e to u inside the boundary layer, the gains frozen.

    s = ė + λ·e with ė the backward difference; u = (K̂P + η/Φ)·s + K̂I·∫s + K̂D·LP·Δs/T.
    ``gains`` are K̂P, K̂I, K̂D now (None: the initial ones). With ``sgn(s)`` (no boundary
    layer) the switching term has no linear gain and is left out.
    """
    kp, ki, kd = gains if gains is not None else (params.kp0, params.ki0, params.kd0)
    phi = params.boundary_layer_mm_s
    switching = 0.0 if phi is None else params.eta_permille / phi
    t = sample_time_s
    surface = difference(t) + Rational.gain(params.lambda_1_s)
    inner = (Rational.gain(kp + switching) + Rational.gain(ki) * running_sum(t)
             + Rational.gain(kd) * difference(t) * first_order_low_pass(
                 params.derivative_filter_hz, t))
    return surface * inner


def pid_controller(params: PidParams, sample_time_s: float = SAMPLE_TIME_S) -> Rational:
    """The fixed-gain PID from e to u: KP + KI·T/(1 − q) + KD·LP·(1 − q)/T.

    With ``derivative_on = "measurement"`` the D term sees −v instead of v_d − v, the same
    thing in the feedback loop.
    """
    t = sample_time_s
    return (Rational.gain(params.kp_permille_per_mm)
            + Rational.gain(params.ki_permille_per_mm_per_s) * running_sum(t)
            + Rational.gain(params.kd_permille_s_per_mm) * difference(t)
            * first_order_low_pass(params.derivative_filter_hz, t))


def cascade_controller(params: CascadeParams, sample_time_s: float = SAMPLE_TIME_S) -> Rational:
    """The cascade's feedback from e to u: (KVP + KVI·T/(1 − q))·(kv + LP·(1 − q)/T).

    The feed-forwards (g_v·v_d, J·a_d, static load) act outside the loop and do not enter.
    """
    t = sample_time_s
    velocity_loop = (Rational.gain(params.kvp_permille_s_per_mm)
                     + Rational.gain(params.kvi_permille_per_mm) * running_sum(t))
    position = Rational.gain(params.kv_1_s) + first_order_low_pass(
        params.velocity_filter_hz, t) * difference(t)
    return velocity_loop * position


def law_name(params: LawParams) -> str:
    """The controller name of ``params``: asmpid, pid or cascade."""
    if isinstance(params, AsmpidParams):
        return "asmpid"
    return "pid" if isinstance(params, PidParams) else "cascade"


def controller_of(params: LawParams, sample_time_s: float = SAMPLE_TIME_S,
                  gains: tuple[float, float, float] | None = None) -> Rational:
    """The linearised law of ``params`` (``gains``: ASMPID's present K̂P, K̂I, K̂D)."""
    if isinstance(params, AsmpidParams):
        return asmpid_controller(params, sample_time_s, gains)
    if isinstance(params, PidParams):
        return pid_controller(params, sample_time_s)
    return cascade_controller(params, sample_time_s)


# ---------------------------------------------------------------------------- margins
@dataclass(frozen=True)
class Margins:
    """Stability margins and robustness peaks of one loop L = C·P.

    Attributes:
        crossover_hz: the gain crossover: the first frequency where |L| falls through 1.
        phase_margin_deg: 180° + ∠L at the unity-gain crossings, the smallest.
        gain_margin_db: −20·log10|L| at the phase crossings (∠L = −180° mod 360°) where
            |L| < 1, the smallest: how much more gain the loop takes (inf: no such crossing).
        ms: max |S|, S = 1/(1 + L), the peak sensitivity.
        mt: max |T|, T = L/(1 + L), the peak complementary sensitivity.
        ms_frequency_hz: where |S| peaks.
        stable: every closed-loop pole is inside the unit circle.
    """

    crossover_hz: float
    phase_margin_deg: float
    gain_margin_db: float
    ms: float
    mt: float
    ms_frequency_hz: float
    stable: bool


def frequency_grid(sample_time_s: float = SAMPLE_TIME_S,
                   points: int = GRID_POINTS) -> FloatArray:
    """Log-spaced frequencies from :data:`GRID_LOW_HZ` to 0.999 of the Nyquist frequency."""
    nyquist_hz = 0.5 / sample_time_s
    return np.geomspace(GRID_LOW_HZ, 0.999 * nyquist_hz, points)


def closed_loop_poles(loop: Rational) -> npt.NDArray[np.complex128]:
    """The roots in z of den(q) + num(q), the characteristic polynomial of 1 + L."""
    char = _poly_add(np.asarray(loop.den), np.asarray(loop.num))
    char = np.trim_zeros(char, "b")  # trailing zeros in q are poles at z = 0: drop them
    # c0 + c1·q + … + cn·qⁿ = 0  ⟺  c0·zⁿ + c1·zⁿ⁻¹ + … + cn = 0
    return np.asarray(np.roots(char), dtype=np.complex128)


def _crossings(values: FloatArray) -> npt.NDArray[np.intp]:
    """Indices i where ``values`` changes sign between i and i + 1."""
    return np.nonzero(np.signbit(values[:-1]) != np.signbit(values[1:]))[0]


def _interpolate(x: FloatArray, y: FloatArray, i: int, target: float = 0.0) -> float:
    """x where the segment (x[i], y[i])–(x[i+1], y[i+1]) reaches ``target``."""
    y0, y1 = y[i] - target, y[i + 1] - target
    share = 0.0 if y1 == y0 else y0 / (y0 - y1)
    return float(x[i] + share * (x[i + 1] - x[i]))


def margins(loop: Rational, sample_time_s: float = SAMPLE_TIME_S,
            points: int = GRID_POINTS) -> Margins:
    """The margins of the discrete loop ``loop`` (L from the error to the measurement)."""
    freq = frequency_grid(sample_time_s, points)
    log_f = np.log(freq)
    response = loop.response(freq, sample_time_s)
    magnitude_db = 20.0 * np.log10(np.abs(response))
    phase_deg = np.degrees(np.unwrap(np.angle(response)))

    def at(log_freq: float) -> complex:
        value = loop.response(np.array([math.exp(log_freq)]), sample_time_s)[0]
        return complex(value)

    def refine(func: Callable[[float], float], i: int) -> float:
        try:
            return float(optimize.brentq(func, log_f[i], log_f[i + 1], xtol=1e-12))
        except ValueError:  # no sign change once evaluated exactly: take the interpolation
            return _interpolate(log_f, np.array([func(v) for v in log_f]), i)

    unity = _crossings(magnitude_db)
    crossover_hz, phase_margin = math.nan, math.inf
    falling = [i for i in unity if magnitude_db[i] > magnitude_db[i + 1]]
    for i in unity:
        log_freq = refine(lambda v: 20.0 * math.log10(abs(at(v))), int(i))
        margin = 180.0 + math.degrees(np.angle(at(log_freq)))
        margin = (margin + 180.0) % 360.0 - 180.0
        phase_margin = min(phase_margin, margin)
        if falling and i == falling[0]:
            crossover_hz = math.exp(log_freq)

    gain_margin = math.inf
    for turn in range(int(np.floor(phase_deg.min() / 360.0)) - 1,
                      int(np.ceil(phase_deg.max() / 360.0)) + 1):
        level = -180.0 + 360.0 * turn
        for i in _crossings(phase_deg - level):
            share = _share(phase_deg, int(i), level)
            magnitude = float(magnitude_db[i] + (magnitude_db[i + 1] - magnitude_db[i]) * share)
            if magnitude < 0.0:
                gain_margin = min(gain_margin, -magnitude)

    sensitivity = np.abs(1.0 / (1.0 + response))
    complementary = np.abs(response / (1.0 + response))
    ms, ms_frequency = _peak(lambda v: abs(1.0 / (1.0 + at(v))), log_f, sensitivity)
    mt, _ = _peak(lambda v: abs(at(v) / (1.0 + at(v))), log_f, complementary)
    poles = closed_loop_poles(loop)
    stable = bool(np.all(np.abs(poles) < 1.0))
    return Margins(crossover_hz, phase_margin, gain_margin, ms, mt, ms_frequency, stable)


def _share(values: FloatArray, i: int, level: float) -> float:
    y0, y1 = values[i] - level, values[i + 1] - level
    return 0.0 if y1 == y0 else float(y0 / (y0 - y1))


def _peak(func: Callable[[float], float], log_f: FloatArray,
          samples: FloatArray) -> tuple[float, float]:
    """The maximum of ``func`` (of log frequency) near the grid's largest sample."""
    i = int(np.argmax(samples))
    low, high = log_f[max(i - 1, 0)], log_f[min(i + 1, len(log_f) - 1)]
    found = optimize.minimize_scalar(lambda v: -func(v), bounds=(low, high), method="bounded",
                                     options={"xatol": 1e-10})
    best = max(float(-found.fun), float(samples[i]))
    where = float(found.x) if best > samples[i] else float(log_f[i])
    return best, math.exp(where)


# --------------------------------------------------------------------------- top level
CUT_POSITIONS_M: Final = (CUT_START_M, CUT_MID_M, CUT_END_M)
"""Where the loop is checked in the cut: the axial mode moves with the nut."""


def loop_of(params: LawParams, plant: LoopPlant | None = None,
            gains: tuple[float, float, float] | None = None) -> Rational:
    """L = C·P of ``params`` on ``plant`` (default: the emulator's main axis, mid-cut)."""
    plant = plant or LoopPlant.from_axis()
    return controller_of(params, plant.sample_time_s, gains) * plant.discrete()


def law_margins(params: LawParams, plant: LoopPlant | None = None,
                gains: tuple[float, float, float] | None = None) -> Margins:
    """The margins of the law ``params`` on ``plant``; ASMPID at ``gains`` (None: initial)."""
    plant = plant or LoopPlant.from_axis()
    return margins(loop_of(params, plant, gains), plant.sample_time_s)


def cut_plants(axis: AxisParams | None = None,
               positions_m: tuple[float, ...] = CUT_POSITIONS_M,
               sample_time_s: float = SAMPLE_TIME_S) -> tuple[LoopPlant, ...]:
    """The models of ``axis`` in the cut at each of ``positions_m``."""
    return tuple(LoopPlant.from_axis(axis, position_m=x, sample_time_s=sample_time_s)
                 for x in positions_m)


@dataclass(frozen=True)
class CutMargins:
    """The margins of a law over the cut: those of the least robust position.

    Attributes:
        margins: the margins where Ms is the largest.
        position_m: that ram position.
        ms_by_position: (position m, Ms) at every position checked.
    """

    margins: Margins
    position_m: float
    ms_by_position: tuple[tuple[float, float], ...]


def cut_margins(params: LawParams, axis: AxisParams | None = None,
                gains: tuple[float, float, float] | None = None,
                positions_m: tuple[float, ...] = CUT_POSITIONS_M,
                sample_time_s: float = SAMPLE_TIME_S) -> CutMargins:
    """The margins of ``params`` at every position of the cut; the least robust is kept."""
    found = [(x, law_margins(params, plant, gains)) for x, plant in
             zip(positions_m, cut_plants(axis, positions_m, sample_time_s), strict=True)]
    worst_x, worst = max(found, key=lambda item: item[1].ms if item[1].stable else math.inf)
    return CutMargins(worst, worst_x, tuple((x, m.ms) for x, m in found))


def scaled(params: LawParams, factor: float) -> LawParams:
    """``params`` with its loop gain times ``factor`` and everything else kept: L → factor·L.

    ASMPID: K̂P0, K̂I0, K̂D0 and the boundary layer's gain η/Φ (Φ divided by the factor, η
    kept: the switching term's size is the paper's disturbance bound) and the gain bounds;
    λ, γ and the filter stay. PID: KP, KI, KD. Cascade: the velocity loop's KVP and KVI
    (Tn = KVP/KVI kept), kv and the feed-forwards stay.
    """
    if isinstance(params, AsmpidParams):
        phi = params.boundary_layer_mm_s
        return replace(
            params,
            kp0=params.kp0 * factor, ki0=params.ki0 * factor, kd0=params.kd0 * factor,
            boundary_layer_mm_s=None if phi is None else phi / factor,
            kp_bounds=_scale_bounds(params.kp_bounds, factor),
            ki_bounds=_scale_bounds(params.ki_bounds, factor),
            kd_bounds=_scale_bounds(params.kd_bounds, factor),
        )
    if isinstance(params, PidParams):
        return replace(params, kp_permille_per_mm=params.kp_permille_per_mm * factor,
                       ki_permille_per_mm_per_s=params.ki_permille_per_mm_per_s * factor,
                       kd_permille_s_per_mm=params.kd_permille_s_per_mm * factor)
    return replace(params, kvp_permille_s_per_mm=params.kvp_permille_s_per_mm * factor,
                   kvi_permille_per_mm=params.kvi_permille_per_mm * factor)


def _scale_bounds(bounds: tuple[float, float], factor: float) -> tuple[float, float]:
    return bounds[0] * factor, bounds[1] * factor


class CutLoops:
    """The loops of one law over several plants, for their peaks at any loop-gain factor.

    The responses are computed once: k·L on the grid of :func:`frequency_grid` for any k is
    a product, and stability the roots of den + k·num.
    """

    def __init__(self, params: LawParams, plants: tuple[LoopPlant, ...] | None = None) -> None:
        plants = plants or cut_plants()
        self.loops = [loop_of(params, plant) for plant in plants]
        self.responses = [loop.response(frequency_grid(plant.sample_time_s),
                                        plant.sample_time_s)
                          for loop, plant in zip(self.loops, plants, strict=True)]

    def peaks(self, factor: float) -> tuple[float, float]:
        """(Ms, Mt) of the loops times ``factor`` on the grid, the largest over the plants;
        (inf, inf) if any is unstable."""
        ms = mt = 0.0
        for loop, response in zip(self.loops, self.responses, strict=True):
            if np.any(np.abs(closed_loop_poles(
                    Rational(tuple(np.asarray(loop.num) * factor), loop.den))) >= 1.0):
                return math.inf, math.inf
            gain = factor * response
            ms = max(ms, float(np.max(np.abs(1.0 / (1.0 + gain)))))
            mt = max(mt, float(np.max(np.abs(gain / (1.0 + gain)))))
        return ms, mt


def gain_factor_for_ms(params: LawParams, target: float = MS_TARGET,
                       plants: tuple[LoopPlant, ...] | None = None, low: float = 0.05,
                       high: float = 20.0) -> float:
    """The loop-gain factor that puts ``params`` at Ms = ``target`` (see :func:`scaled`),
    Ms the largest over ``plants`` (default: the main axis at :data:`CUT_POSITIONS_M`).

    Ms rises with the gain above the loop's most robust gain; the factor is searched on that
    branch: the least robust stable factor is bracketed on a log grid, then solved.

    Raises:
        ValueError: no stable factor in [low, high] reaches ``target``.
    """
    loops = CutLoops(params, plants)

    def ms_of(factor: float) -> float:
        return loops.peaks(factor)[0]

    factors = np.geomspace(low, high, 60)
    values = np.array([ms_of(float(f)) for f in factors])
    best = int(np.argmin(values))
    above = [i for i in range(best, len(factors)) if values[i] >= target]
    if not math.isfinite(values[best]) or values[best] > target or not above:
        raise ValueError(f"no loop-gain factor in [{low:g}, {high:g}] gives Ms {target:g} "
                         f"(least Ms {values[best]:.3g})")
    i = above[0]
    # An unstable factor counts as Ms = 1e6: Ms grows without bound towards the limit, so
    # the root is bracketed all the same.
    return float(optimize.brentq(lambda f: min(ms_of(f), 1e6) - target,
                                 float(factors[i - 1]), float(factors[i]), xtol=1e-7))


def b_of_axis(axis: AxisParams | None = None) -> float:
    """b(X) of the paper's eq. (18) on ``axis`` in the cut, mm/s² per ‰."""
    return LoopPlant.from_axis(axis).control_gain_mm_s2_per_permille()


def load_step_error_mm(params: LawParams, plant: LoopPlant | None = None,
                       force_n: float = 13e3, duration_s: float = 0.5,
                       gains: tuple[float, float, float] | None = None) -> FloatArray:
    """The tracking error e (mm) of the linear loop after a step of ``force_n`` resisting
    the ram (one roughing tooth is ≈ 13 kN), one value per period."""
    plant = plant or LoopPlant.from_axis()
    loop = loop_of(params, plant, gains)
    char = Rational(loop.den, tuple(_poly_add(np.asarray(loop.den), np.asarray(loop.num))))
    path = plant.discrete("ram_force") * char
    steps = round(duration_s / plant.sample_time_s)
    # y = P_F·S·(−F): the encoder sees the ram pushed down; e = −y.
    y = signal.lfilter(np.asarray(path.num), np.asarray(path.den), np.full(steps, -force_n))
    return np.asarray(-y, dtype=np.float64)
