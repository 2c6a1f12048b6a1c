"""Bench logs read back frame for frame, also when the run was interrupted."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import can
import pytest

from rig.lockstep import BenchOptions, run_bench
from rig.log_io import plain_copy

FORMATS = (".log", ".blf")
TIMESTAMP_TOLERANCE_S = 1e-6  # candump keeps µs


class Tee(can.Listener):
    """Wraps one of the bench's log writers: keeps what it forwards, can fail at frame N (a new
    ``error`` each time, so that no exception and its frames outlive the test)."""

    def __init__(self, writer: can.Listener, fail_at: int | None,
                 error: type[BaseException]) -> None:
        self.writer = writer
        self.fail_at = fail_at
        self.error = error
        self.frames: list[can.Message] = []
        self.stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        if self.fail_at is not None and len(self.frames) == self.fail_at:
            raise self.error("injected")
        self.writer.on_message_received(msg)
        self.frames.append(plain_copy(msg))  # lockstep frames are shared and may be reused

    def stop(self) -> None:
        self.stopped = True
        self.writer.stop()


def install_tees(monkeypatch: pytest.MonkeyPatch, fail_at: int | None = None,
                 error: type[BaseException] = KeyboardInterrupt) -> list[Tee]:
    """Wrap every ``can.Logger`` the bench opens in a :class:`Tee`; the list fills as it does."""
    made: list[Tee] = []
    real_logger = can.Logger

    def logger(path: Any, **kwargs: Any) -> can.Listener:
        tee = Tee(real_logger(path, **kwargs), fail_at, error)
        made.append(tee)
        return tee

    monkeypatch.setattr(can, "Logger", logger)
    return made


def _read_back(path: Path) -> list[can.Message]:
    with can.LogReader(path) as reader:
        return list(reader)


def _assert_same(read: list[can.Message], sent: list[can.Message]) -> None:
    assert len(read) == len(sent)
    for got, want in zip(read, sent, strict=True):
        assert got.arbitration_id == want.arbitration_id
        assert got.is_extended_id == want.is_extended_id
        assert got.is_error_frame == want.is_error_frame
        assert got.dlc == want.dlc
        assert bytes(got.data) == bytes(want.data)
        assert got.timestamp == pytest.approx(want.timestamp, abs=TIMESTAMP_TOLERANCE_S)


def test_a_bench_log_reads_back_frame_for_frame(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    tees = install_tees(monkeypatch)
    out = tmp_path / "run"
    run_bench(BenchOptions(out_dir=out, stroke_mm=300, duration_s=1.0, log_formats=FORMATS))
    assert [tee.stopped for tee in tees] == [True, True]
    sent = tees[0].frames
    assert len(sent) > 3000
    for suffix in FORMATS:
        _assert_same(_read_back(out / f"can{suffix}"), sent)


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError],
                         ids=["ctrl-c", "exception"])
def test_an_interrupted_run_leaves_complete_logs(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 error: type[BaseException]) -> None:
    out = tmp_path / "run"
    fail_at = 2500  # the first second of the stroke
    tees = install_tees(monkeypatch, fail_at, error)
    with pytest.raises(error):
        run_bench(BenchOptions(out_dir=out, stroke_mm=300, log_formats=FORMATS))
    assert len(tees) == 2 and all(tee.stopped for tee in tees)
    # the first writer failed before frame N reached either log: both hold frames 0..N-1
    assert [len(tee.frames) for tee in tees] == [fail_at, fail_at]
    for suffix in FORMATS:
        _assert_same(_read_back(out / f"can{suffix}"), tees[0].frames)
    text = (out / "can.log").read_text()
    assert text.endswith("\n") and text.count("\n") == fail_at
    if error is KeyboardInterrupt:
        # Interrupted: the figures of what ran are written, marked so.
        assert json.loads((out / "summary.json").read_text())["interrupted"] is True
    else:
        assert not (out / "summary.json").exists()  # a defect: no figures
