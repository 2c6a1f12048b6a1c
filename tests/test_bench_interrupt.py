"""An interrupted bench run: complete logs, a summary saying so, exit code 130."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import can
import pytest

LOG_BYTES_BEFORE_STOP = 200_000
WAIT_STEP_S = 0.05
WAIT_LIMIT_S = 120.0


def _wait_for_log(child: subprocess.Popen[str], log: Path) -> None:
    """Wait (bounded, on the child) until the run has logged a good part of a second."""
    waited = 0.0
    while not (log.exists() and log.stat().st_size > LOG_BYTES_BEFORE_STOP):
        try:
            child.wait(timeout=WAIT_STEP_S)
        except subprocess.TimeoutExpired:
            waited += WAIT_STEP_S
            assert waited < WAIT_LIMIT_S, "the bench logged nothing"
            continue
        raise AssertionError(f"the bench ended before it was stopped: {child.returncode}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_mid_run_leaves_complete_logs_and_a_summary(
    sig: signal.Signals, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    child = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "bench", "--out", str(out), "--log-format", "both"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True,
    )
    try:
        _wait_for_log(child, out / "can.log")
        os.kill(child.pid, sig)
        assert child.wait(timeout=60) == 130
    finally:
        if child.poll() is None:
            child.kill()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert summary["faults"][0] == "interrupted"
    frames = list(can.LogReader(out / "can.log"))
    blf = list(can.LogReader(out / "can.blf"))
    assert len(frames) == len(blf) > 1000  # the stop comes between cycles, never mid-frame
    assert [m.arbitration_id for m in frames] == [m.arbitration_id for m in blf]
