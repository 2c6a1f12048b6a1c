"""``broach plot``: the figures of a run folder, checked by structure, not pixels."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from matplotlib.figure import Figure

from rig.lockstep import BenchOptions, run_bench
from tools.cli import main
from tools.plot import build_figures, load_trace, plot_run

Columns = dict[str, npt.NDArray[np.float64]]
UNIT = re.compile(r"\[[^\]]+\]$")

EXPECTED = {  # stem: per axis (title, line labels)
    "position_velocity": [("a) ram position", ["reference (REF)", "ram", "motor encoder"]),
                          ("b) tracking error", ["reference − motor encoder",
                                                 "reference − ram"]),
                          ("c) ram velocity", ["reference (REF)", "ram"])],
    "force": [("", ["cutting force", "design force 80 kN"])],
    "torque_power": [("a) motor torque", ["motor torque", "torque command"]),
                     ("b) motor power", ["mechanical power T·ω"])],
    "tracking_error": [("", ["reference − motor encoder (firmware)",
                             "reference − ram (includes screw compression)"])],
    "asmpid_gains": [("a) sliding surface", ["s"]), ("b) proportional gain", ["K̂P"]),
                     ("c) integral gain", ["K̂I"]), ("d) derivative gain", ["K̂D"])],
}
COLUMN_NAME = re.compile(r"^[a-z]+(_[a-z0-9]+)+$")  # position_mm, ref_velocity_mm_s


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


def _with_lift(columns: Columns) -> Columns:
    with_lift = dict(columns)
    with_lift["lift_position_mm"] = np.linspace(0.0, 700.0, len(columns["t_s"]))
    with_lift["lift_ref_position_mm"] = with_lift["lift_position_mm"] + 0.01
    with_lift["lift_motor_torque_nm"] = np.ones(len(columns["t_s"]))
    return with_lift


def test_each_other_axis_gets_its_own_figure(columns: Columns) -> None:
    figures = build_figures(_with_lift(columns))
    lift = figures["lift"]
    assert [ax.get_ylabel() for ax in lift.axes] == ["position [mm]", "error [mm]",
                                                     "torque [N·m]"]
    assert [ax.get_title() for ax in lift.axes] == ["lift position", "lift tracking error",
                                                    "lift torque"]
    assert [line.get_label() for line in lift.axes[0].lines] == ["reference", "measured"]
    error = lift.axes[1].lines[0].get_ydata()
    assert np.allclose(error, 0.01)


def _legend_texts(fig: Figure) -> list[str]:
    return [text.get_text() for ax in fig.axes if (legend := ax.get_legend()) is not None
            for text in legend.get_texts()]


def _titles(fig: Figure) -> list[str]:
    return [fig.get_suptitle(), *(ax.get_title() for ax in fig.axes if ax.get_title())]


def test_legends_are_words_not_column_names(columns: Columns) -> None:
    for stem, fig in build_figures(_with_lift(columns)).items():
        texts = _legend_texts(fig)
        assert texts, stem
        for text in texts:
            assert not COLUMN_NAME.match(text), f"{stem}: legend {text!r} is a column name"
            assert "_" not in text, f"{stem}: legend {text!r}"


def test_no_figure_repeats_a_title(columns: Columns) -> None:
    figures = build_figures(_with_lift(columns))
    for stem, fig in figures.items():
        titles = [title.lower() for title in _titles(fig)]
        assert len(titles) == len(set(titles)), f"{stem}: {titles}"
        if len(fig.axes) == 1:  # one plot: its title once, above the figure
            assert titles == [fig.get_suptitle().lower()], f"{stem}: {titles}"
        for ax in fig.axes:  # a plot's title says more than the line it shows
            legend = ax.get_legend()
            labels = {t.get_text().lower() for t in legend.get_texts()} if legend else set()
            assert ax.get_title().lower() not in labels, f"{stem}: {ax.get_title()!r}"
    suptitles = [fig.get_suptitle() for fig in figures.values()]
    assert len(suptitles) == len(set(suptitles))


def test_the_tracking_error_is_readable_under_the_position(columns: Columns) -> None:
    position, error, _ = build_figures(columns)["position_velocity"].axes
    low, high = position.get_ylim()
    assert high - low > 250.0  # the position axis spans the stroke (300 mm here) ...
    in_cut = columns["phase"] == columns["cut_step"]
    peak_mm = float(np.max(np.abs(columns["error_mm"][in_cut])))
    assert 0.0 < peak_mm < 1.0  # ... where the tracking error is a fraction of a millimetre
    low, high = error.get_ylim()
    assert error.get_ylabel() == "error [mm]"
    assert high - low < 50 * max(float(np.ptp(columns["error_mm"])), peak_mm)  # on its own scale
    assert error.get_shared_x_axes().joined(error, position)  # the same time axis
    shown = error.lines[0].get_ydata()
    assert np.array_equal(shown, columns["error_mm"])


def test_bench_plot_writes_the_figures_into_the_run_folder(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["bench", "--stroke-only", "--stroke-mm", "150", "--out", str(out),
                 "--plot"]) == 0
    written = sorted(path.name for path in out.glob("*.png"))
    assert written == sorted(f"{stem}.png" for stem in EXPECTED)
    assert "figures: position_velocity.png" in capsys.readouterr().out


def test_bench_without_plot_writes_no_figure(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["bench", "--stroke-only", "--stroke-mm", "150", "--out", str(out)]) == 0
    assert not list(out.glob("*.png"))
    assert (out / "trace.npz").is_file()


def test_the_command_names_a_folder_without_a_trace(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(tmp_path)]) == 2
    assert "no trace.npz" in capsys.readouterr().err


def test_the_command_prints_the_files(run_dir: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(run_dir), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "force.png" in out and "asmpid_gains.png" in out
