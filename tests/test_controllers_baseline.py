"""The baseline controllers: their laws term by term, anti-windup, the registry, closed loop."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import pytest

from controller_fw.config import FirmwareConfig
from controller_fw.control import (
    CONTROLLER_NAMES,
    Asmpid,
    AsmpidParams,
    Cascade,
    CascadeParams,
    ControllerConfig,
    Pid,
    PidParams,
    PositionController,
    Setpoint,
    make_controller,
)
from controller_fw.errors import ConfigError

DT_S = 1e-3
MM_S2_PER_PERMILLE = 2.05  # J1 = 0.0291 kg·m², r = 7.958e-4 m/rad, 0.075 N·m per ‰
GRAVITY_PERMILLE = 114.0  # the ram's weight on the main motor
TOOTH_PERMILLE = 160.0  # one roughing tooth, 13 kN at the screw


def _plain_pid(**changes: Any) -> PidParams:
    params = PidParams(kp_permille_per_mm=2.0, ki_permille_per_mm_per_s=10.0,
                       kd_permille_s_per_mm=0.5, derivative_filter_hz=None)
    return replace(params, **changes)


def _plain_cascade(**changes: Any) -> CascadeParams:
    params = CascadeParams(kv_1_s=10.0, velocity_feedforward_gain=1.0,
                           kvp_permille_s_per_mm=2.0, kvi_permille_per_mm=50.0,
                           inertia_permille_per_mm_s2=0.5, static_load_permille=100.0)
    return replace(params, **changes)


# ---------------------------------------------------------------------------------- PID
def test_pid_law_term_by_term_on_two_cycles() -> None:
    pid = Pid(_plain_pid())
    out = pid.update(Setpoint(1.0, 3.0, 0.0), position_mm=0.25, velocity_mm_s=1.0, dt_s=DT_S)
    # e = 0.75 mm, ė = 3 - 1 = 2 mm/s, ∫e = 0.75e-3 mm·s
    terms = pid.internals()
    assert terms["u_p_permille"] == pytest.approx(2.0 * 0.75)
    assert terms["u_i_permille"] == pytest.approx(10.0 * 0.75e-3)
    assert terms["u_d_permille"] == pytest.approx(0.5 * 2.0)
    assert out.torque_permille == pytest.approx(1.5 + 0.0075 + 1.0)
    assert out.error_mm == pytest.approx(0.75)
    assert not out.saturated

    out = pid.update(Setpoint(1.0, 0.0, 0.0), position_mm=0.5, velocity_mm_s=0.5, dt_s=DT_S)
    # e = 0.5, ė = -0.5, ∫e = 0.75e-3 + 0.5e-3
    assert pid.u_i_permille == pytest.approx(10.0 * 1.25e-3)
    assert out.torque_permille == pytest.approx(2.0 * 0.5 + 10.0 * 1.25e-3 - 0.5 * 0.5)


def test_pid_derivative_on_measurement_ignores_the_setpoint_velocity() -> None:
    pid = Pid(_plain_pid(kp_permille_per_mm=0.0, ki_permille_per_mm_per_s=0.0,
                         derivative_on="measurement"))
    out = pid.update(Setpoint(0.0, 50.0, 0.0), 0.0, velocity_mm_s=4.0, dt_s=DT_S)
    assert out.torque_permille == pytest.approx(-0.5 * 4.0)


def test_pid_derivative_filter_is_first_order() -> None:
    pid = Pid(_plain_pid(kp_permille_per_mm=0.0, ki_permille_per_mm_per_s=0.0,
                         derivative_filter_hz=100.0))
    pid.update(Setpoint(0.0, 2.0, 0.0), 0.0, 0.0, DT_S)
    assert pid.derivative_mm_s == pytest.approx(2.0)  # the first rate passes: no history
    pid.update(Setpoint(0.0, 0.0, 0.0), 0.0, 0.0, DT_S)
    alpha = 1.0 - math.exp(-2.0 * math.pi * 100.0 * DT_S)
    assert pid.derivative_mm_s == pytest.approx(2.0 + alpha * (0.0 - 2.0))
    assert pid.internals()["u_d_permille"] == pytest.approx(0.5 * pid.derivative_mm_s)


def test_pid_a_setpoint_jump_does_not_kick_through_the_derivative() -> None:
    pid = Pid()
    pid.update(Setpoint(0.0, 0.0, 0.0), 0.0, 0.0, DT_S)
    pid.update(Setpoint(0.02, 0.0, 0.0), 0.0, 0.0, DT_S)  # the reference jumps 20 µm
    assert pid.internals()["u_d_permille"] == 0.0


def test_pid_anti_windup_holds_the_integral_while_saturated() -> None:
    held = Pid(_plain_pid(torque_limit_permille=1.0))
    free = Pid(_plain_pid(torque_limit_permille=1.0, anti_windup=False))
    for _ in range(100):
        out = held.update(Setpoint(5.0, 0.0, 0.0), 0.0, 0.0, DT_S)
        free.update(Setpoint(5.0, 0.0, 0.0), 0.0, 0.0, DT_S)
        assert out.saturated
        assert out.torque_permille == 1.0
    assert held.u_i_permille == 0.0
    assert free.u_i_permille == pytest.approx(10.0 * 100 * 5.0 * DT_S)
    # Saturated by the D term while e < 0: integrating leads out of the limit, so it goes on.
    out = held.update(Setpoint(-0.05, 10.0, 0.0), 0.0, 0.0, DT_S)
    assert out.saturated
    assert out.torque_permille == 1.0
    assert held.u_i_permille == pytest.approx(10.0 * -0.05 * DT_S)


def test_pid_reset_clears_its_state() -> None:
    pid = Pid()
    for _ in range(5):
        pid.update(Setpoint(1.0, 1.0, 0.0), 0.0, 0.0, DT_S)
    pid.reset(0.0)
    assert pid.u_i_permille == pid.derivative_mm_s == 0.0
    assert all(value == 0.0 for value in pid.internals().values())


# ------------------------------------------------------------------------------ cascade
def test_cascade_law_term_by_term() -> None:
    cascade = Cascade(_plain_cascade())
    out = cascade.update(Setpoint(1.0, 20.0, 300.0), position_mm=0.9, velocity_mm_s=18.0,
                         dt_s=DT_S)
    # e = 0.1 mm; v_ref = 10·0.1 + 20 = 21 mm/s; e_v = 3 mm/s; ∫e_v = 3e-3 mm
    terms = cascade.internals()
    assert terms["velocity_ref_mm_s"] == pytest.approx(21.0)
    assert terms["velocity_error_mm_s"] == pytest.approx(3.0)
    assert terms["u_p_permille"] == pytest.approx(2.0 * 3.0)
    assert terms["u_i_permille"] == pytest.approx(50.0 * 3e-3)
    assert terms["u_ff_permille"] == pytest.approx(0.5 * 300.0 + 100.0)
    assert out.torque_permille == pytest.approx(6.0 + 0.15 + 250.0)
    assert out.error_mm == pytest.approx(0.1)


def test_cascade_velocity_feedforward_gain_scales_the_setpoint_velocity() -> None:
    cascade = Cascade(_plain_cascade(velocity_feedforward_gain=0.5))
    cascade.update(Setpoint(0.0, 20.0, 0.0), 0.0, 0.0, DT_S)
    assert cascade.velocity_ref_mm_s == pytest.approx(10.0)


def test_cascade_velocity_filter_is_first_order() -> None:
    cascade = Cascade(_plain_cascade(velocity_filter_hz=50.0))
    cascade.update(Setpoint(0.0, 0.0, 0.0), 0.0, 10.0, DT_S)
    assert cascade.velocity_filtered_mm_s == 10.0  # starts from the first measurement
    cascade.update(Setpoint(0.0, 0.0, 0.0), 0.0, 0.0, DT_S)
    alpha = 1.0 - math.exp(-2.0 * math.pi * 50.0 * DT_S)
    assert cascade.velocity_filtered_mm_s == pytest.approx(10.0 * (1.0 - alpha))


def test_cascade_anti_windup_holds_the_velocity_integral() -> None:
    cascade = Cascade(_plain_cascade(torque_limit_permille=150.0, static_load_permille=0.0))
    for _ in range(50):
        out = cascade.update(Setpoint(10.0, 0.0, 0.0), 0.0, 0.0, DT_S)
        assert out.saturated
        assert out.torque_permille == 150.0
    assert cascade.velocity_integral_mm == 0.0
    free = Cascade(_plain_cascade(torque_limit_permille=150.0, anti_windup=False))
    for _ in range(50):
        free.update(Setpoint(10.0, 0.0, 0.0), 0.0, 0.0, DT_S)
    assert free.velocity_integral_mm == pytest.approx(50 * 100.0 * DT_S)


def test_cascade_feedback_is_the_equivalent_pid_on_a_held_setpoint() -> None:
    """P = KVP·kv + KVI, D = KVP, I = KVI·kv: the two laws agree cycle by cycle."""
    cas = CascadeParams(inertia_permille_per_mm_s2=0.0, static_load_permille=0.0)
    pid = PidParams(
        kp_permille_per_mm=cas.kvp_permille_s_per_mm * cas.kv_1_s + cas.kvi_permille_per_mm,
        ki_permille_per_mm_per_s=cas.kvi_permille_per_mm * cas.kv_1_s,
        kd_permille_s_per_mm=cas.kvp_permille_s_per_mm,
    )
    cascade, plain = Cascade(cas), Pid(pid)
    previous_mm = 0.0
    for k in range(1, 20):
        x = 0.01 * math.sin(k / 3)
        v = (x - previous_mm) / DT_S  # consistent with x: ∫v dt = x, as in the firmware
        previous_mm = x
        a = cascade.update(Setpoint(0.0, 0.0, 0.0), x, v, DT_S).torque_permille
        b = plain.update(Setpoint(0.0, 0.0, 0.0), x, v, DT_S).torque_permille
        assert a == pytest.approx(b, rel=1e-9, abs=1e-6)


# ----------------------------------------------------------------------------- registry
@pytest.mark.parametrize(("name", "cls"), [("asmpid", Asmpid), ("pid", Pid),
                                            ("cascade", Cascade)])
def test_registry_builds_each_controller_by_name(name: str, cls: type) -> None:
    controller = make_controller(name)
    assert isinstance(controller, cls)
    assert controller.name == name
    assert isinstance(controller.internals(), dict)


def test_registry_passes_the_parameters_through() -> None:
    params = PidParams(kp_permille_per_mm=1.0)
    controller = make_controller("pid", params)
    assert isinstance(controller, Pid)
    assert controller.params is params


def test_registry_refuses_an_unknown_name_listing_the_valid_ones() -> None:
    with pytest.raises(ConfigError, match="must be one of asmpid, pid, cascade") as raised:
        make_controller("lqr")
    assert str(raised.value).endswith(f"{', '.join(CONTROLLER_NAMES)}, got 'lqr'")
    assert CONTROLLER_NAMES[:3] == ("asmpid", "pid", "cascade")


def test_registry_refuses_the_parameters_of_another_controller() -> None:
    with pytest.raises(ConfigError, match="'pid' takes PidParams, got AsmpidParams"):
        make_controller("pid", AsmpidParams())


def test_registry_reads_a_mapping_like_the_configuration_file() -> None:
    controller = make_controller("cascade", {"kv_1_s": 30, "velocity_filter_hz": "none"})
    assert isinstance(controller, Cascade)
    assert controller.params.kv_1_s == 30.0
    with pytest.raises(ConfigError, match=r"^controller.pid.kp_permille_per_mm: must be >= 0"):
        make_controller("pid", {"kp_permille_per_mm": -1})


def test_controller_config_selects_and_makes_the_controller() -> None:
    config = ControllerConfig(type="cascade", cascade=CascadeParams(kv_1_s=20.0))
    controller = config.make()
    assert isinstance(controller, Cascade)
    assert controller.params.kv_1_s == 20.0
    assert config.params() is config.cascade
    with pytest.raises(ConfigError, match=r"controller\.type must be one of"):
        ControllerConfig(type="PID")


def test_firmware_config_keeps_asmpid_at_the_top() -> None:
    config = FirmwareConfig(controller=ControllerConfig(asmpid=AsmpidParams(kp0=50.0)))
    assert config.asmpid is config.controller.asmpid
    assert config.asmpid.kp0 == 50.0


@pytest.mark.parametrize(
    ("params", "field"),
    [(lambda: PidParams(kp_permille_per_mm=-1.0), "pid.kp_permille_per_mm"),
     (lambda: PidParams(ki_permille_per_mm_per_s=math.inf), "pid.ki_permille_per_mm_per_s"),
     (lambda: PidParams(derivative_on="setpoint"), "pid.derivative_on"),
     (lambda: PidParams(derivative_filter_hz=0.0), "pid.derivative_filter_hz"),
     (lambda: PidParams(torque_limit_permille=0.0), "pid.torque_limit_permille"),
     (lambda: CascadeParams(kv_1_s=-1.0), "cascade.kv_1_s"),
     (lambda: CascadeParams(kvp_permille_s_per_mm=0.0), "cascade.kvp_permille_s_per_mm"),
     (lambda: CascadeParams(velocity_filter_hz=-5.0), "cascade.velocity_filter_hz"),
     (lambda: CascadeParams(static_load_permille=3000.0), "cascade.static_load_permille")],
)
def test_bad_parameters_name_the_field(params: Callable[[], object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        params()


# -------------------------------------------------------------------------- closed loop
Reference = Callable[[int], Setpoint]


def _rigid_axis(
    controller: PositionController, reference: Reference, load_permille: Callable[[int], float],
    cycles: int,
) -> tuple[list[float], list[float]]:
    """A rigid ram, 1 ‰ → 2.05 mm/s², the torque applied one period after it is computed.

    The controller sees the position sampled at each cycle and its backward difference, as
    the firmware does. Returns the error and the command of every cycle.
    """
    x_mm = v_mm_s = 0.0
    previous_mm = x_mm
    applied = 0.0
    errors, torques = [], []
    controller.reset(x_mm)
    for k in range(cycles):
        velocity = (x_mm - previous_mm) / DT_S
        previous_mm = x_mm
        setpoint = reference(k)
        out = controller.update(setpoint, x_mm, velocity, DT_S)
        errors.append(setpoint.position_mm - x_mm)
        torques.append(out.torque_permille)
        a_mm_s2 = (applied - load_permille(k)) * MM_S2_PER_PERMILLE
        x_mm += v_mm_s * DT_S + 0.5 * a_mm_s2 * DT_S**2
        v_mm_s += a_mm_s2 * DT_S
        applied = out.torque_permille  # one period of transport delay
    return errors, torques


def _ramp(k: int) -> Setpoint:
    """Hold 0.1 s, accelerate at 1 m/s² for 0.1 s, then 100 mm/s."""
    t_s = k * DT_S
    if t_s < 0.1:
        return Setpoint(0.0, 0.0, 0.0)
    if t_s < 0.2:
        tau = t_s - 0.1
        return Setpoint(500.0 * tau**2, 1000.0 * tau, 1000.0)
    return Setpoint(5.0 + 100.0 * (t_s - 0.2), 100.0, 0.0)


def _load_with_tooth(k: int) -> float:
    return GRAVITY_PERMILLE + (TOOTH_PERMILLE if k >= 500 else 0.0)


BASELINES = [pytest.param(Pid, id="pid"), pytest.param(Cascade, id="cascade")]


@pytest.mark.parametrize("factory", BASELINES)
def test_baseline_holds_the_ram_against_gravity(factory: Callable[[], PositionController]) -> None:
    errors, torques = _rigid_axis(factory(), lambda k: Setpoint(0.0, 0.0, 0.0),
                                  lambda k: GRAVITY_PERMILLE, 1500)
    assert max(abs(e) for e in errors) < 0.015  # the first sag (PID ≈ 10 µm, cascade < 1 µm)
    assert max(abs(e) for e in errors[1000:]) < 1e-6
    assert torques[-1] == pytest.approx(GRAVITY_PERMILLE, abs=0.01)


@pytest.mark.parametrize("factory", BASELINES)
def test_baseline_tracks_the_cutting_ramp_through_a_tooth_step(
    factory: Callable[[], PositionController],
) -> None:
    """100 mm/s against gravity; a 160 ‰ tooth arrives at 0.5 s.

    Bounds: 25 µm after the tooth (the rigid model gives 13–15 µm), back under 0.5 µm within
    0.2 s; the acceleration phase stays under 50 µm (PID, no feed-forward: 37 µm) or 20 µm
    (cascade: 15 µm), and under 1 µm from 0.2 s into the plateau.
    """
    controller = factory()
    errors, torques = _rigid_axis(controller, _ramp, _load_with_tooth, 1000)
    bound_mm = 0.050 if isinstance(controller, Pid) else 0.020
    assert max(abs(e) for e in errors[100:500]) < bound_mm
    assert max(abs(e) for e in errors[400:500]) < 1e-3  # settled on the plateau
    assert max(abs(e) for e in errors[500:]) < 0.025
    assert max(abs(e) for e in errors[700:]) < 5e-4
    assert max(abs(u) for u in torques) < 2800.0  # never saturated
    assert torques[-1] == pytest.approx(GRAVITY_PERMILLE + TOOTH_PERMILLE, abs=1.0)


def test_pid_without_integral_leaves_the_static_error_kp_predicts() -> None:
    pid = Pid(PidParams(ki_permille_per_mm_per_s=0.0))
    errors, _ = _rigid_axis(pid, lambda k: Setpoint(0.0, 0.0, 0.0),
                            lambda k: GRAVITY_PERMILLE, 1000)
    # The ram sags below the setpoint until KP·e carries the weight.
    assert errors[-1] == pytest.approx(GRAVITY_PERMILLE / PidParams().kp_permille_per_mm,
                                       rel=1e-3)
