"""The paper's plain ASMPID law, selectable by name: the CLI, the TOML file and its outcome."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller_fw.config_file import dump_config, loads_config
from controller_fw.control import (
    COMPARED_NAMES,
    CONTROLLER_NAMES,
    Asmpid,
    AsmpidPaper,
    ControllerConfig,
    default_params,
    make_controller,
)
from controller_fw.control.asmpid import AsmpidParams
from controller_fw.errors import ConfigError
from rig.lockstep import CONTROLLERS, BenchOptions, BenchResult, run_bench
from rig.trace import load_columns
from tools.cli import build_parser, main
from tools.tuning.study import StudySettings


def test_the_plain_law_is_registered_with_every_practical_option_off() -> None:
    assert "asmpid-paper" in CONTROLLER_NAMES and "asmpid-paper" in CONTROLLERS
    assert "asmpid-paper" not in COMPARED_NAMES  # selectable, not compared by default
    controller = make_controller("asmpid-paper")
    assert isinstance(controller, AsmpidPaper) and controller.name == "asmpid-paper"
    p = controller.params
    assert p == AsmpidParams.paper() == default_params("asmpid-paper")
    assert p.boundary_layer_mm_s is None and p.derivative_filter_hz is None
    assert p.gamma_p == p.gamma_i == p.gamma_d
    assert p.adaptation_dead_zone_mm_s == 0.0 and p.sigma_1_s == 0.0
    assert p.kd_bounds == (-float("inf"), float("inf")) and not p.anti_windup
    practical = make_controller("asmpid")
    assert isinstance(practical, Asmpid) and practical.params != p  # another law


def test_the_command_lines_accept_the_plain_law() -> None:
    parser = build_parser()
    assert parser.parse_args(["bench", "--controller", "asmpid-paper"]).controller == (
        "asmpid-paper")
    with pytest.raises(SystemExit):
        parser.parse_args(["bench", "--controller", "asmpid-plain"])
    args = parser.parse_args(["study", "--controllers", "asmpid-paper,pid,cascade"])
    assert args.controllers == "asmpid-paper,pid,cascade"
    assert StudySettings(controllers=("asmpid-paper", "pid")).command().endswith(
        "--controllers asmpid-paper,pid")


def test_the_configuration_file_selects_the_plain_law_and_its_table() -> None:
    config = loads_config('[controller]\ntype = "asmpid-paper"\n')
    assert config.controller.type == "asmpid-paper"
    assert config.controller.params() == AsmpidParams.paper()
    assert config.controller.make().name == "asmpid-paper"
    tuned = loads_config('[controller]\ntype = "asmpid-paper"\n'
                         "[controller.asmpid_paper]\nkp0 = 100\n")
    assert tuned.controller.params() == AsmpidParams.paper(kp0=100.0)  # over the plain law
    assert tuned.controller.asmpid == AsmpidParams()  # the practical law's table untouched
    assert loads_config(dump_config(tuned)) == tuned
    with pytest.raises(ConfigError, match=r"^controller.asmpid_paper.gamma_d: must be >= 0"):
        loads_config("[controller.asmpid_paper]\ngamma_d = -1\n")
    with pytest.raises(ConfigError, match="asmpid-paper, got 'paper'"):
        ControllerConfig(type="paper")


# ---------------------------------------------------------------------- its outcome
SHORT = ["--stroke-only", "--stroke-mm", "200", "--duration", "4"]
KD_UNSTABLE = 0.5
"""A fixed K̂D (‰·s²/mm) at which the loop with the raw ds/dt is unstable: it rings at the
torque limit (docs/asmpid-paper.md; the edge is at ≈ 0.48)."""


def test_the_plain_law_stops_with_a_following_error_and_says_so(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "paper"
    assert main(["bench", "--controller", "asmpid-paper", *SHORT, "--out", str(out)]) == 1
    table = capsys.readouterr().out
    assert "asmpid-paper" in table and "following error" in table
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "asmpid-paper"
    assert len(summary["faults"]) == 1
    assert "main) following error" in summary["faults"][0]
    assert summary["cycles_completed"] == 0
    trace = load_columns(out / "trace.npz")
    run_s = trace["t_s"][-1] - trace["t_s"][0]
    assert run_s < 0.5  # it stops within the first half second of the stroke
    params = AsmpidParams.paper()
    kd, s = trace["kd"], trace["s_mm_s"]
    assert kd.max() > 10_000 * params.kd0  # K̂D ran away: γ·b·s·ds/dt on the raw ds/dt
    assert kd.max() > KD_UNSTABLE  # far past the fixed K̂D at which the loop is unstable
    # K̂D(n) = K̂D(0) + ½γb·(s_n² − s_0²) + ½γb·Σ (s_k − s_{k−1})²: the square and the ratchet
    gb = params.gamma_d * params.b_gain
    square = 0.5 * gb * (s**2 - s[0] ** 2)
    ratchet = 0.5 * gb * np.concatenate(([0.0], np.cumsum(np.diff(s) ** 2)))
    np.testing.assert_allclose(kd, kd[0] + square + ratchet, rtol=1e-9, atol=1e-9)
    assert ratchet[-1] > 100 * params.kd0 and square[-1] > 100 * params.kd0


def _stroke(params: AsmpidParams, stroke_mm: float = 200.0) -> BenchResult:
    """The stroke alone under the plain law with ``params``, no run folder."""
    base = BenchOptions(stroke_mm=stroke_mm, machine_cycle=False)
    config = replace(ControllerConfig(type="asmpid-paper"), asmpid_paper=params)
    return run_bench(replace(base, controller="asmpid-paper",
                             firmware=replace(base.firmware, controller=config)))


def test_both_ends_of_the_kd_bounds_are_needed() -> None:
    """Without the lower bound K̂D runs away upwards; without the upper one the adaptation
    drives it negative (negative damping): the loop fails either way."""
    low, high = AsmpidParams().kd_bounds
    kd0 = AsmpidParams.paper().kd0
    upper_only = _stroke(AsmpidParams.paper(kd_bounds=(-math.inf, high)))
    assert len(upper_only.summary["faults"]) == 1
    assert "following error" in upper_only.summary["faults"][0]
    kd = upper_only.trace.column("kd")
    assert kd.max() <= high and kd.min() < -10_000 * kd0
    lower_only = _stroke(AsmpidParams.paper(kd_bounds=(low, math.inf)))
    assert len(lower_only.summary["faults"]) == 1
    assert "following error" in lower_only.summary["faults"][0]
    assert lower_only.trace.column("kd").max() > 10_000 * kd0


def test_bounding_kd_alone_lets_the_plain_law_finish_the_stroke() -> None:
    """The minimal option (docs/asmpid-paper.md): K̂D projected onto its bounds."""
    practical = AsmpidParams()
    bounds = practical.kd_bounds
    assert bounds[1] < KD_UNSTABLE  # the bound keeps K̂D inside the stable band
    result = _stroke(AsmpidParams.paper(kd_bounds=bounds))
    assert result.summary["faults"] == []
    assert result.summary["tracking_error_peak_mm"] < 0.02
    kd = result.trace.column("kd")
    assert bounds[0] <= kd.min() and kd.max() <= bounds[1]
    assert kd.min() == pytest.approx(bounds[0])  # the adaptation rides both bounds
    assert kd.max() == pytest.approx(bounds[1])
    torque = result.trace.column("torque_command_permille")
    assert np.abs(torque).max() < practical.torque_limit_permille  # never at the limit
