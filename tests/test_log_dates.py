"""Lockstep logs with real dates: candump, ASC and BLF carry the run's start (``broach bench``:
the wall clock, or ``--start-time``), recorded in ``summary.json``; the frames and their times
relative to the start depend on the seed only, and a fixed start time gives byte-identical
logs. Without a start time, ``run_bench`` writes undated logs in simulated seconds."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import can
import pytest
from can.io.asc import ASCReader

from rig.lockstep import BenchOptions, run_bench
from rig.log_io import wall_start_time
from tools.bus.options import start_time_arg
from tools.cli import main

FIXED = "2026-03-02T08:15:30.250Z"
FIXED_START = datetime(2026, 3, 2, 8, 15, 30, 250_000, tzinfo=UTC)
STROKE_MM = "20"
SUFFIXES = (".log", ".blf", ".asc")


@dataclass(frozen=True)
class Run:
    out: Path
    summary: dict[str, object]


def _bench(out: Path, start: datetime | None) -> Run:
    result = run_bench(BenchOptions(seed=1, stroke_mm=float(STROKE_MM), out_dir=out,
                                    log_formats=SUFFIXES, start_time=start))
    assert result.summary["faults"] == []
    return Run(out, json.loads((out / "summary.json").read_text()))


@pytest.fixture(scope="module")
def fixed_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Run, Run]:
    """The same seed twice with the same fixed start time."""
    return (_bench(tmp_path_factory.mktemp("fixed_a"), FIXED_START),
            _bench(tmp_path_factory.mktemp("fixed_b"), FIXED_START))


@pytest.fixture(scope="module")
def other_start(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """The same seed started now (another date than the fixed one)."""
    return _bench(tmp_path_factory.mktemp("other"), wall_start_time())


@pytest.fixture(scope="module")
def wall_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[datetime, Run, datetime]:
    """``broach bench`` without ``--start-time``: (time before, run, time after)."""
    before = wall_start_time()
    out = tmp_path_factory.mktemp("wall")
    assert main(["bench", "--seed", "1", "--stroke-only", "--stroke-mm", STROKE_MM,
                 "--log-format", "all", "--out", str(out)]) == 0
    after = datetime.now().astimezone()
    return before, Run(out, json.loads((out / "summary.json").read_text())), after


def _relative(path: Path) -> list[tuple[float, int, bytes]]:
    """(time since the first frame rounded to 1 us, ID, data) of every frame of a log."""
    frames = list(can.LogReader(path))
    first_s = frames[0].timestamp
    return [(round(m.timestamp - first_s, 6), m.arbitration_id, bytes(m.data)) for m in frames]


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_the_same_seed_and_start_time_give_byte_identical_logs(
        fixed_runs: tuple[Run, Run], suffix: str) -> None:
    a, b = fixed_runs
    assert (a.out / f"can{suffix}").read_bytes() == (b.out / f"can{suffix}").read_bytes()


def test_the_fixed_start_is_the_date_of_every_log_and_of_the_summary(
        fixed_runs: tuple[Run, Run]) -> None:
    out = fixed_runs[0].out
    assert datetime.fromisoformat(str(fixed_runs[0].summary["start_time"])) == FIXED_START
    start_s = FIXED_START.timestamp()
    assert next(iter(can.LogReader(out / "can.log"))).timestamp == pytest.approx(start_s, abs=1e-6)
    assert (out / "can.log").read_text().startswith(f"({start_s:f}) ")
    assert next(iter(can.LogReader(out / "can.blf"))).timestamp == pytest.approx(start_s,
                                                                               abs=1e-6)
    asc_head = (out / "can.asc").read_text().splitlines()[:4]
    assert asc_head[0] == "date Mon Mar 02 08:15:30.250 2026"
    assert "Begin Triggerblock Mon Mar 02 08:15:30.250 2026" in asc_head
    with ASCReader(out / "can.asc", relative_timestamp=False) as reader:
        first = next(iter(reader))
    assert datetime.fromtimestamp(first.timestamp).year == 2026


def test_broach_bench_without_a_start_time_dates_its_logs_now(
        wall_run: tuple[datetime, Run, datetime], fixed_runs: tuple[Run, Run]) -> None:
    before, run, after = wall_run
    start = datetime.fromisoformat(str(run.summary["start_time"]))
    assert before <= start <= after
    for suffix in (".log", ".blf"):
        first_s = next(iter(can.LogReader(run.out / f"can{suffix}"))).timestamp
        assert first_s == pytest.approx(start.timestamp(), abs=1e-6), suffix
        assert _relative(run.out / f"can{suffix}") == _relative(
            fixed_runs[0].out / f"can{suffix}"), suffix
    assert (run.out / "can.asc").read_text().startswith(_asc_date(start))
    assert _relative(run.out / "can.asc") == _relative(fixed_runs[0].out / "can.asc")


def _asc_date(start: datetime) -> str:
    return f"date {start:%a %b %d %H:%M:%S}.{start.microsecond // 1000:03d} {start:%Y}\n"


def test_an_asc_log_is_dated_with_the_start(other_start: Run) -> None:
    start = datetime.fromisoformat(str(other_start.summary["start_time"]))
    assert (other_start.out / "can.asc").read_text().startswith(_asc_date(start))


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_frames_and_relative_times_do_not_depend_on_the_start(
        fixed_runs: tuple[Run, Run], other_start: Run, suffix: str) -> None:
    fixed = _relative(fixed_runs[0].out / f"can{suffix}")
    assert len(fixed) > 5000 and fixed[-1][0] > 2.0
    assert _relative(other_start.out / f"can{suffix}") == fixed


def test_run_bench_without_a_start_time_writes_simulated_seconds(
        fixed_runs: tuple[Run, Run], tmp_path: Path) -> None:
    run = _bench(tmp_path, None)
    assert run.summary["start_time"] is None
    frames = list(can.LogReader(tmp_path / "can.log"))
    assert frames[0].timestamp == 0.0
    assert _relative(tmp_path / "can.log") == _relative(fixed_runs[0].out / "can.log")


def test_bench_start_time_option_gives_the_same_log_as_the_api(
        fixed_runs: tuple[Run, Run], tmp_path: Path) -> None:
    assert main(["bench", "--seed", "1", "--stroke-only", "--stroke-mm", STROKE_MM,
                 "--start-time", FIXED, "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert datetime.fromisoformat(summary["start_time"]) == FIXED_START
    assert (tmp_path / "can.log").read_bytes() == (fixed_runs[0].out / "can.log").read_bytes()


def test_start_time_takes_iso_8601_utc_without_an_offset_and_refuses_other_text() -> None:
    assert start_time_arg("2026-03-02T08:15:30.250Z") == FIXED_START
    assert start_time_arg("2026-03-02T08:15:30.250123") == FIXED_START
    assert start_time_arg("2026-03-02T09:15:30.250+01:00") == FIXED_START
    assert start_time_arg("2026-03-02T09:15:30+01:00").utcoffset() == timedelta(hours=1)
    with pytest.raises(argparse.ArgumentTypeError, match="ISO 8601"):
        start_time_arg("yesterday")


def test_a_bad_start_time_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["bench", "--start-time", "yesterday"])
    assert exited.value.code == 2
    assert "--start-time" in capsys.readouterr().err
