"""The loop model: margins of analytic loops, the plant against the emulator, the laws against
their code, the equal-Ms defaults, b(X), and the margin rows of ``broach compare``."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import signal

from controller_fw.control import (
    Asmpid,
    AsmpidParams,
    Cascade,
    CascadeParams,
    Pid,
    PidParams,
    PositionController,
    Setpoint,
)
from controller_fw.control.asmpid import B_MAIN_AXIS_MM_S2_PER_PERMILLE
from drive_emulator.plant import AxisModel, main_axis_params
from tools.cli import main
from tools.compare_cmd import ROWS
from tools.loop_analysis import (
    CUT_END_M,
    CUT_MID_M,
    CUT_START_M,
    MS_TARGET,
    MS_TOLERANCE,
    LoopPlant,
    Rational,
    controller_of,
    cut_margins,
    gain_factor_for_ms,
    law_margins,
    loop_of,
    margins,
    scaled,
)

T_S = 1e-3
DEFAULT_LAWS = [pytest.param(AsmpidParams(), id="asmpid"), pytest.param(PidParams(), id="pid"),
                pytest.param(CascadeParams(), id="cascade")]


# ------------------------------------------------------------------------ analytic loops
def _integrator_with_delay(gain_1_s: float) -> Rational:
    """L = K·T·q²/(1 − q) = K·T/(z·(z − 1)): a sampled integrator and one period of delay."""
    return Rational((0.0, 0.0, gain_1_s * T_S), (1.0, -1.0))


def test_margins_of_an_integrator_with_a_delay_match_the_hand_calculation() -> None:
    """|L| = K·T/(2·sin(ωT/2)), ∠L = −90° − 1.5·ωT: crossover sin(ω_c·T/2) = K·T/2, phase
    margin 90° − 1.5·ω_c·T, phase crossover at ωT = π/3 (166.7 Hz) with |L| = K·T there."""
    gain = 300.0  # K·T = 0.3: crossover 47.9 Hz, PM 64.1°, GM 10.5 dB
    found = margins(_integrator_with_delay(gain), T_S)
    crossover = 2.0 / T_S * math.asin(gain * T_S / 2.0)
    assert found.crossover_hz == pytest.approx(crossover / (2.0 * math.pi), rel=1e-6)
    assert found.phase_margin_deg == pytest.approx(90.0 - math.degrees(1.5 * crossover * T_S),
                                                   abs=1e-4)
    assert found.gain_margin_db == pytest.approx(-20.0 * math.log10(gain * T_S), abs=1e-3)
    assert found.stable
    # Ms and Mt against a brute-force evaluation of 1/(1 + L) and L/(1 + L).
    z = np.exp(2j * np.pi * np.linspace(0.0, 0.5 / T_S, 200_001) * T_S)
    loop = gain * T_S / (z * (z - 1.0) + 1e-300)
    assert found.ms == pytest.approx(np.max(np.abs(1.0 / (1.0 + loop))), rel=1e-5)
    assert found.mt == pytest.approx(np.max(np.abs(loop / (1.0 + loop))), rel=1e-5)
    assert found.ms > 1.2
    # The classic bounds hold: GM ≥ Ms/(Ms − 1), PM ≥ 2·asin(1/(2·Ms)).
    assert 10 ** (found.gain_margin_db / 20) >= found.ms / (found.ms - 1.0)
    assert found.phase_margin_deg >= math.degrees(2.0 * math.asin(0.5 / found.ms))


def test_too_much_gain_makes_the_analytic_loop_unstable() -> None:
    """z² − z + K·T has its roots on |z|² = K·T: stable below K·T = 1, not above."""
    assert margins(_integrator_with_delay(950.0), T_S).stable
    found = margins(_integrator_with_delay(1100.0), T_S)
    assert not found.stable
    assert found.ms > 10.0


def test_a_second_order_loop_reproduces_its_continuous_margins_at_low_frequency() -> None:
    """L(s) = ωn²/(s·(s + 2ζωn)) sampled fast (ZOH at 1 kHz, crossover near 1 Hz): the
    continuous formulas hold, with ρ = √(√(1 + 4ζ⁴) − 2ζ²): crossover ωn·ρ, PM atan(2ζ/ρ)."""
    wn, zeta = 2.0 * math.pi * 1.0, 0.5
    num, den, _ = signal.cont2discrete(([wn * wn], [1.0, 2.0 * zeta * wn, 0.0]), T_S, "zoh")
    loop = Rational(tuple(np.squeeze(num)), tuple(den))
    found = margins(loop, T_S)
    root = math.sqrt(math.sqrt(1.0 + 4.0 * zeta**4) - 2.0 * zeta**2)
    assert found.crossover_hz == pytest.approx(wn * root / (2.0 * math.pi), rel=1e-3)
    assert found.phase_margin_deg == pytest.approx(math.degrees(math.atan(2.0 * zeta / root)),
                                                   abs=0.5)  # ZOH: −ωT/2, ≈ 0.14° here


# --------------------------------------------------------------------------------- plant
def test_the_plant_model_is_the_emulators_plant_in_the_cut() -> None:
    """A 1 ms torque pulse on the ram moving up at 100 mm/s: the encoder's response in the
    emulator's plant (minus the same run without the pulse) is the model's impulse response."""
    axis = main_axis_params()
    r = axis.screw_ratio_m_rad
    speed_m_s = 0.1
    steady_nm = ((axis.weight_n + axis.guide_friction_n) * r / axis.efficiency_driving
                 + axis.coulomb_torque_nm + axis.viscous_nm_s_rad * speed_m_s / r)
    pulse_permille, cycles = 20.0, 150

    def encoder_mm(pulse: float) -> np.ndarray:
        model = AxisModel(axis, position_m=CUT_MID_M)
        force = axis.weight_n + axis.guide_friction_n
        stretch_m = force / LoopPlant.from_axis(axis, position_m=CUT_MID_M).stiffness_n_m
        model.set_state(motor_angle_rad=(CUT_MID_M + stretch_m) / r,
                        motor_speed_rad_s=speed_m_s / r, position_m=CUT_MID_M,
                        velocity_m_s=speed_m_s, motor_torque_nm=steady_nm)
        samples = []
        for k in range(cycles):
            samples.append(model.motor_angle_rad * r * 1e3)
            extra = pulse * axis.motor.rated_torque_nm / 1e3 if k == 0 else 0.0
            model.advance(steady_nm + extra, T_S)
        return np.array(samples)

    measured = encoder_mm(pulse_permille) - encoder_mm(0.0)
    plant = LoopPlant.from_axis(axis, position_m=CUT_MID_M, delay_cycles=0).discrete()
    impulse = np.zeros(cycles)
    impulse[0] = pulse_permille
    expected = signal.lfilter(np.asarray(plant.num), np.asarray(plant.den), impulse)
    assert measured[-1] > 0.0
    # Exact to 1e-5 (the emulator integrates at 10 kHz): a rigid screw would be off by 2e-4,
    # the mean efficiency instead of 1/η in the cut by 4e-3.
    assert np.max(np.abs(measured - expected)) < 5e-5 * np.max(np.abs(expected))


def test_b_of_the_model_is_the_asmpid_constant() -> None:
    """b(X) = (T_rated/1000)·r/(J1 + m·r²/η), mm/s² per ‰: ≈ 2.0 on the main axis."""
    b = LoopPlant.from_axis().control_gain_mm_s2_per_permille()
    axis = main_axis_params()
    r = axis.screw_ratio_m_rad
    by_hand = (axis.motor.rated_torque_nm / 1e3 * r * 1e3
               / (axis.motor_side_inertia_kgm2 + axis.moving_mass_kg * r * r
                  / axis.efficiency_driving))
    assert b == pytest.approx(by_hand, rel=1e-12)
    assert b == pytest.approx(B_MAIN_AXIS_MM_S2_PER_PERMILLE, rel=5e-4)
    assert AsmpidParams().b_gain == B_MAIN_AXIS_MM_S2_PER_PERMILLE
    # The model's low-frequency response is the rigid axis b/(jω)² in mm per ‰.
    plant = LoopPlant.from_axis(delay_cycles=0).discrete()
    f = np.array([2.0])
    assert abs(plant.response(f, T_S)[0]) == pytest.approx(b / (2 * np.pi * f[0]) ** 2, rel=0.01)


def test_the_axial_mode_moves_with_the_nut_in_the_model() -> None:
    start = LoopPlant.from_axis(position_m=CUT_START_M)
    end = LoopPlant.from_axis(position_m=CUT_END_M)
    assert start.stiffness_n_m != end.stiffness_n_m
    assert 90.0 < start.axial_mode_hz() < end.axial_mode_hz() < 160.0


# ------------------------------------------------------------------------------- the laws
def _drive_law(controller: PositionController, positions_mm: np.ndarray) -> np.ndarray:
    """The law's torque for a measured position sequence, setpoint 0, velocity from the
    backward difference as the firmware gives it."""
    controller.reset(0.0)
    previous, out = 0.0, []
    for x in positions_mm:
        velocity = (x - previous) / T_S
        previous = x
        out.append(controller.update(Setpoint(0.0, 0.0, 0.0), x, velocity, T_S).torque_permille)
    return np.array(out)


@pytest.mark.parametrize(("make", "params"), [
    pytest.param(Asmpid, AsmpidParams(gamma_p=0.0, gamma_i=0.0, gamma_d=0.0,
                                      boundary_layer_mm_s=50.0), id="asmpid"),
    pytest.param(Pid, PidParams(derivative_filter_hz=150.0), id="pid"),
    pytest.param(Cascade, CascadeParams(static_load_permille=0.0, velocity_filter_hz=300.0),
                 id="cascade"),
])
def test_each_linearised_law_is_the_code_cycle_by_cycle(make: Any, params: Any) -> None:
    """Inside the boundary layer and with frozen gains, each law is the linear filter the
    analysis uses (η/Φ included for ASMPID)."""
    rng = np.random.default_rng(3)
    positions = np.concatenate([np.zeros(5), 1e-3 * np.cumsum(rng.normal(size=300))])
    positions *= 1e-2  # |s| stays well inside Φ, the torque inside its limit
    torque = _drive_law(make(params), positions)
    law = controller_of(params, T_S)
    expected = signal.lfilter(np.asarray(law.num), np.asarray(law.den), -positions)
    assert np.max(np.abs(torque)) < 0.5 * params.torque_limit_permille
    assert np.max(np.abs(torque - expected)) < 1e-9 * max(1.0, np.max(np.abs(expected)))


def test_the_boundary_layer_adds_eta_over_phi_to_kp() -> None:
    params = AsmpidParams()
    assert params.boundary_layer_mm_s is not None
    with_layer = loop_of(params)
    by_hand = loop_of(AsmpidParams(eta_permille=0.0, boundary_layer_mm_s=params.
                                   boundary_layer_mm_s), gains=(
        params.kp0 + params.eta_permille / params.boundary_layer_mm_s, params.ki0, params.kd0))
    f = np.array([1.0, 30.0, 200.0])
    assert with_layer.response(f, T_S) == pytest.approx(by_hand.response(f, T_S))


def test_the_adaptive_gains_enter_as_given() -> None:
    params = AsmpidParams()
    now = law_margins(params, gains=(params.kp0, params.ki0, params.kd_bounds[1]))
    assert now.ms > law_margins(params).ms  # K̂D at its bound: less robust


@pytest.mark.parametrize("params", DEFAULT_LAWS)
def test_scaling_multiplies_the_loop_and_reaches_the_target(params: Any) -> None:
    f = np.array([0.5, 20.0, 120.0])
    assert loop_of(scaled(params, 1.3)).response(f, T_S) == pytest.approx(
        1.3 * loop_of(params).response(f, T_S))
    factor = gain_factor_for_ms(params, target=1.6)
    assert factor < 1.0
    assert cut_margins(scaled(params, factor)).margins.ms == pytest.approx(1.6, rel=1e-3)


# ------------------------------------------------------------------------- the defaults
@pytest.mark.parametrize("params", DEFAULT_LAWS)
def test_every_default_law_is_at_the_common_ms(params: Any) -> None:
    found = cut_margins(params)
    assert found.margins.stable
    assert abs(found.margins.ms / MS_TARGET - 1.0) <= MS_TOLERANCE
    assert found.margins.phase_margin_deg > 30.0
    assert found.margins.gain_margin_db > 6.0
    assert {x for x, _ in found.ms_by_position} == {CUT_START_M, CUT_MID_M, CUT_END_M}


def test_the_three_defaults_are_within_five_percent_of_each_other() -> None:
    ms = [cut_margins(law).margins.ms for law in (AsmpidParams(), PidParams(), CascadeParams())]
    assert max(ms) / min(ms) - 1.0 <= MS_TOLERANCE


def test_asmpid_at_the_designs_size_is_the_least_robust_loop() -> None:
    """The design's gains (before the common scaling) run a far less robust loop: the
    boundary layer η/Φ about doubles K̂P."""
    design = AsmpidParams(kp0=93.0, ki0=3000.0, kd0=0.058, boundary_layer_mm_s=1.6,
                          kp_bounds=(0.0, 1000.0), ki_bounds=(0.0, 20000.0), kd_bounds=(0.0, 0.1))
    found = cut_margins(design).margins
    assert found.ms > 2.4
    assert found.crossover_hz > 55.0


# ------------------------------------------------------------------------------- compare
def _rows(text: str) -> dict[str, list[str]]:
    rows = {}
    for line in text.splitlines():
        cells = [cell.strip() for cell in re.split(r"[│┃]", line)[1:-1]]
        if len(cells) >= 2 and cells[0]:
            rows[cells[0]] = cells[1:]
    return rows


MARGIN_ROWS = ("loop crossover, Hz", "phase margin, °", "gain margin, dB", "Ms, max |S|",
               "Mt, max |T|", "Ms at the gains the run ended with")


def test_compare_prints_the_margins_of_each_controller_at_equal_ms(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["compare", "--stroke-only", "--stroke-mm", "80", "--duration", "1.5",
                 "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert code == 0
    assert "at equal robustness: Ms 1.8 ± 5%" in " ".join(out.split())
    rows = _rows(out)
    for row in MARGIN_ROWS:
        assert len(rows[row]) == 3, row
    assert rows["loop-gain factor on the configured gains"] == ["1.000"] * 3
    ms = [float(value) for value in rows["Ms, max |S|"]]
    assert all(abs(value / MS_TARGET - 1.0) <= MS_TOLERANCE for value in ms)
    assert rows["Ms at the gains the run ended with"][1:] == ["fixed gains"] * 2
    assert float(rows["Ms at the gains the run ended with"][0]) >= ms[0] - 0.01


def test_compare_brings_configured_gains_to_the_common_ms_unless_as_configured(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "firmware.toml"
    config.write_text("[controller.pid]\nkp_permille_per_mm = 15000.0\n"
                      "ki_permille_per_mm_per_s = 800000.0\nkd_permille_s_per_mm = 200.0\n")
    ran: list[Any] = []

    def fake(options: Any, controllers: list[str]) -> dict[str, dict[str, Any]]:
        ran.append(options.firmware.controller.pid)
        return {name: {"faults": [], **{key: 0.0 for _, key, _, _ in ROWS}}
                for name in controllers}

    monkeypatch.setattr("tools.compare_cmd.compare", fake)
    common = ["compare", "--stroke-only", "--config", str(config), "--controllers", "pid"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    equal = _rows(capsys.readouterr().out)
    assert main([*common, "--as-configured", "--out", str(tmp_path / "b")]) == 0
    text = capsys.readouterr().out
    given = _rows(text)
    assert "as configured" in " ".join(text.split())
    factor = float(equal["loop-gain factor on the configured gains"][0])
    assert factor < 0.9
    assert ran[0].kp_permille_per_mm == pytest.approx(15000.0 * factor, rel=2e-3)
    assert float(equal["Ms, max |S|"][0]) == pytest.approx(MS_TARGET, abs=0.01)
    assert given["loop-gain factor on the configured gains"] == ["1.000"]
    assert ran[1].kp_permille_per_mm == 15000.0
    assert float(given["Ms, max |S|"][0]) > MS_TARGET * (1.0 + MS_TOLERANCE)
    assert float(given["loop crossover, Hz"][0]) > float(equal["loop crossover, Hz"][0])
