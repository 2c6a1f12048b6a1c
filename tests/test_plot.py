"""``broach plot``: the figures of a run folder, checked by structure, not pixels."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from matplotlib.figure import Figure

from tools.bench import BenchOptions, run_bench
from tools.cli import main
from tools.plot import build_figures, load_trace, plot_run

Columns = dict[str, npt.NDArray[np.float64]]
UNIT = re.compile(r"\[[^\]]+\]$")

EXPECTED = {  # stem: per axis (title, line labels)
    "position_velocity": [("a) ram position", ["reference (REF)", "ram", "motor encoder"]),
                          ("b) ram velocity", ["reference (REF)", "ram"])],
    "force": [("broaching force", ["cutting force", "design force 80 kN"])],
    "torque_power": [("a) motor torque", ["motor torque", "torque command"]),
                     ("b) motor power", ["mechanical power T·ω"])],
    "tracking_error": [("tracking error", ["encoder error x_d − x",
                                           "ram deviation (screw compression)"])],
    "asmpid_gains": [("sliding surface s", ["sliding surface s"]), ("K̂P", ["K̂P"]),
                     ("K̂I", ["K̂I"]), ("K̂D", ["K̂D"])],
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("plot") / "run"
    run_bench(BenchOptions(out_dir=out, stroke_mm=300))
    return out


@pytest.fixture(scope="module")
def columns(run_dir: Path) -> Columns:
    return load_trace(run_dir)


def _check_axes(fig: Figure, expected: list[tuple[str, list[str]]]) -> None:
    axes = fig.axes
    assert len(axes) == len(expected)
    for ax, (title, labels) in zip(axes, expected, strict=True):
        assert ax.get_title() == title
        assert ax.get_xlabel() == "time [s]"
        assert UNIT.search(ax.get_ylabel()), ax.get_ylabel()
        assert [line.get_label() for line in ax.lines if not
                str(line.get_label()).startswith("_")] == labels
        legend = ax.get_legend()
        assert legend is not None
        texts = [t.get_text() for t in legend.get_texts()]
        assert set(texts) == {*labels, "cut step", "return step"}  # and the shaded steps
        for line in ax.lines:
            if not str(line.get_label()).startswith("design"):  # a horizontal line has 2 points
                assert len(line.get_xdata()) > 1000  # type: ignore[arg-type]


def test_every_figure_has_its_axes_titles_units_and_legends(columns: Columns) -> None:
    figures = build_figures(columns)
    assert list(figures) == list(EXPECTED)  # no lift figure: this bench has no lift axis
    for stem, expected in EXPECTED.items():
        fig = figures[stem]
        assert fig.get_suptitle()
        _check_axes(fig, expected)
    force_kn = figures["force"].axes[0].lines[0].get_ydata()
    assert np.max(force_kn) == pytest.approx(np.max(columns["cutting_force_n"]) / 1e3)
    assert "Fig. 11" in figures["position_velocity"].get_suptitle()
    assert "Fig. 15" in figures["force"].get_suptitle()


def test_the_values_plotted_are_the_trace(columns: Columns) -> None:
    figures = build_figures(columns)
    ram = figures["position_velocity"].axes[0].lines[1]
    assert np.array_equal(ram.get_ydata(), columns["ram_position_mm"])
    power = figures["torque_power"].axes[1].lines[0].get_ydata()
    expected_kw = columns["motor_torque_nm"] * columns["motor_speed_rad_s"] / 1e3
    assert np.allclose(power, expected_kw)
    command = figures["torque_power"].axes[0].lines[1].get_ydata()
    assert np.allclose(command, columns["torque_command_permille"] * 0.075)


def test_plot_run_writes_one_png_per_figure(run_dir: Path, tmp_path: Path) -> None:
    paths = plot_run(run_dir, tmp_path / "figures")
    assert [p.name for p in paths] == [f"{stem}.png" for stem in EXPECTED]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 20_000


def test_absent_columns_leave_lines_out_not_the_figure(columns: Columns) -> None:
    partial = {k: v for k, v in columns.items() if k not in ("ram_position_mm", "kd", "phase")}
    figures = build_figures(partial)
    assert [line.get_label() for line in figures["position_velocity"].axes[0].lines] == [
        "reference (REF)", "motor encoder"]
    kd_axis = figures["asmpid_gains"].axes[3]
    assert len(kd_axis.lines) == 0
    assert [t.get_text() for t in kd_axis.texts] == ["not in this trace"]
    assert "tracking_error" in figures  # the encoder error is still there
    only_time = {"t_s": columns["t_s"]}
    assert build_figures(only_time) == {}
    assert build_figures({}) == {}


def test_each_other_axis_gets_its_own_figure(columns: Columns) -> None:
    with_lift = dict(columns)
    with_lift["lift_position_mm"] = np.linspace(0.0, 700.0, len(columns["t_s"]))
    with_lift["lift_ref_position_mm"] = with_lift["lift_position_mm"] + 0.01
    with_lift["lift_motor_torque_nm"] = np.ones(len(columns["t_s"]))
    figures = build_figures(with_lift)
    lift = figures["lift"]
    assert [ax.get_ylabel() for ax in lift.axes] == ["position [mm]", "torque [N·m]"]
    assert [ax.get_title() for ax in lift.axes] == ["lift position", "lift torque"]
    assert [line.get_label() for line in lift.axes[0].lines] == ["ref_position_mm",
                                                                 "position_mm"]


def test_the_command_names_a_folder_without_a_trace(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(tmp_path)]) == 2
    assert "no trace.npz" in capsys.readouterr().err


def test_the_command_prints_the_files(run_dir: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(run_dir), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "force.png" in out and "asmpid_gains.png" in out
