"""Output never destroys a run: ``--out`` refusals, a full disk mid-run, whole JSON summaries.

A run folder that holds a run is not overwritten without ``--force``; ``--out ''``, a file, a
folder that cannot be written are refused before the run starts, naming the path; a write
that fails mid-run (ENOSPC) stops the run with the logs readable up to that frame and a
``summary.json`` that says why; JSON summaries are written whole or not at all.
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Any

import can
import pytest

from rig.log_io import (
    OutputError,
    check_output_file,
    dated_writer,
    load_log,
    prepare_run_dir,
    write_json_atomic,
)
from rig.trace import load_columns
from tools.cli import main

STROKE = ["--stroke-only", "--stroke-mm", "80", "--duration", "0.5"]
NO_BUS = ["-i", "socketcan", "-c", "nosuch0"]
FULL_AFTER_FRAMES = 500


def _exit_code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


# ------------------------------------------------------------------------ --out refusals
def test_an_existing_run_folder_is_refused_and_left_as_it_was(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "can.log").write_text("(1.000000) can0 181#00\n")
    (run / "summary.json").write_text('{"seed": 7}\n')
    assert _exit_code(["bench", *STROKE, "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("broach bench: error: --out: ")
    assert str(run) in err and "already holds a run" in err and "--force" in err
    assert (run / "can.log").read_text() == "(1.000000) can0 181#00\n"
    assert json.loads((run / "summary.json").read_text()) == {"seed": 7}
    assert sorted(p.name for p in run.iterdir()) == ["can.log", "summary.json"]


def test_force_overwrites_an_existing_run(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text('{"seed": 7}\n')
    (run / "can.blf").write_bytes(b"LOGG")  # the old run's, in a format the new one skips
    (run / "prototype-report.json").write_text("{}\n")
    (run / "notes.txt").write_text("mine\n")
    assert main(["bench", *STROKE, "--seed", "3", "--out", str(run), "--force"]) == 0
    assert json.loads((run / "summary.json").read_text())["seed"] == 3
    assert sorted(p.name for p in run.iterdir()) == ["can.log", "notes.txt", "summary.json",
                                                     "trace.npz"]


def test_an_empty_out_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(["bench", *STROKE, "--out", ""]) == 2
    assert "out must name a run folder, got ''" in capsys.readouterr().err


def test_a_file_as_out_is_refused_and_kept(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "notes.txt"
    target.write_text("keep me\n")
    assert _exit_code(["bench", *STROKE, "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert f"{target}: exists and is not a folder" in err
    assert target.read_text() == "keep me\n"


def test_a_read_only_folder_is_refused_before_the_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """EROFS as a read-only mount gives it (root writes into a 0500 folder: simulated)."""

    def read_only(*args: Any, dir: str | None = None, **kwargs: Any) -> tuple[int, str]:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), dir)

    monkeypatch.setattr("rig.log_io.tempfile.mkstemp", read_only)
    run = tmp_path / "ro"
    assert _exit_code(["bench", *STROKE, "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"cannot write into {run}: Read-only file system" in err
    assert not (run / "can.log").exists()  # refused before any log was opened


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a 0500 folder")
def test_a_folder_without_write_permission_is_refused(tmp_path: Path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    try:
        with pytest.raises(OutputError, match="Permission denied"):
            prepare_run_dir(locked / "run")
    finally:
        locked.chmod(0o700)


def test_a_realtime_bench_refuses_an_existing_run_before_any_process(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "rt"
    run.mkdir()
    (run / "summary.json").write_text("{}\n")
    assert _exit_code(["bench", "--realtime", "--interface", "socketcan", "--channel", "nosuch0",
                       "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert "--out: " in err and "already holds a run" in err
    assert sorted(p.name for p in run.iterdir()) == ["summary.json"]


def test_the_default_run_folder_never_reuses_one(tmp_path: Path) -> None:
    from tools.bench_cmd import new_run_dir

    (tmp_path / "bench-x").mkdir()
    (tmp_path / "bench-x-2").mkdir()
    assert new_run_dir("bench-x", tmp_path) == tmp_path / "bench-x-3"


# ----------------------------------------------------------------- a full disk mid-run
class _FullDisk(can.Listener):
    """A log writer on a disk that fills after FULL_AFTER_FRAMES frames."""

    def __init__(self, writer: can.Listener) -> None:
        self.writer, self.frames = writer, 0

    def on_message_received(self, msg: can.Message) -> None:
        if self.frames >= FULL_AFTER_FRAMES:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.writer.on_message_received(msg)
        self.frames += 1

    def stop(self) -> None:
        self.writer.stop()


def test_a_full_disk_stops_the_run_with_logs_and_summary_saying_why(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr("rig.lockstep.dated_writer",
                        lambda path, start: _FullDisk(dated_writer(path, start)))
    run = tmp_path / "full"
    code = _exit_code(["bench", *STROKE, "--out", str(run)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"broach bench: error: cannot write {run / 'can.log'}: "
                          "No space left on device; the run stopped at ")
    assert "the summary says why" in err
    frames = load_log(run / "can.log")  # flushed, whole lines, readable to the failure
    assert len(frames) == FULL_AFTER_FRAMES
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stopped_by"] == "output error"
    assert summary["output_error"] == (f"cannot write {run / 'can.log'}: "
                                       "No space left on device")
    assert summary["faults"][0].startswith("output error: cannot write")
    assert 0 < summary["simulated_s"] < 0.5
    t_s = load_columns(run / "trace.npz")["t_s"]  # the trace of what ran, readable
    assert t_s.size == 0 or t_s[-1] <= summary["simulated_s"]


def test_a_summary_that_cannot_be_written_is_named_too(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr("rig.lockstep.dated_writer",
                        lambda path, start: _FullDisk(dated_writer(path, start)))

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("rig.log_io.os.fsync", full)
    run = tmp_path / "full"
    assert _exit_code(["bench", *STROKE, "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"cannot write {run / 'summary.json'}: No space left on device" in err
    assert not (run / "summary.json").exists()  # none rather than one cut short
    assert [p.name for p in run.iterdir() if p.name.endswith(".tmp")] == []


# -------------------------------------------------------------- whole JSON summaries
def test_a_json_summary_is_whole_or_the_previous_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "emulator.json"
    write_json_atomic(path, {"services": 1})
    assert json.loads(path.read_text()) == {"services": 1}

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("rig.log_io.os.fsync", full)
    with pytest.raises(OutputError, match=f"cannot write {path}: No space left on device"):
        write_json_atomic(path, {"services": 2})
    assert json.loads(path.read_text()) == {"services": 1}  # never 0 bytes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["emulator.json"]


def test_a_json_summary_is_an_ordinary_file(tmp_path: Path) -> None:
    path = tmp_path / "summary.json"
    write_json_atomic(path, [1])
    mask = os.umask(0o022)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask


@pytest.mark.parametrize("command", ["control", "emulate"])
@pytest.mark.parametrize("case", ["no folder", "a folder", "empty"])
def test_summary_path_is_checked_before_the_session(
        command: str, case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = {"no folder": str(tmp_path / "missing" / "s.json"), "a folder": str(tmp_path),
            "empty": ""}[case]
    assert _exit_code([command, *NO_BUS, "--no-rt", "--summary", path]) == 2
    err = capsys.readouterr().err
    assert f"\nbroach {command}: error: --summary: " in err
    assert "nosuch0" not in err  # refused before the bus was opened
    if case != "empty":
        assert path in err


def test_check_output_file_accepts_a_new_file_in_a_folder(tmp_path: Path) -> None:
    assert check_output_file(tmp_path / "s.json") == tmp_path / "s.json"
    assert not (tmp_path / "s.json").exists()
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ real-time sessions
def _session(out_dir: Path, recorder_error: BaseException | None) -> Any:
    """A real-time session torn down before any child ran, its recorder stopped by
    ``recorder_error``."""
    from types import SimpleNamespace

    from rig.session import RealtimeSession, SessionOptions

    session = RealtimeSession(SessionOptions(out_dir=out_dir, interface="virtual",
                                             channel="output-safety"))
    session.recorder = SimpleNamespace(  # type: ignore[assignment]
        stop=lambda: None, frames=120, max_lag_s=0.0, max_lag_at_s=None, error=recorder_error)
    return session


def test_a_realtime_log_stopped_by_a_full_disk_is_a_fault_in_the_summary(
        tmp_path: Path) -> None:
    session = _session(tmp_path, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
    summary = session.stop()
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["stopped_by"] == "output error"
    assert written["output_error"] == (f"the recording of {tmp_path / 'can.log'} stopped: "
                                       "No space left on device; the log is complete up to there")
    assert written["faults"][0].startswith("output error: ")
    assert written["faults"] == summary["faults"]


def test_a_realtime_summary_that_cannot_be_written_is_named(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rig.session import SessionError

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("rig.log_io.os.fsync", full)
    session = _session(tmp_path, None)
    with pytest.raises(SessionError, match=f"cannot write {tmp_path / 'summary.json'}: No space"):
        session.stop()
    assert not (tmp_path / "summary.json").exists()
    assert not list(tmp_path.glob("*.tmp"))


def test_a_realtime_session_clears_the_earlier_run_it_may_overwrite(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``--force`` an earlier run's files (another log format, its report, the
    children's output) are gone before the new session writes: none passes for the new one."""
    from rig.session import RealtimeSession, SessionError, SessionOptions

    earlier = ["can.blf", "summary.json", "prototype-report.md", "firmware.out",
               "emulator.json"]
    for name in [*earlier, "notes.txt"]:
        (tmp_path / name).write_text("earlier run\n")

    def no_bus(**kwargs: Any) -> can.BusABC:
        raise can.CanInitializationError("no bus in this test")

    monkeypatch.setattr("rig.session.can.Bus", no_bus)
    session = RealtimeSession(SessionOptions(out_dir=tmp_path, interface="virtual",
                                             channel="output-safety", lock_timeout_s=None))
    with pytest.raises(SessionError, match="cannot open virtual:output-safety"):
        session.start()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["firmware.toml", "machine.toml",
                                                          "notes.txt"]


@pytest.mark.parametrize("failure", ["summary", "log"])
def test_bench_realtime_output_errors_exit_2_naming_the_path(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        failure: str) -> None:
    """An output error ends ``broach bench --realtime`` with exit 2, as in lockstep."""
    import rig.session as rig_session
    import tools.session.realtime_cmd as realtime_cmd

    def session(options: Any) -> dict[str, Any]:
        if failure == "summary":
            raise rig_session.SessionOutputError(
                f"cannot write {options.out_dir / 'summary.json'}: No space left on device; "
                "the session's figures are lost")
        return {"faults": ["output error: ..."], "stopped_by": "output error",
                "output_error": f"the recording of {options.out_dir / 'can.log'} stopped"}

    monkeypatch.setattr(realtime_cmd, "run_session", session)
    monkeypatch.setattr(realtime_cmd, "print_summary", lambda *args: None)
    run = tmp_path / "run"
    code = main(["bench", "--realtime", "--interface", "virtual", "--channel", "rt-output",
                 "--out", str(run)])
    err = capsys.readouterr().err
    assert code == 2
    named = run / ("summary.json" if failure == "summary" else "can.log")
    assert "broach bench: error: " in err and str(named) in err


def test_a_full_disk_stops_the_recording_but_not_the_listeners(tmp_path: Path) -> None:
    """The session's recorder: its log stops at the first failed write (named in ``error``);
    its listeners (a HIL rig's bus model) still get every frame, in order."""
    from rig.realtime_log import BusRecorder

    channel = f"recorder-{os.getpid()}"
    sender = can.Bus(interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    log = _FullDisk(can.Logger(tmp_path / "can.log"))
    listener = can.BufferedReader()
    recorder = BusRecorder(bus, [log], [listener]).start()
    frames = 3 * FULL_AFTER_FRAMES
    try:
        for k in range(frames):
            sender.send(can.Message(arbitration_id=0x181, is_extended_id=False,
                                    data=k.to_bytes(4, "little")))
    finally:
        recorder.stop()
        sender.shutdown()
        bus.shutdown()
    received = []
    while (msg := listener.get_message(0.0)) is not None:
        received.append(int.from_bytes(msg.data, "little"))
    assert received == list(range(frames))
    assert isinstance(recorder.error, OSError) and recorder.error.errno == errno.ENOSPC
    assert len((tmp_path / "can.log").read_text().splitlines()) == FULL_AFTER_FRAMES
