"""Jerk-limited motion plans: limits, continuity, phases, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller_fw.errors import ConfigError
from controller_fw.trajectory import Hold, MotionLimits, MotionPlan, Move, StrokeSpec


def _sampled(plan: MotionPlan, dt_s: float = 1e-3) -> np.ndarray:
    times = np.arange(0.0, plan.duration_s + dt_s, dt_s)
    return np.array([[s.position_m, s.velocity_m_s, s.acceleration_m_s2]
                     for s in map(plan.sample, times)])


def test_default_stroke_goes_up_1235_mm_at_100_and_back_at_200() -> None:
    plan = StrokeSpec().plan()
    samples = _sampled(plan)
    assert samples[:, 0].max() == pytest.approx(1.235)
    assert samples[:, 1].max() == pytest.approx(0.100)
    assert samples[:, 1].min() == pytest.approx(-0.200)
    assert samples[-1, 0] == pytest.approx(0.0)
    phases = [name for name, _, _ in plan.phase_windows()]
    assert phases == ["settle", "cut", "top_dwell", "return", "bottom_dwell"]
    # A rest-to-rest move reaching v and a takes d/v + v/a + a/j.
    cut_s = 1.235 / 0.1 + 0.1 / 1.0 + 1.0 / 10.0
    return_s = 1.235 / 0.2 + 0.2 / 1.0 + 1.0 / 10.0
    assert plan.duration_s == pytest.approx(0.5 + cut_s + 0.3 + return_s + 0.3, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(
    distance_m=st.floats(min_value=-1.2, max_value=1.2).filter(lambda d: abs(d) > 1e-4),
    velocity=st.floats(min_value=0.01, max_value=0.3),
    acceleration=st.floats(min_value=0.1, max_value=3.0),
    jerk=st.floats(min_value=1.0, max_value=50.0),
)
def test_moves_never_exceed_their_limits(
    distance_m: float, velocity: float, acceleration: float, jerk: float
) -> None:
    limits = MotionLimits(velocity, acceleration, jerk)
    plan = MotionPlan([Move("m", 0.0, distance_m, limits)])
    dt_s = 5e-4
    samples = _sampled(plan, dt_s)
    assert np.abs(samples[:, 1]).max() <= velocity * (1 + 1e-9)
    assert np.abs(samples[:, 2]).max() <= acceleration * (1 + 1e-9)
    jerk_seen = np.abs(np.diff(samples[:, 2])) / dt_s
    assert jerk_seen.max() <= jerk * (1 + 1e-6)
    assert samples[-1, 0] == pytest.approx(distance_m, abs=1e-9)


def test_plan_holds_its_end_and_clamps_before_start() -> None:
    plan = MotionPlan([Hold("a", 0.2, 1.0)])
    assert plan.sample(-1.0).position_m == 0.2
    assert plan.sample(5.0).position_m == 0.2


def test_discontinuous_plan_is_refused() -> None:
    with pytest.raises(ConfigError, match="starts at"):
        MotionPlan([Hold("a", 0.0, 1.0), Hold("b", 0.1, 1.0)])


@pytest.mark.parametrize("field", ["velocity_m_s", "acceleration_m_s2", "jerk_m_s3"])
def test_bad_limits_name_the_field(field: str) -> None:
    values = {"velocity_m_s": 0.1, "acceleration_m_s2": 1.0, "jerk_m_s3": 10.0, field: 0.0}
    with pytest.raises(ConfigError, match=field):
        MotionLimits(**values)
