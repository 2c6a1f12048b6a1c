"""The lockstep bench's progress line: shown on a terminal for long runs, rare, harmless."""

from __future__ import annotations

import io
from datetime import UTC, datetime
from pathlib import Path

import pytest
from rich.console import Console

import tools.progress
from rig.cycle_ends import CHECK_EVERY_CYCLES
from rig.lockstep import BenchOptions, run_bench
from tools.cli import build_parser
from tools.progress import (
    BenchProgress,
    ProgressState,
    bench_progress,
    progress_text,
)

START = datetime(2026, 1, 1, 8, 0, tzinfo=UTC)
BENCH_ARGS = ["bench", "--stroke-only", "--stroke-mm", "150", "--start-time",
              "2026-01-01T08:00:00Z"]


class FakeClock:
    """A wall clock that moves ``step_s`` each time it is read."""

    def __init__(self, step_s: float) -> None:
        self.now_s = 0.0
        self.step_s = step_s
        self.reads = 0

    def __call__(self) -> float:
        self.now_s += self.step_s
        self.reads += 1
        return self.now_s


def _terminal() -> Console:
    return Console(file=io.StringIO(), force_terminal=True, width=100, color_system=None)


def test_the_line_says_step_simulated_time_and_speed() -> None:
    cutting = ProgressState(phase="run", step="cut", cycle=1, cycles_wanted=2,
                            simulated_s=12.34, wall_s=0.87)
    assert progress_text(cutting) == "cycle 1/2 · cut · 12.3 s simulated · 14.2 × real time"
    booting = ProgressState(phase="configure", step=None, cycle=1, cycles_wanted=0,
                            simulated_s=0.4, wall_s=0.0)
    assert progress_text(booting) == "cycle 1 · configure · 0.4 s simulated · 0.0 × real time"


def test_updates_are_rare_and_the_frames_unchanged(tmp_path: Path) -> None:
    plain = run_bench(BenchOptions(stroke_mm=150, start_time=START, out_dir=tmp_path / "plain"))
    console = _terminal()
    clock = FakeClock(step_s=0.2)  # each check: 200 ms of wall time, a slow machine
    progress = BenchProgress(console, show_after_s=1.0, updates_per_s=4.0, clock_s=clock)
    shown = run_bench(BenchOptions(stroke_mm=150, start_time=START, out_dir=tmp_path / "shown"),
                      progress.on_cycles)
    progress.close()
    assert (tmp_path / "shown" / "can.log").read_bytes() == (
        tmp_path / "plain" / "can.log").read_bytes()
    cycles = shown.firmware.status.cycle
    checks = clock.reads - 1  # one read at the start
    assert checks == cycles // CHECK_EVERY_CYCLES  # a counter decides, not the clock
    fake_wall_s = checks * 0.2
    assert fake_wall_s > 2.0
    assert 0 < progress.updates <= (fake_wall_s - 1.0) * 4.0 + 1  # 4 per second at most
    assert progress.updates < checks - 1.0 / 0.2  # none in the first second, then not each
    out = console.file.getvalue()  # type: ignore[attr-defined]
    assert "× real time" in out and "s simulated" in out
    assert plain.summary["faults"] == shown.summary["faults"] == []


def test_a_short_run_shows_nothing() -> None:
    console = _terminal()
    progress = BenchProgress(console, clock_s=FakeClock(step_s=0.001))
    run_bench(BenchOptions(stroke_mm=150, trace=False), progress.on_cycles)
    progress.close()
    assert progress.updates == 0
    assert console.file.getvalue() == ""  # type: ignore[attr-defined]


def test_not_a_terminal_gets_no_progress() -> None:
    console = Console(file=io.StringIO(), force_terminal=False)
    with bench_progress(console, show_after_s=0.0) as progress:
        assert progress is None


@pytest.mark.parametrize("terminal", [True, False])
def test_bench_prints_the_line_only_on_a_terminal(tmp_path: Path, terminal: bool,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tools.progress, "SHOW_AFTER_S", 0.0)  # as if the run were long
    args = build_parser().parse_args([*BENCH_ARGS, "--out", str(tmp_path / "run")])
    console = Console(file=io.StringIO(), force_terminal=terminal, width=120,
                      color_system=None)
    assert args.handler(args, console) == 0
    out = console.file.getvalue()  # type: ignore[attr-defined]
    assert "run folder:" in out
    assert ("s simulated ·" in out) is terminal
