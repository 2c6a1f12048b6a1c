"""ASMPID: the paper's law, its practical options, and closed-loop behaviour."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller_fw.control.asmpid import B_MAIN_AXIS_MM_S2_PER_PERMILLE, Asmpid, AsmpidParams
from controller_fw.control.base import ControlOutput, Setpoint, clamp, low_pass
from controller_fw.errors import ConfigError

DT_S = 1e-3


def _hold(position_mm: float = 0.0) -> Setpoint:
    return Setpoint(position_mm, 0.0, 0.0)


def test_sliding_surface_and_output_follow_equations_11_and_14() -> None:
    params = AsmpidParams.paper(gamma_p=0.0, gamma_i=0.0, gamma_d=0.0)
    ctl = Asmpid(params)
    out = ctl.update(Setpoint(1.0, 2.0, 0.0), position_mm=0.5, velocity_mm_s=1.0, dt_s=DT_S)
    e, de = 0.5, 1.0
    s = de + params.lambda_1_s * e
    expected = params.kp0 * s + params.ki0 * s * DT_S + params.eta_permille * 1.0
    # First update: no previous s, so ds/dt = 0.
    assert out.torque_permille == pytest.approx(expected)
    assert out.error_mm == pytest.approx(e)
    assert ctl.internals()["s_mm_s"] == pytest.approx(s)


def test_plain_law_only_ever_grows_kp() -> None:
    ctl = Asmpid(AsmpidParams.paper())
    previous = ctl.kp
    for k in range(200):
        ctl.update(_hold(math.sin(k / 10)), position_mm=0.0, velocity_mm_s=0.0, dt_s=DT_S)
        assert ctl.kp >= previous
        previous = ctl.kp
    assert ctl.kp > AsmpidParams().kp0


def test_adaptive_laws_match_equation_18() -> None:
    params = AsmpidParams(gamma_p=2.0, gamma_i=50.0, gamma_d=0.1, b_gain=1.5,
                          derivative_filter_hz=None, boundary_layer_mm_s=None,
                          kd_bounds=(0.0, 1.0))
    ctl = Asmpid(params)
    ctl.update(_hold(0.01), 0.0, 0.0, DT_S)
    s1, int1 = ctl.s_mm_s, ctl.s_integral_mm
    kp1, ki1, kd1 = ctl.kp, ctl.ki, ctl.kd
    ctl.update(_hold(0.02), 0.0, 0.0, DT_S)
    s2, int2, ds2 = ctl.s_mm_s, ctl.s_integral_mm, ctl.ds_dt_mm_s2
    assert ds2 == pytest.approx((s2 - s1) / DT_S)
    assert ctl.kp - kp1 == pytest.approx(2.0 * 1.5 * s2 * s2 * DT_S)
    assert ctl.ki - ki1 == pytest.approx(50.0 * 1.5 * s2 * int2 * DT_S)
    assert ctl.kd - kd1 == pytest.approx(0.1 * 1.5 * s2 * ds2 * DT_S)
    assert int2 == pytest.approx(int1 + s2 * DT_S)


def test_b_is_the_model_value_and_gamma_times_b_keeps_the_adaptation() -> None:
    """b(X) = 2.003 mm/s² per ‰ on the main axis; γ·b is what the law had with b = 1."""
    params = AsmpidParams()
    assert params.b_gain == B_MAIN_AXIS_MM_S2_PER_PERMILLE == pytest.approx(2.003)
    products = (params.gamma_p * params.b_gain, params.gamma_i * params.b_gain,
                params.gamma_d * params.b_gain)
    assert products == pytest.approx((1.0, 100.0, 0.01), rel=1e-12)
    plain = AsmpidParams.paper()
    assert plain.gamma_p == plain.gamma_i == plain.gamma_d == params.gamma_p
    # One update adapts K̂P by γ·b·s²·dt: the same as γ = 1 with b = 1.
    ctl, old = Asmpid(params), Asmpid(AsmpidParams(gamma_p=1.0, gamma_i=100.0, gamma_d=0.01,
                                                   b_gain=1.0))
    for controller in (ctl, old):
        controller.update(_hold(0.01), 0.0, 0.0, DT_S)
        controller.update(_hold(0.02), 0.0, 0.0, DT_S)
    assert (ctl.kp, ctl.ki, ctl.kd) == pytest.approx((old.kp, old.ki, old.kd), rel=1e-12)
    assert ctl.kp > params.kp0


def test_boundary_layer_replaces_sign_inside_phi() -> None:
    inside = Asmpid(AsmpidParams(lambda_1_s=40.0, gamma_p=0, gamma_i=0, gamma_d=0, kp0=0,
                                 ki0=0, kd0=0, boundary_layer_mm_s=1.6))
    out = inside.update(_hold(0.01), 0.0, 0.0, DT_S)  # s = 0.4 mm/s < Φ = 1.6
    assert out.torque_permille == pytest.approx(150.0 * 0.4 / 1.6)
    sign = Asmpid(AsmpidParams(gamma_p=0, gamma_i=0, gamma_d=0, kp0=0, ki0=0, kd0=0,
                               boundary_layer_mm_s=None))
    assert sign.update(_hold(0.01), 0.0, 0.0, DT_S).torque_permille == pytest.approx(150.0)


def test_saturation_holds_the_integral_and_the_gains() -> None:
    ctl = Asmpid(AsmpidParams(torque_limit_permille=100.0))
    for _ in range(50):
        out = ctl.update(_hold(10.0), 0.0, 0.0, DT_S)
        assert out.saturated
        assert out.torque_permille == pytest.approx(100.0)
    assert ctl.s_integral_mm == 0.0
    assert (ctl.kp, ctl.ki, ctl.kd) == (ctl.params.kp0, ctl.params.ki0, ctl.params.kd0)


def test_gain_bounds_project() -> None:
    ctl = Asmpid(AsmpidParams(gamma_p=1e6, kp_bounds=(0.0, 120.0)))
    for _ in range(20):
        ctl.update(_hold(0.05), 0.0, 0.0, DT_S)
    assert ctl.kp == 120.0


def test_dead_zone_stops_adaptation_for_small_s() -> None:
    ctl = Asmpid(AsmpidParams(lambda_1_s=40.0, adaptation_dead_zone_mm_s=1.0))
    for _ in range(100):
        ctl.update(_hold(0.01), 0.0, 0.0, DT_S)  # s = 0.4 mm/s
    assert (ctl.kp, ctl.ki, ctl.kd) == (ctl.params.kp0, ctl.params.ki0, ctl.params.kd0)


def test_sigma_modification_pulls_gains_back() -> None:
    ctl = Asmpid(AsmpidParams(sigma_1_s=5.0))
    ctl.kp = 200.0
    ctl.update(_hold(0.0), 0.0, 0.0, DT_S)  # s = 0: only the leak acts
    assert ctl.kp == pytest.approx(200.0 - 5.0 * DT_S * (200.0 - ctl.params.kp0))


def test_reset_restores_initial_gains() -> None:
    ctl = Asmpid()
    for _ in range(10):
        ctl.update(_hold(0.1), 0.0, 0.0, DT_S)  # inside the torque limit: the state moves
    assert ctl.s_integral_mm != 0.0 and ctl.kp != ctl.params.kp0
    ctl.reset(0.0)
    p = ctl.params
    assert (ctl.kp, ctl.ki, ctl.kd, ctl.s_integral_mm) == (p.kp0, p.ki0, p.kd0, 0.0)


def test_new_parameters_take_effect_as_a_new_law_s() -> None:
    """Parameters set on a running law, then a reset: it runs as a law built with them."""
    other = AsmpidParams(lambda_1_s=30.0, kp0=80.0, eta_permille=90.0, kp_bounds=(10.0, 900.0),
                         derivative_filter_hz=None, torque_limit_permille=500.0)
    ctl = Asmpid()
    for _ in range(10):
        ctl.update(_hold(0.1), 0.0, 0.0, DT_S)
    ctl.params = other
    ctl.reset(0.0)
    fresh = Asmpid(other)
    for k in range(50):
        setpoint = _hold(0.05 * math.sin(k / 5.0))
        assert ctl.update(setpoint, 0.0, 0.0, DT_S) == fresh.update(setpoint, 0.0, 0.0, DT_S)
    assert ctl.params is other and ctl.internals() == fresh.internals()


def test_closed_loop_holds_a_mass_against_a_constant_load() -> None:
    """A rigid axis (J reflected to mm) with gravity: the error settles to near zero."""
    ctl = Asmpid()
    # 1 per-mille (0.075 N·m) accelerates J1 = 0.0291 kg·m² at 2.58 rad/s², 2.05 mm/s² of ram.
    mass_permille_per_mm_s2 = 0.49
    load_permille = 114.0  # gravity of the ram on the main motor
    x, v = 0.0, 0.0
    peak = 0.0
    for k in range(3000):
        out = ctl.update(_hold(0.0), x, v, DT_S)
        a = (out.torque_permille - load_permille) / mass_permille_per_mm_s2
        v += a * DT_S
        x += v * DT_S
        if k > 1500:
            peak = max(peak, abs(x))
    assert peak < 1e-3


@pytest.mark.parametrize(
    ("field", "value"),
    [("lambda_1_s", 0.0), ("eta_permille", -1.0), ("boundary_layer_mm_s", 0.0),
     ("kp_bounds", (100.0, 200.0))],
)
def test_bad_parameters_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        AsmpidParams(**{field: value})  # type: ignore[arg-type]


class _ReferenceAsmpid:
    """The law written with :func:`clamp` and :func:`low_pass`, as in the module docstring,
    reading its parameters from the dataclass each cycle: the reference the written-out
    limits, the kept filter weight and the law's copies of its parameters must equal exactly.
    Its own class, not a subclass: the compiled build's law takes no Python subclasses."""

    def __init__(self, params: AsmpidParams) -> None:
        self.params = params
        self.kp, self.ki, self.kd = params.kp0, params.ki0, params.kd0
        self.s_mm_s = self.s_integral_mm = self.ds_dt_mm_s2 = 0.0
        self.u_pid_permille = self.u_switch_permille = 0.0
        self._s_prev_mm_s: float | None = None

    def internals(self) -> dict[str, float]:
        return {"s_mm_s": self.s_mm_s, "s_integral_mm": self.s_integral_mm,
                "ds_dt_mm_s2": self.ds_dt_mm_s2, "kp": self.kp, "ki": self.ki, "kd": self.kd,
                "u_pid_permille": self.u_pid_permille,
                "u_switch_permille": self.u_switch_permille}

    def update(self, setpoint: Setpoint, position_mm: float, velocity_mm_s: float,
               dt_s: float) -> ControlOutput:
        p = self.params
        error_mm = setpoint.position_mm - position_mm
        s = (setpoint.velocity_mm_s - velocity_mm_s) + p.lambda_1_s * error_mm
        raw_ds = 0.0 if self._s_prev_mm_s is None else (s - self._s_prev_mm_s) / dt_s
        self._s_prev_mm_s = s
        ds = (raw_ds if p.derivative_filter_hz is None
              else low_pass(self.ds_dt_mm_s2, raw_ds, p.derivative_filter_hz, dt_s))
        integral = self.s_integral_mm + s * dt_s
        if p.boundary_layer_mm_s is None:
            switching = p.eta_permille * (1.0 if s > 0 else -1.0 if s < 0 else 0.0)
        else:
            switching = p.eta_permille * clamp(s / p.boundary_layer_mm_s, -1.0, 1.0)
        u_pid = self.kp * s + self.ki * integral + self.kd * ds
        u = u_pid + switching
        limit = p.torque_limit_permille
        saturated = abs(u) > limit
        if saturated and p.anti_windup and s * u > 0:
            integral = self.s_integral_mm
            u_pid = self.kp * s + self.ki * integral + self.kd * ds
            u = u_pid + switching
        u_out = clamp(u, -limit, limit)
        if not (saturated and p.anti_windup):
            rate = p.b_gain * s * dt_s if abs(s) > p.adaptation_dead_zone_mm_s else 0.0
            leak = p.sigma_1_s * dt_s
            self.kp = clamp(self.kp + p.gamma_p * rate * s - leak * (self.kp - p.kp0),
                            *p.kp_bounds)
            self.ki = clamp(self.ki + p.gamma_i * rate * integral - leak * (self.ki - p.ki0),
                            *p.ki_bounds)
            self.kd = clamp(self.kd + p.gamma_d * rate * ds - leak * (self.kd - p.kd0),
                            *p.kd_bounds)
        self.s_mm_s, self.s_integral_mm, self.ds_dt_mm_s2 = s, integral, ds
        self.u_pid_permille, self.u_switch_permille = u_pid, switching
        return ControlOutput(u_out, saturated, error_mm)


_ERRORS_MM = st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=1, max_size=60)


@settings(max_examples=150, deadline=None)
@given(errors_mm=_ERRORS_MM, paper=st.booleans(), limit=st.sampled_from([50.0, 2800.0]),
       sigma=st.sampled_from([0.0, 0.5]), dt_s=st.sampled_from([DT_S, 2 * DT_S]))
def test_the_law_equals_its_reference_with_clamp_and_low_pass_exactly(
        errors_mm: list[float], paper: bool, limit: float, sigma: float, dt_s: float) -> None:
    make: Callable[..., AsmpidParams] = AsmpidParams.paper if paper else AsmpidParams
    params = make(torque_limit_permille=limit, sigma_1_s=sigma, adaptation_dead_zone_mm_s=0.5)
    law, reference = Asmpid(params), _ReferenceAsmpid(params)
    for k, error_mm in enumerate(errors_mm):
        step_s = dt_s if k % 7 else DT_S  # the filter's weight for a new step, then back
        setpoint = Setpoint(error_mm, 10.0 * error_mm, 0.0)
        assert law.update(setpoint, 0.0, 1.0, step_s) == reference.update(setpoint, 0.0, 1.0,
                                                                          step_s)
        assert law.internals() == reference.internals()
