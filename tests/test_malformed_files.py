"""Malformed files are named, and no verdict is given without evidence.

``plot``/``report`` on a ``summary.json`` that is not an object or a truncated or foreign
``trace.npz``; ``decode``, ``replay`` and ``dashboard --replay`` on a corrupt or truncated
candump or BLF log, or a folder given as a log: each a non-zero exit naming the file and what
is wrong with it. ``report`` on a run whose judged figures are NaN or missing says "no
evidence" and exits 1, never "overall: pass".
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import can
import numpy as np
import pytest

from rig.lockstep import BenchOptions, run_bench
from rig.log_io import LogError, load_log
from tools.cli import main
from tools.dashboard import command as dashboard

NO_BUS = ["-i", "socketcan", "-c", "nosuch0"]


def _exit_code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("malformed") / "run"
    run_bench(BenchOptions(stroke_mm=80.0, duration_s=1.0, out_dir=out,
                           log_formats=(".log", ".blf")))
    return out


@pytest.fixture
def run_copy(run_dir: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    return copy


# ------------------------------------------------------------------------ summary.json
@pytest.mark.parametrize("text,why", [("[1, 2]\n", "a JSON list, not an object"),
                                      ('"done"\n', "a JSON str, not an object"),
                                      ("", "empty"), ('{"seed": ', "not JSON")])
@pytest.mark.parametrize("command", ["report", "plot"])
def test_a_summary_that_is_not_an_object_is_named(
        command: str, text: str, why: str, run_copy: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    (run_copy / "summary.json").write_text(text)
    assert _exit_code([command, str(run_copy)]) == 2
    err = capsys.readouterr().err
    assert f"broach {command}: error: {run_copy / 'summary.json'}: malformed: {why}" in err
    assert "Traceback" not in err


# --------------------------------------------------------------------------- trace.npz
def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _foreign(path: Path) -> None:
    np.savez(path, temperature_c=np.zeros(10))


def _text(path: Path) -> None:
    path.write_text("t_s,phase\n0,0\n")


@pytest.mark.parametrize("spoil,why", [(_truncate, "malformed (truncated or corrupt?)"),
                                       (_foreign, "not a bench trace: no column t_s"),
                                       (_text, "not a numpy archive")])
@pytest.mark.parametrize("command", ["report", "plot"])
def test_a_truncated_or_foreign_trace_is_named(
        command: str, spoil: object, why: str, run_copy: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    trace = run_copy / "trace.npz"
    spoil(trace)  # type: ignore[operator]
    assert _exit_code([command, str(run_copy)]) == 2
    err = capsys.readouterr().err
    assert f"broach {command}: error: {trace}: {why}" in err
    assert not list(run_copy.glob("*.png"))


# --------------------------------------------------------------------- no evidence
def test_an_all_nan_trace_is_no_evidence_not_a_pass(
        run_copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    trace = run_copy / "trace.npz"
    with np.load(trace) as archive:
        arrays = {name: archive[name] for name in archive.files}
    for name, values in arrays.items():
        if values.dtype.kind == "f" and values.ndim == 1:
            arrays[name] = np.full_like(values, np.nan)
    np.savez_compressed(trace, **arrays)
    summary = json.loads((run_copy / "summary.json").read_text())
    (run_copy / "summary.json").write_text(json.dumps(summary | {"cycles_completed": 1}))
    assert main(["report", str(run_copy)]) == 1
    out = capsys.readouterr().out
    assert "overall: pass" not in out
    assert "overall: no evidence: the run gives none for ram stress, section model (nan)" in out
    assert "RMS torque, main (nan)" in out
    data = json.loads((run_copy / "prototype-report.json").read_text())
    assert data["passed"] is False and data["verdict"] == "no evidence"
    assert "RMS torque, main (nan)" in data["no_evidence"]
    assert "Overall: no evidence" in (run_copy / "prototype-report.md").read_text()


def test_a_missing_cycle_time_is_no_evidence(run_copy: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    summary = json.loads((run_copy / "summary.json").read_text())
    del summary["cycle_time_s"]
    summary["cycles_completed"] = 1
    (run_copy / "summary.json").write_text(json.dumps(summary))
    assert main(["report", str(run_copy)]) == 1
    out = capsys.readouterr().out
    assert "overall: no evidence: the run gives none for energy per cycle" in out


def test_a_run_with_its_evidence_still_passes(run_copy: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """The same run, untouched: its per-cycle items are not applicable, and it says why."""
    assert main(["report", str(run_copy)]) == 0
    out = capsys.readouterr().out
    assert "overall: pass" in out and "no evidence" not in out
    assert "the machine cycle was not complete" in out


# ----------------------------------------------------------------------- CAN logs
def _cut_candump(run_dir: Path, tmp_path: Path) -> tuple[Path, int]:
    """A candump log cut in the middle of its 101st line."""
    lines = (run_dir / "can.log").read_text().splitlines(keepends=True)
    path = tmp_path / "cut.log"
    path.write_text("".join(lines[:100]) + lines[100][:12])
    return path, 100


def _corrupt_candump(run_dir: Path, tmp_path: Path) -> tuple[Path, int]:
    lines = (run_dir / "can.log").read_text().splitlines(keepends=True)
    path = tmp_path / "corrupt.log"
    path.write_text("".join(lines[:50]) + "this is no frame at all\n" + "".join(lines[50:60]))
    return path, 50


def _cut_blf(run_dir: Path, tmp_path: Path) -> tuple[Path, int]:
    data = (run_dir / "can.blf").read_bytes()
    path = tmp_path / "cut.blf"
    path.write_bytes(data[: len(data) // 2])
    with can.BLFReader(path) as reader:  # python-can itself reads it silently to the cut
        frames = sum(1 for _ in reader)
    return path, frames


def _folder(run_dir: Path, tmp_path: Path) -> tuple[Path, int]:
    folder = tmp_path / "logs.log"
    folder.mkdir()
    return folder, -1


BAD_LOGS = [_cut_candump, _corrupt_candump, _cut_blf, _folder]


def _expected(path: Path, frames: int) -> str:
    if frames < 0:
        return f"{path}: is a directory, not a log file"
    return f"{path}: malformed after {frames} frames"


def test_a_cut_blf_is_not_read_silently(run_dir: Path, tmp_path: Path) -> None:
    path, frames = _cut_blf(run_dir, tmp_path)
    assert 0 < frames < len(load_log(run_dir / "can.blf"))
    with pytest.raises(LogError, match=f"malformed after {frames} frames: truncated"):
        load_log(path)


@pytest.mark.parametrize("make", BAD_LOGS, ids=lambda make: make.__name__.strip("_"))
def test_decode_names_a_bad_log(make: object, run_dir: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    path, frames = make(run_dir, tmp_path)  # type: ignore[operator]
    out = tmp_path / "decoded.csv"
    assert main(["decode", str(path), "-o", str(out)]) == 2
    assert f"broach decode: error: {_expected(path, frames)}" in capsys.readouterr().err


@pytest.mark.parametrize("make", BAD_LOGS, ids=lambda make: make.__name__.strip("_"))
def test_replay_names_a_bad_log_before_the_bus(make: object, run_dir: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    path, frames = make(run_dir, tmp_path)  # type: ignore[operator]
    assert main(["replay", str(path), *NO_BUS, "--fast"]) == 2
    err = capsys.readouterr().err
    assert f"broach replay: error: {_expected(path, frames)}" in err
    assert "nosuch0" not in err


@pytest.mark.parametrize("make", BAD_LOGS, ids=lambda make: make.__name__.strip("_"))
def test_dashboard_replay_names_a_bad_log(make: object, run_dir: Path, tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    path, frames = make(run_dir, tmp_path)  # type: ignore[operator]
    shown: list[int] = []

    def feed_now(self: dashboard.LogFeeder) -> None:
        self.run()  # the whole log, before the screen would be drawn

    def show(listener: dashboard.ModelListener, *args: object, **kwargs: object) -> float:
        shown.append(listener.model.frames_total)
        return 0.0

    monkeypatch.setattr(dashboard.LogFeeder, "start", feed_now)
    monkeypatch.setattr(dashboard.LogFeeder, "join", lambda self, timeout=None: None)
    monkeypatch.setattr(dashboard, "show", show)
    assert main(["dashboard", "--replay", str(path), "--fast"]) == 2
    assert f"broach dashboard: error: {_expected(path, frames)}" in capsys.readouterr().err
    if frames >= 0:
        assert shown == [frames]  # what was read before the bad frame was shown


def test_a_whole_log_still_replays_in_the_dashboard(run_dir: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dashboard.LogFeeder, "start", lambda self: self.run())
    monkeypatch.setattr(dashboard.LogFeeder, "join", lambda self, timeout=None: None)
    monkeypatch.setattr(dashboard, "show", lambda *args, **kwargs: 0.0)
    for name in ("can.log", "can.blf"):
        assert main(["dashboard", "--replay", str(run_dir / name), "--fast"]) == 0
