"""One convention in every ``broach`` command: exit codes, error messages, ``--duration``,
tables in logs, ``emulate --fault-plan``.

0 done (or stopped by ``--duration``), 1 a fault of the run, 2 a usage error or a bus that
cannot be opened (``broach <command>: error: ...`` on standard error), 130 interrupted.
"""

from __future__ import annotations

import json
import signal
import uuid
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import can
import pytest

import dbc
from drive_emulator.attach import EmulatorConfig, attach, default_drives
from drive_emulator.fault_plan import FaultPlan
from tools.cli import LOG_WIDTH_COLUMNS, main, output_console
from tools.study_cmd import print_study
from tools.tuning.study import TABLE_HEADER, StudyResult, StudySettings
from tools.tuning.tuner import TuneResult
from tools.tuning.verdict import Row

NO_BUS = ["-i", "socketcan", "-c", "nosuch0"]
"""A bus no machine has: SocketCAN itself missing, or no such interface."""
STROKE = ["--stroke-only", "--stroke-mm", "80"]
MACHINE_FILE = Path(dbc.__file__).parent / "machine.toml"


def _exit_code(argv: Sequence[str]) -> int:
    """The exit code of ``broach argv``, whether argparse or the command refused."""
    try:
        return main(list(argv))
    except SystemExit as exc:
        return int(exc.code or 0)


@pytest.fixture
def plan_file(tmp_path: Path) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text('seed = 3\n\n[[faults]]\nkind = "tool_jam"\nnode_id = 2\n'
                    'at_position_mm = 10.0\nextra_force_n = 1000.0\n')
    return path


# ------------------------------------------------------------------------- exit code 2
@pytest.mark.parametrize(("argv", "message"), [
    (["bench", "--cycles", "-1"], "--cycles must be >= 1, got -1"),
    (["bench", "--realtime", "--cycles", "-2"], "--cycles must be >= 0, got -2"),
    (["bench", "--realtime", "--machine", "/nonexistent.toml"],
     "cannot read the machine description"),
    (["bench", "--firmware-cpu", "0"],
     "--firmware-cpu sets up the processes of a real-time session; a lockstep run has none"),
    (["bench", "--poll-idle-cpus"], "--poll-idle-cpus sets up the processes of a real-time"),
    (["bench", "--dashboard"], "--dashboard sets up the processes of a real-time session"),
    (["bench", "--realtime", "--firmware-cpu", "one"], "firmware-cpu must be a whole number"),
    (["compare", "--controllers", "pid,bogus"], "unknown controller(s) bogus"),
    (["emulate", "-i", "virtual", "-c", "x", "--service-period-us", "5"],
     "--service-period-us must be 10..1000, got 5"),
    (["emulate", "-i", "virtual", "-c", "x", "--fault-plan", "/nonexistent/plan.toml"],
     "cannot read fault plan /nonexistent/plan.toml"),
    (["control", "-i", "virtual", "-c", "x", "--cycles", "-1"], "--cycles must be >= 0, got -1"),
    (["control", "-i", "virtual", "-c", "x", "--config", "/nonexistent/fw.toml"],
     "/nonexistent/fw.toml"),
    (["tune", "--resume"], "--resume needs --out"),
    (["study", "--resume"], "--resume needs --out"),
])
def test_a_usage_error_exits_2_with_the_usage_line_and_the_command_s_prefix(
        argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert f"usage: broach {argv[0]}" in err
    assert f"broach {argv[0]}: error: " in err and message in err
    assert "broach: error" not in err


@pytest.mark.parametrize(("argv", "message"), [
    (["report", "/nonexistent/run"], "no summary.json"),
    (["decode", "/nonexistent/can.log"], "no such log file"),
    (["replay", "/nonexistent/can.log", "-i", "virtual", "-c", "x"], "/nonexistent/can.log"),
    (["plot", "/nonexistent/run"], "/nonexistent/run"),
    (["dashboard", "--replay", "/nonexistent/can.log"], "no such log file"),
    (["busload", "--dbc", "/nonexistent/x.dbc"], "/nonexistent/x.dbc"),
])
def test_a_bad_file_exits_2_with_the_command_s_prefix(
        argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert f"broach {argv[0]}: error: " in err and message in err


@pytest.mark.parametrize("command", ["emulate", "control", "dashboard", "replay"])
def test_a_bus_that_cannot_be_opened_exits_2_naming_it(
        command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))  # emulate's parameter folder
    log = tmp_path / "one.log"
    log.write_text("(1.000000) can0 080# R\n")
    argv = [command, *([str(log)] if command == "replay" else []), *NO_BUS]
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert f"broach {command}: error: cannot open the CAN bus socketcan:nosuch0" in err


def test_a_real_time_bench_on_a_bus_that_cannot_be_opened_exits_2_before_starting(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert _exit_code(["bench", "--realtime", "--out", str(out), "--interface", "socketcan",
                       "--channel", "nosuch0"]) == 2
    err = capsys.readouterr().err
    assert "broach bench: error: cannot open the CAN bus socketcan:nosuch0" in err
    assert not out.exists()  # no session was started


# ----------------------------------------------------------------- exit codes 1 and 130
def test_a_run_with_a_fault_exits_1_and_names_it(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    source = MACHINE_FILE.read_text(encoding="utf-8")
    tight = source.replace("following_error_limit_m = 0.001",
                           "following_error_limit_m = 0.000001", 1)
    assert tight != source
    machine = tmp_path / "tight.toml"
    machine.write_text(tight)
    out = tmp_path / "run"
    assert main(["bench", "--machine", str(machine), *STROKE, "--out", str(out)]) == 1
    assert "following error" in capsys.readouterr().out
    assert json.loads((out / "summary.json").read_text())["faults"]


def test_an_interrupted_command_exits_130_without_a_traceback(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def interrupted(*args: object) -> dict[str, dict[str, Any]]:
        raise KeyboardInterrupt

    monkeypatch.setattr("tools.compare_cmd.compare", interrupted)
    assert main(["compare", *STROKE]) == 130
    err = capsys.readouterr().err
    assert "broach compare: interrupted" in err and "Traceback" not in err


def test_sigterm_stops_a_command_as_ctrl_c_does(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def terminated(*args: object) -> dict[str, dict[str, Any]]:
        signal.raise_signal(signal.SIGTERM)
        raise AssertionError("SIGTERM did not stop the command")

    monkeypatch.setattr("tools.compare_cmd.compare", terminated)
    previous = signal.getsignal(signal.SIGTERM)
    assert main(["compare", *STROKE]) == 130
    assert "broach compare: interrupted" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) == previous  # put back once the command ended


# ---------------------------------------------------------------------------- --duration
@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    out = tmp_path_factory.mktemp("duration") / "run"
    capture = tmp_path_factory.mktemp("duration") / "stdout.txt"
    with capture.open("w") as stream, pytest.MonkeyPatch.context() as patch:
        patch.setattr("sys.stdout", stream)
        code = main(["bench", *STROKE, "--duration", "1", "--out", str(out)])
    return out, code, capture.read_text()


def test_a_run_stopped_by_duration_is_not_a_fault(stopped_run: tuple[Path, int, str]) -> None:
    out, code, stdout = stopped_run
    assert code == 0
    assert "stopped at 1 s (--duration)" in stdout
    assert "not complete" in stdout and "nan" not in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["faults"] == [] and summary["stopped_at_s"] == pytest.approx(1.0)
    assert summary["cycles_completed"] == 0


def test_report_says_the_cycle_was_not_complete(stopped_run: tuple[Path, int, str],
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = stopped_run[0]
    assert main(["report", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "the machine cycle was not complete: the run stopped at 1 s" in stdout
    assert "nan" not in stdout
    report = json.loads((out / "prototype-report.json").read_text())
    energy = next(item for item in report["items"] if item["name"] == "energy per cycle")
    assert energy["value"] is None and energy["passed"] is None
    assert report["incomplete"].startswith("the machine cycle was not complete")
    assert "not complete" in (out / "prototype-report.md").read_text()


def test_a_failed_check_of_the_report_exits_1(stopped_run: tuple[Path, int, str]) -> None:
    assert main(["report", str(stopped_run[0]), "--yield-mpa", "0.001"]) == 1


# ------------------------------------------------------------------- tables in a log file
def _table_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith(("│", "┃"))]


def test_the_bench_table_is_whole_when_output_is_not_a_terminal(
        stopped_run: tuple[Path, int, str]) -> None:
    stdout = stopped_run[2]
    lines = _table_lines(stdout)
    assert any("ram deviation in the cut, peak (screw compression)" in line for line in lines)
    assert any("× real time (" in line and "µs per cycle)" in line for line in lines)
    assert "…" not in stdout


def test_the_compare_table_is_whole_when_output_is_not_a_terminal(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Path) -> None:
    from tools.compare_cmd import ROWS

    figures: dict[str, Any] = {key: 1234.56789 for _, key, _, _ in ROWS}
    results = {name: {**figures, "faults": [f"{name}: a long fault text that names the axis, "
                                            "the limit and how long it was above it"]}
               for name in ("asmpid", "pid", "cascade")}
    monkeypatch.setattr("tools.compare_cmd.compare", lambda options, controllers: results)
    assert main(["compare", *STROKE, "--out", str(tmp_path)]) == 1  # the results have faults
    lines = _table_lines(capsys.readouterr().out)
    assert max(len(line) for line in lines) > 80
    for label, _, unit, _ in ROWS:
        assert any(f"{label}, {unit}" in line for line in lines)
    assert any(line.count("how long it was above it") == 3 for line in lines)


def test_the_study_table_is_whole_when_output_is_not_a_terminal(
        capsys: pytest.CaptureFixture[str]) -> None:
    from tools.tuning.study import ROW_FIGURES

    values = {key: 0.0123456 for _, key, _, _ in ROW_FIGURES}
    rows = [Row(name, variant, values, 0, 0, 0, 10)
            for name in ("asmpid", "pid", "cascade") for variant in ("default", "tuned")]
    tuning = {name: [cast(TuneResult, SimpleNamespace(best_cost=0.5, start_cost=1.0))]
              for name in ("asmpid", "pid", "cascade")}
    result = StudyResult(StudySettings(), tuning, (), {}, rows, "statement")
    print_study(output_console(), result)
    lines = _table_lines(capsys.readouterr().out)
    assert max(len(line) for line in lines) > 80
    header = next(line for line in lines if "controller" in line)
    assert all(name in header for name in TABLE_HEADER)
    assert output_console().width == LOG_WIDTH_COLUMNS


# ---------------------------------------------------------------------- --fault-plan
def test_emulate_takes_a_fault_plan_and_refuses_one_its_drives_cannot_take(
        plan_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["emulate", "-i", "virtual", "-c", uuid.uuid4().hex, "--no-rt",
            "--parameter-dir", str(tmp_path / "parameters"), "--fault-plan", str(plan_file)]
    assert _exit_code(argv) == 2  # node 2, the lift, has no cutting load to jam
    err = capsys.readouterr().err
    assert f"broach emulate: error: --fault-plan {plan_file}: tool_jam needs a drive with a " \
           "cutting load; node 2 has none" in err


def test_the_emulator_injects_the_plan_s_faults_into_their_drives() -> None:
    plan = FaultPlan.from_dict({"seed": 3, "faults": [
        {"kind": "tool_jam", "node_id": 1, "at_position_mm": 10.0, "extra_force_n": 1000.0},
        {"kind": "drop", "cob_ids": [0x080], "start_s": 60.0, "duration_s": 0.5}]})
    bus = can.Bus(interface="virtual", channel=uuid.uuid4().hex)
    try:
        config = EmulatorConfig(drives=default_drives(), fault_plan=plan)
        with attach(bus, config) as emulator:
            installed = {injector.drive.node_id: injector.drive.bus is injector.bus
                         for injector in emulator.injectors}
            summary = emulator.summary()
    finally:
        bus.shutdown()
    assert installed == {1: True, 2: True}  # each drive's frames pass its injector
    assert set(summary["faults_injected"]) == {"node 1", "node 2"}


# ---------------------------------------------------------------- bench --realtime's bus
@pytest.mark.parametrize("bus", [[], ["--interface", "unixcan", "--channel", "cell-3"]])
def test_the_real_time_bench_prints_the_dashboard_command_for_its_own_bus(
        bus: list[str], monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    sessions: list[tuple[str, str]] = []

    def session(args: Any, console: Any) -> int:
        sessions.append((args.interface, args.channel))
        return 0

    monkeypatch.setattr("tools.bench_cmd.run_from_args", session)
    assert main(["bench", "--realtime", *bus]) == 0
    ((interface, channel),) = sessions
    if bus:
        assert (interface, channel) == ("unixcan", "cell-3")
    assert f"to watch it: broach dashboard -i {interface} -c {channel}" in capsys.readouterr().out


def test_a_real_time_run_stopped_by_duration_ends_with_0(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    ended = {"faults": [], "stopped_by": "duration reached"}
    monkeypatch.setattr("tools.session.realtime_cmd.run_session", lambda options: ended)
    monkeypatch.setattr("tools.session.realtime_cmd.print_summary", lambda *args: None)
    argv = ["bench", "--realtime", "--interface", "unixcan", "--channel", "cell-3",
            "--duration", "2.5"]
    assert main(argv) == 0
    assert "stopped at 2.5 s (--duration)" in capsys.readouterr().out
