"""Parameter sets of the reduced-order plant (DESIGN §5).

Every value carries a source tag in a comment: P from the paper, V vendor data (to be checked),
E engineering estimate with its derivation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drive_emulator.plant.checks import PlantParameterError, finite, in_range
from drive_emulator.plant.handover import PayloadSide

MAX_BACKLASH_M = 20e-6  # E: DESIGN §5 allows a dead-zone of at most 20 µm
ENGAGE_RAMP_M = 0.001  # E, calibration: tooth engagement ramp (BroachParams.engage_ramp_m)
RAM_BODY_KG = 897.2  # P
BROACH_KG = 35.4  # P: the cutting tool, handed over between the lift and the ram
WORKPIECE_KG = 4.0  # P
STEEL_E_PA = 206e9  # V: Young's modulus of the screw steel
MAIN_AXIAL_CHAIN_N_M = 1.0e9  # E: nut, thrust bearings and housing of the main screw


@dataclass(frozen=True, slots=True, kw_only=True)
class MotorParams:
    """Servo motor: inertia, torque–speed envelopes, current loop, brake and heating.

    Two envelopes, both quadrants. The peak (intermittent) envelope gives the full peak torque
    up to ``corner_speed_rad_s``, falls linearly to ``torque_at_max_speed_nm`` at
    ``max_speed_rad_s`` and is zero beyond it: it limits the torque. The continuous (S1)
    envelope gives ``rated_torque_nm`` (0x6076) up to the rated speed
    ``rated_power_w / rated_torque_nm`` and the rated power above it (``rated_power_w`` 0: the
    rated torque at every speed): the I²t state is the first-order filtered
    ``(T / T_S1(ω))²``, 1.0 in steady state on the S1 curve.
    """

    rotor_inertia_kgm2: float
    rated_torque_nm: float
    peak_torque_nm: float
    max_speed_rad_s: float
    corner_speed_rad_s: float
    torque_at_max_speed_nm: float
    current_loop_tau_s: float = 0.16e-3  # E: DESIGN §5 current-loop lag
    brake_torque_nm: float = 0.0
    thermal_time_constant_s: float = 1800.0
    rated_power_w: float = 0.0

    def __post_init__(self) -> None:
        owner = "MotorParams"
        in_range(owner, "rotor_inertia_kgm2", self.rotor_inertia_kgm2, 0.0, low_open=True)
        in_range(owner, "rated_torque_nm", self.rated_torque_nm, 0.0, low_open=True)
        in_range(owner, "peak_torque_nm", self.peak_torque_nm, self.rated_torque_nm)
        in_range(owner, "max_speed_rad_s", self.max_speed_rad_s, 0.0, low_open=True)
        in_range(owner, "corner_speed_rad_s", self.corner_speed_rad_s, 0.0, self.max_speed_rad_s)
        if self.corner_speed_rad_s >= self.max_speed_rad_s:
            raise PlantParameterError(
                "corner_speed_rad_s",
                f"{owner}.corner_speed_rad_s must be below max_speed_rad_s "
                f"({self.max_speed_rad_s:g}), got {self.corner_speed_rad_s!r}",
            )
        in_range(
            owner, "torque_at_max_speed_nm", self.torque_at_max_speed_nm, 0.0, self.peak_torque_nm
        )
        in_range(owner, "current_loop_tau_s", self.current_loop_tau_s, 0.0, low_open=True)
        in_range(owner, "brake_torque_nm", self.brake_torque_nm, 0.0)
        in_range(owner, "thermal_time_constant_s", self.thermal_time_constant_s, 0.0, low_open=True)
        in_range(owner, "rated_power_w", self.rated_power_w, 0.0)

    @property
    def rated_speed_rad_s(self) -> float:
        """Corner of the S1 envelope: the rated torque up to here, the rated power above
        (infinite without a rated power)."""
        if self.rated_power_w <= 0.0:
            return math.inf
        return self.rated_power_w / self.rated_torque_nm

    def continuous_torque_nm(self, speed_rad_s: float) -> float:
        """Returns the continuous (S1) torque at ``speed_rad_s``: the I²t reference."""
        speed = abs(speed_rad_s)
        if speed <= self.rated_speed_rad_s:
            return self.rated_torque_nm
        # same operation as kernel.continuous_torque_nm, so both agree bit for bit
        return self.rated_power_w / speed

    def torque_limit_nm(self, speed_rad_s: float) -> float:
        """Returns the envelope torque magnitude available at ``speed_rad_s``."""
        speed = abs(speed_rad_s)
        if speed <= self.corner_speed_rad_s:
            return self.peak_torque_nm
        if speed > self.max_speed_rad_s:
            return 0.0
        # same operation order as kernel.torque_limit_nm, so both agree bit for bit
        peak = self.peak_torque_nm
        corner = self.corner_speed_rad_s
        return peak + (self.torque_at_max_speed_nm - peak) * (speed - corner) / (
            self.max_speed_rad_s - corner
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class AxisParams:
    """One axis: motor, gear, ball screw, moving mass, friction and end stops (DESIGN §5).

    The transmission efficiency seen by the motor is ``gear_efficiency`` times the screw's:
    ``efficiency_driving`` when the motor does work on the load, ``efficiency_backdriven``
    when the load drives the motor.

    Axial stiffness (docs/plant.md): the screw shaft's free length between its fixed (thrust)
    bearing at load position ``fixed_bearing_m`` and the nut at ``x`` is in series with the
    rest of the axial chain (nut, thrust bearings, housing) of stiffness ``stiffness_n_m``::

        1 / K(x) = 1 / stiffness_n_m + |fixed_bearing_m − x| / shaft_rigidity_n

    ``shaft_rigidity_n`` is E·A of the shaft's core; 0 leaves the shaft out (K constant).
    ``payload`` is a mass handed over to and from the axis (:class:`PayloadHandover`); the
    axis carries ``moving_mass_kg`` plus the payload while it holds it.
    """

    name: str
    motor: MotorParams
    gear_ratio: float
    lead_m: float
    motor_side_inertia_kgm2: float
    moving_mass_kg: float
    travel_min_m: float
    travel_max_m: float
    gear_efficiency: float = 0.95  # E: DESIGN §5 η_g
    screw_efficiency_driving: float = 0.9  # E: 0.9 × 0.95 = 0.855 overall (DESIGN §5)
    screw_efficiency_backdriven: float = 0.8 / 0.95  # E: 0.8 overall back-driven (DESIGN §5)
    stiffness_n_m: float = 5.0e8  # E: DESIGN §5, first axial mode near 118 Hz
    shaft_rigidity_n: float = 0.0  # 0: stiffness_n_m at every position
    fixed_bearing_m: float = 0.0
    damping_n_s_m: float = 4.1e4  # E: DESIGN §5, ζ ≈ 0.03
    backlash_m: float = 0.0
    gravity_m_s2: float = 9.81
    coulomb_torque_nm: float = 1.5  # E: DESIGN §5 Tc
    static_torque_nm: float = 2.0  # E: DESIGN §5 Ts
    stribeck_speed_rad_s: float = 2.0  # E: DESIGN §5 ωs
    viscous_nm_s_rad: float = 0.005  # E: DESIGN §5 B
    guide_friction_coefficient: float = 0.003  # E: DESIGN §5 rolling guide
    guide_normal_load_n: float = 6000.0
    guide_friction_offset_n: float = 40.0  # E: DESIGN §5 seals
    end_stop_stiffness_n_m: float = 1.0e9
    end_stop_damping_n_s_m: float = 3.9e5
    encoder_increments_per_rev: int = 1_000_000  # E: DESIGN §5
    payload: PayloadSide | None = None

    def __post_init__(self) -> None:
        owner = "AxisParams"
        if not isinstance(self.name, str) or not self.name:
            raise PlantParameterError("name", f"{owner}.name must be a non-empty string")
        if not isinstance(self.motor, MotorParams):
            raise PlantParameterError("motor", f"{owner}.motor must be a MotorParams")
        for name in (
            "gear_ratio",
            "lead_m",
            "moving_mass_kg",
            "stiffness_n_m",
            "stribeck_speed_rad_s",
            "end_stop_stiffness_n_m",
        ):
            in_range(owner, name, getattr(self, name), 0.0, low_open=True)
        for name in ("gear_efficiency", "screw_efficiency_driving", "screw_efficiency_backdriven"):
            in_range(owner, name, getattr(self, name), 0.0, 1.0, low_open=True)
        in_range(
            owner,
            "motor_side_inertia_kgm2",
            self.motor_side_inertia_kgm2,
            self.motor.rotor_inertia_kgm2,
        )
        for name in (
            "damping_n_s_m",
            "gravity_m_s2",
            "coulomb_torque_nm",
            "viscous_nm_s_rad",
            "guide_friction_coefficient",
            "guide_normal_load_n",
            "guide_friction_offset_n",
            "end_stop_damping_n_s_m",
            "shaft_rigidity_n",
        ):
            in_range(owner, name, getattr(self, name), 0.0)
        finite(owner, "fixed_bearing_m", self.fixed_bearing_m)

        if self.payload is not None and not isinstance(self.payload, PayloadSide):
            raise PlantParameterError("payload", f"{owner}.payload must be a PayloadSide")
        in_range(owner, "static_torque_nm", self.static_torque_nm, self.coulomb_torque_nm)
        in_range(owner, "backlash_m", self.backlash_m, 0.0, MAX_BACKLASH_M)
        finite(owner, "travel_min_m", self.travel_min_m)
        in_range(owner, "travel_max_m", self.travel_max_m, self.travel_min_m, low_open=True)
        increments = self.encoder_increments_per_rev
        if isinstance(increments, bool) or not isinstance(increments, int) or increments <= 0:
            raise PlantParameterError(
                "encoder_increments_per_rev",
                f"{owner}.encoder_increments_per_rev must be a positive int, got {increments!r}",
            )

    @property
    def screw_ratio_m_rad(self) -> float:
        """Load travel per motor radian, r = lead / (2π · gear_ratio)."""
        return self.lead_m / (2.0 * math.pi * self.gear_ratio)

    @property
    def efficiency_driving(self) -> float:
        """Overall efficiency when the motor does work on the load."""
        return self.gear_efficiency * self.screw_efficiency_driving

    @property
    def efficiency_backdriven(self) -> float:
        """Overall efficiency when the load drives the motor."""
        return self.gear_efficiency * self.screw_efficiency_backdriven

    @property
    def guide_friction_n(self) -> float:
        """Coulomb force of the linear guide, Fg = μ·N + offset."""
        return self.guide_friction_coefficient * self.guide_normal_load_n + (
            self.guide_friction_offset_n
        )

    @property
    def weight_n(self) -> float:
        """Gravity force on the moving mass."""
        return self.moving_mass_kg * self.gravity_m_s2

    @property
    def holding_torque_nm(self) -> float:
        """Motor torque that balances gravity in the driving direction, m·g·r/η."""
        return self.weight_n * self.screw_ratio_m_rad / self.efficiency_driving

    def free_length_m(self, position_m: float) -> float:
        """Screw shaft length between the fixed bearing and the nut at ``position_m``."""
        return abs(self.fixed_bearing_m - position_m)

    def stiffness_at_n_m(self, position_m: float) -> float:
        """Axial stiffness K(x) with the nut (load) at ``position_m``."""
        if self.shaft_rigidity_n <= 0.0:
            return self.stiffness_n_m
        # same operations as kernel.stiffness_n_m, so both agree bit for bit
        compliance = 1.0 / self.stiffness_n_m
        return 1.0 / (compliance + self.free_length_m(position_m) * (1.0 / self.shaft_rigidity_n))

    def locked_mode_hz(self, position_m: float, mass_kg: float | None = None) -> float:
        """Axial mode of the moving mass (or ``mass_kg``) on the screw at ``position_m`` with
        the motor shaft locked: sqrt(K(x)/m)/2π."""
        mass = self.moving_mass_kg if mass_kg is None else mass_kg
        return math.sqrt(self.stiffness_at_n_m(position_m) / mass) / (2.0 * math.pi)

    def free_mode_hz(self, position_m: float, mass_kg: float | None = None) -> float:
        """Axial mode with the motor free: the load against the motor-side inertia through
        the mean transmission, sqrt(K(x)·(1/m + r²·η_mean/J1))/2π."""
        mass = self.moving_mass_kg if mass_kg is None else mass_kg
        r = self.screw_ratio_m_rad
        eta_mean = 0.5 * (1.0 / self.efficiency_driving + self.efficiency_backdriven)
        inverse_mass = 1.0 / mass + r * r * eta_mean / self.motor_side_inertia_kgm2
        return math.sqrt(self.stiffness_at_n_m(position_m) * inverse_mass) / (2.0 * math.pi)


def main_axis_params() -> AxisParams:
    """Returns the main (ram) axis: αiS 50/3000 class motor, i = 5, HBN10025 screw."""
    motor = MotorParams(
        rotor_inertia_kgm2=0.0145,  # V: αiS 50/3000 rotor (DESIGN §5)
        rated_torque_nm=75.0,  # V: stall torque
        peak_torque_nm=215.0,  # V
        max_speed_rad_s=3000.0 * math.pi / 30.0,  # V: 3000 rpm
        corner_speed_rad_s=1500.0 * math.pi / 30.0,  # V: check the intermittent curve
        torque_at_max_speed_nm=110.0,  # V: check the intermittent curve
        brake_torque_nm=80.0,  # V: holding brake, check; gravity needs ≈ 5.9 N·m
        thermal_time_constant_s=1800.0,  # E: typical 20–40 min for this frame size
        # P: 14 kW main servo. V: S1 flat at the rated (stall) torque up to 14 kW / 75 N·m =
        # 186.7 rad/s (1783 rpm), constant power above: 44.6 N·m at 3000 rpm; check the
        # motor's continuous curve.
        rated_power_w=14_000.0,
    )
    return AxisParams(
        name="main",
        motor=motor,
        gear_ratio=5.0,  # E: DESIGN §5 reduction i
        lead_m=0.025,  # P/V: THK HBN10025
        # E (DESIGN §5): rotor 0.0145 + Ø100 × ~1.6 m screw (π/32·ρ·L·d⁴ ≈ 0.123 kg·m², /i²
        # ≈ 0.0049) + gear pair and coupling ≈ 0.0097, all seen at the motor.
        motor_side_inertia_kgm2=0.0291,
        moving_mass_kg=RAM_BODY_KG + BROACH_KG + WORKPIECE_KG,  # P
        # E (docs/plant.md): fixed (thrust) bearing at the top, on the gearbox, 0.2 m above
        # the nut at the top of the stroke; supported (radial only) at the bottom, so the
        # shaft carries the pull in tension over |x_fixed − x|. Core EA of the HBN10025
        # shaft: root Ø84 mm less a Ø30 mm coolant bore, E 206 GPa: 9.96e8 N. Nut, the
        # thrust bearing pair and the housing in series: 1.0e9 N/m. K runs from 4.10e8 N/m
        # at the bottom (locked mode 105 Hz) to 8.33e8 N/m at the top (150 Hz); 5.0e8 N/m
        # (DESIGN §5's 118 Hz) at x ≈ 0.44 m, mid-cut.
        stiffness_n_m=MAIN_AXIAL_CHAIN_N_M,
        shaft_rigidity_n=STEEL_E_PA * math.pi / 4.0 * (0.084**2 - 0.030**2),
        fixed_bearing_m=1.235 + 0.200,
        travel_min_m=-0.005,  # E: stop blocks 5 mm outside the 0..1.235 m stroke (P)
        travel_max_m=1.240,
        # E: four SHS45LR blocks, preload ≈ 1.5 kN each; a vertical ram loads the guides
        # only through preload and the small cutting moment.
        guide_normal_load_n=6000.0,
        # E: hardened stop block on the column, ≈ 1 kN/µm; damping for ζ ≈ 0.2 on the ram.
        end_stop_stiffness_n_m=1.0e9,
        end_stop_damping_n_s_m=2.0 * 0.2 * math.sqrt(1.0e9 * 936.6),
    )


def lift_axis_params() -> AxisParams:
    """Returns the lift axis: αiF 22 class motor driving a Ø40 lead 20 mm screw directly."""
    motor = MotorParams(
        rotor_inertia_kgm2=0.012,  # V: αiF 22/3000 rotor, check
        rated_torque_nm=22.0,  # V: stall torque (DESIGN §5)
        peak_torque_nm=45.0,  # V
        max_speed_rad_s=3000.0 * math.pi / 30.0,  # V: 3000 rpm
        corner_speed_rad_s=2000.0 * math.pi / 30.0,  # V: check the intermittent curve
        torque_at_max_speed_nm=25.0,  # V: check the intermittent curve
        brake_torque_nm=35.0,  # V: holding brake, check; gravity needs ≈ 4.0 N·m
        thermal_time_constant_s=1200.0,  # E: typical for this frame size
        rated_power_w=4_000.0,  # P: 4 kW lift servo; V: S1 corner 4 kW / 22 N·m = 1736 rpm
    )
    # E: screw stiffness. Shaft Ø40, root ≈ Ø34 mm, A = 9.1e-4 m², EA = 1.87e8 N; fixed–
    # supported with the nut up to 0.7 m away: 2.7e8 N/m. In series with a preloaded nut
    # ≈ 8e8 N/m and the support bearing ≈ 1e9 N/m: 1.7e8 N/m; with housing compliance
    # 1.5e8 N/m, so the locked mode is sqrt(K/m)/2π ≈ 159 Hz.
    stiffness_n_m = 1.5e8
    moving_mass_kg = 150.0  # E: DESIGN §5 retrieving head and broach
    return AxisParams(
        name="lift",
        motor=motor,
        gear_ratio=1.0,  # E: direct drive
        lead_m=0.020,  # E: DESIGN §5
        gear_efficiency=1.0,  # E: coupling only
        screw_efficiency_driving=0.9,  # E: lead angle 9°, μ ≈ 0.005, seals
        screw_efficiency_backdriven=0.85,  # E
        # E: rotor 0.012 + Ø40 × 1.0 m screw (π/32·7850·1.0·0.04⁴ ≈ 0.0020) + coupling
        # ≈ 0.0005 kg·m².
        motor_side_inertia_kgm2=0.0145,
        stiffness_n_m=stiffness_n_m,
        damping_n_s_m=2.0 * 0.03 * math.sqrt(stiffness_n_m * moving_mass_kg),  # E: ζ 0.03
        moving_mass_kg=moving_mass_kg,
        travel_min_m=-0.005,  # E: stop blocks 5 mm outside the 0..0.700 m stroke (P)
        travel_max_m=0.705,
        coulomb_torque_nm=0.6,  # E: no gearbox, smaller screw bearings than the main axis
        static_torque_nm=0.8,  # E
        viscous_nm_s_rad=0.002,  # E
        guide_normal_load_n=2000.0,  # E: two smaller blocks, preload only
        guide_friction_offset_n=20.0,  # E: seals of two blocks
        end_stop_stiffness_n_m=5.0e8,  # E: stop block ≈ 0.5 kN/µm
        end_stop_damping_n_s_m=2.0 * 0.2 * math.sqrt(5.0e8 * moving_mass_kg),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class BroachParams:
    """Broach geometry and the cutting law ``kc(h) = kc1.1 · h^(−mc)`` (h in mm).

    Tooth ``k`` (0-based, counted over all stages) touches the part when the ram reaches
    ``first_tooth_position_m + k · pitch_m``, builds its force linearly over
    ``engage_ramp_m`` (the tooth engagement ramp, a calibration parameter) and loses it over
    the same length as it breaks out of the part.
    """

    stage_names: tuple[str, ...] = ("rough", "semi", "finish", "sizing")
    stage_tooth_counts: tuple[int, ...] = (40, 8, 6, 6)  # E: 600 mm broach
    stage_rise_per_tooth_m: tuple[float, ...] = (0.03e-3, 0.015e-3, 0.005e-3, 0.0)  # E
    pitch_m: float = 0.010  # E: DESIGN §5
    kc11_n_mm2: float = 2140.0  # E: SCr420H class (DESIGN §5)
    kc_exponent: float = 0.25  # E: mc (DESIGN §5)
    width_m: float = 0.086  # E: width of cut b (DESIGN §5)
    first_tooth_position_m: float = 0.150  # E: ram at cutting speed before the first tooth
    # Calibration (E), not a measured value: the length over which a tooth's force builds up
    # as it enters the part (and decays as it breaks out). It sets the steepness of every
    # force step, so the cut's speed ripple and tracking error; docs/plant.md gives their
    # sensitivity (`broach bench --seed 1` at 0.5, 1 and 2 mm).
    engage_ramp_m: float = ENGAGE_RAMP_M
    onset_speed_m_s: float = 0.001  # E: force regularised from 0 to full over 0..1 mm/s

    def __post_init__(self) -> None:
        owner = "BroachParams"
        stages = len(self.stage_names)
        if len(self.stage_tooth_counts) != stages or len(self.stage_rise_per_tooth_m) != stages:
            raise PlantParameterError(
                "stage_tooth_counts",
                f"{owner}: stage_names, stage_tooth_counts and stage_rise_per_tooth_m must "
                f"have the same length, got {stages}, {len(self.stage_tooth_counts)}, "
                f"{len(self.stage_rise_per_tooth_m)}",
            )
        for count in self.stage_tooth_counts:
            if isinstance(count, bool) or not isinstance(count, int) or count < 0:
                raise PlantParameterError(
                    "stage_tooth_counts",
                    f"{owner}.stage_tooth_counts must hold ints >= 0, got {count!r}",
                )
        if sum(self.stage_tooth_counts) < 1:
            raise PlantParameterError(
                "stage_tooth_counts", f"{owner}.stage_tooth_counts must sum to at least 1"
            )
        for rise in self.stage_rise_per_tooth_m:
            in_range(owner, "stage_rise_per_tooth_m", rise, 0.0, 0.5e-3)
        for name in ("pitch_m", "kc11_n_mm2", "width_m", "onset_speed_m_s"):
            in_range(owner, name, getattr(self, name), 0.0, low_open=True)
        in_range(owner, "kc_exponent", self.kc_exponent, 0.0, 0.99)
        finite(owner, "first_tooth_position_m", self.first_tooth_position_m)
        in_range(owner, "engage_ramp_m", self.engage_ramp_m, 0.0, self.pitch_m, low_open=True)

    @property
    def tooth_count(self) -> int:
        """Number of teeth over all stages."""
        return sum(self.stage_tooth_counts)

    def tooth_rises_m(self) -> tuple[float, ...]:
        """Returns the rise per tooth for every tooth, first tooth first."""
        return tuple(
            rise
            for count, rise in zip(
                self.stage_tooth_counts, self.stage_rise_per_tooth_m, strict=True
            )
            for _ in range(count)
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class WorkpieceParams:
    """The part being broached: length of cut, material factor Kw and per-tooth scatter."""

    length_m: float = 0.056  # E: Lw (DESIGN §5)
    material_factor: float = 1.0  # E: Kw, 1.0 for nominal SCr420H
    tooth_scatter: float = 0.03  # E: relative std of the per-tooth force

    def __post_init__(self) -> None:
        owner = "WorkpieceParams"
        in_range(owner, "length_m", self.length_m, 0.0, low_open=True)
        in_range(owner, "material_factor", self.material_factor, 0.0)
        in_range(owner, "tooth_scatter", self.tooth_scatter, 0.0, 0.3)
