"""The shaping rule of the default gains: every default law is the rule's shape at Ms 1.8, and
ASMPID's K̂D bound is where the loop leaves the comparison's band."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from controller_fw.control import AsmpidParams, CascadeParams, PidParams
from tools.loop_analysis import (
    MS_TARGET,
    MS_TOLERANCE,
    cut_margins,
    cut_plants,
    law_margins,
    law_name,
    load_step_error_mm,
)
from tools.loop_shape import (
    LOAD_STEP_N,
    LOAD_STEP_WINDOW_S,
    MT_LIMIT,
    SHAPE_NAMES,
    best_shape,
    kd_bound,
    score,
    shape_of,
    with_shape,
)

DEFAULT_LAWS = [pytest.param(AsmpidParams(), id="asmpid"), pytest.param(PidParams(), id="pid"),
                pytest.param(CascadeParams(), id="cascade")]


@pytest.mark.parametrize("params", DEFAULT_LAWS)
def test_a_shape_is_set_and_read_back(params: Any) -> None:
    shape = {name: value * 1.3 for name, value in shape_of(params).items()}
    reshaped = with_shape(params, shape)
    assert shape_of(reshaped) == pytest.approx(shape)
    assert set(shape) == set(SHAPE_NAMES[law_name(params)])


def test_asmpid_keeps_its_proportional_gain_and_its_bounds_in_proportion() -> None:
    params = AsmpidParams()
    reshaped = with_shape(params, {"ki_over_kp_1_s": 2.0 * shape_of(params)["ki_over_kp_1_s"]})
    assert isinstance(reshaped, AsmpidParams)
    assert (reshaped.kp0, reshaped.boundary_layer_mm_s) == (params.kp0,
                                                            params.boundary_layer_mm_s)
    assert reshaped.ki0 == pytest.approx(2.0 * params.ki0)
    assert reshaped.ki_bounds[1] == pytest.approx(2.0 * params.ki_bounds[1])
    assert reshaped.kd0 == params.kd0


@pytest.mark.parametrize(("shape", "message"), [
    ({"tn_s": 0.02}, r"^pid has no shape ratio tn_s: expected ki_over_kp_1_s, kd_over_kp_s$"),
    ({"kd_over_kp_s": -1.0}, r"^shape ratios must be finite and > 0: kd_over_kp_s$"),
    ({"ki_over_kp_1_s": math.nan}, r"^shape ratios must be finite and > 0: ki_over_kp_1_s$"),
])
def test_a_wrong_shape_is_refused_by_name(shape: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        with_shape(PidParams(), shape)


def test_a_search_from_a_zero_ratio_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"needs every ratio > 0: kd_over_kp_s is 0$"):
        best_shape(PidParams(kd_permille_s_per_mm=0.0))


@pytest.mark.parametrize("params", DEFAULT_LAWS)
def test_the_score_is_taken_at_the_common_ms(params: Any) -> None:
    """The size is the Ms 1.8 of the margins; Mt and the IAE are those of that loop."""
    found = score(with_shape(params, {name: 0.9 * value
                                      for name, value in shape_of(params).items()}))
    assert cut_margins(found.params).margins.ms == pytest.approx(MS_TARGET, rel=2e-3)
    refined_mt = max(law_margins(found.params, plant).mt for plant in cut_plants())
    assert found.mt == pytest.approx(refined_mt, rel=2e-3)
    errors = [load_step_error_mm(found.params, plant, force_n=LOAD_STEP_N,
                                 duration_s=LOAD_STEP_WINDOW_S) for plant in cut_plants()]
    assert found.iae_mm_s == pytest.approx(max(float(np.sum(np.abs(e))) * 1e-3
                                               for e in errors))


@pytest.mark.parametrize("params", DEFAULT_LAWS)
def test_every_default_law_is_the_rules_shape(params: Any) -> None:
    """The defaults are admitted (Mt ≤ 1.5 at Ms 1.8) and no admitted shape the rule finds
    near them leaves less error after the load step (beyond the gains' rounding)."""
    default = score(params)
    assert default.mt <= MT_LIMIT * 1.002
    assert default.factor == pytest.approx(1.0, abs=0.005)
    best = best_shape(params)
    assert best.mt <= MT_LIMIT * 1.001
    assert default.iae_mm_s <= best.iae_mm_s * 1.02


def test_the_rule_moves_a_shape_that_is_off_its_optimum() -> None:
    """The search is not a no-op: from the design's ASMPID shape (λ 40, K̂I0 over its
    proportional gain ≈ 16/s) it finds an admitted shape with far less error."""
    design = with_shape(AsmpidParams(), {"lambda_1_s": 40.0, "ki_over_kp_1_s": 16.0,
                                         "kd_over_kp_s": 3.1e-4})
    before, after = score(design), best_shape(design)
    assert after.mt <= MT_LIMIT * 1.001
    assert after.iae_mm_s < 0.5 * before.iae_mm_s


def test_asmpids_kd_bound_is_where_its_loop_leaves_the_band() -> None:
    params = AsmpidParams()
    bound = kd_bound(params)
    assert params.kd_bounds[1] == pytest.approx(bound, rel=5e-3)
    at_bound = cut_margins(params, gains=(params.kp0, params.ki0, bound)).margins
    assert at_bound.ms == pytest.approx(MS_TARGET * (1.0 + MS_TOLERANCE), rel=1e-3)
