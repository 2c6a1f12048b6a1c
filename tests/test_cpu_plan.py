"""A CPU of its own for the firmware: the plan, the session that follows it, the options.

``rig.cpu_plan`` says which CPUs each part of a real-time session runs on; a session with
``firmware_cpu`` pins the firmware there and everything else (emulator, recorder, dashboard)
on its other CPUs, and keeps only the firmware's CPU from halting when it polls idle CPUs.
"""

from __future__ import annotations

import os
import re
import threading
from pathlib import Path

import pytest

from rig import idle_poll
from rig.cpu_plan import CpuPlan, CpuPlanError, cpu_plan, describe_plan
from rig.session import RealtimeSession, SessionOptions
from tools.cli import main

AFFINITY = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
two_cpus = pytest.mark.skipif(len(AFFINITY) < 2 or idle_poll.available() is not None,
                              reason="a CPU of its own for the firmware needs two CPUs and "
                              "Linux's CPU affinity")


def test_without_a_firmware_cpu_nothing_is_pinned_and_polling_takes_every_cpu() -> None:
    assert cpu_plan(None, False, {0, 1, 2}) == CpuPlan(None, None, ())
    assert cpu_plan(None, True, {2, 0, 1}) == CpuPlan(None, None, (0, 1, 2))


def test_the_firmware_has_its_cpu_alone_and_only_its_cpu_is_polled() -> None:
    plan = cpu_plan(3, True, {0, 1, 2, 3})
    assert plan == CpuPlan((3,), (0, 1, 2), (3,))
    assert plan.cpu_args(plan.firmware) == ["--cpu", "3"]
    assert plan.cpu_args(plan.others) == ["--cpu", "0", "--cpu", "1", "--cpu", "2"]
    assert cpu_plan(0, False, {0, 1}).polled == ()
    assert plan.as_dict() == {"firmware": [3], "others": [0, 1, 2], "polled": [3]}
    assert CpuPlan(None, None, ()).cpu_args(None) == []


@pytest.mark.parametrize(("cpu", "available", "message"), [
    (4, {0, 1}, "firmware CPU 4 is not one this session may run on (0, 1)"),
    (0, {0}, "needs two CPUs at least; this session may run on CPU 0 only"),
])
def test_a_plan_that_cannot_be_made_is_refused_by_name(cpu: int, available: set[int],
                                                       message: str) -> None:
    with pytest.raises(CpuPlanError, match=re.escape(message)):
        cpu_plan(cpu, False, available)


def test_a_session_refuses_a_bad_firmware_cpu_before_anything_starts(tmp_path: Path) -> None:
    """Refused when the session is made: no folder written, no process started."""
    out_dir = tmp_path / "run"
    options = SessionOptions(out_dir=out_dir, interface="virtual", channel="cpu-plan-bad",
                             external_drives=True, with_firmware=False, lock_timeout_s=None,
                             firmware_cpu=max(AFFINITY, default=0) + 1)
    with pytest.raises(CpuPlanError, match="is not one this session may run on"):
        RealtimeSession(options)
    assert not out_dir.exists()


@two_cpus
def test_a_session_gives_the_firmware_its_cpu_and_the_rest_the_others(tmp_path: Path) -> None:
    """The firmware's and the emulator's command lines pin them, the recorder's threads run
    on the other CPUs, only the firmware's CPU is polled, and the summary says so."""
    firmware_cpu, others = AFFINITY[-1], AFFINITY[:-1]
    options = SessionOptions(out_dir=tmp_path, interface="virtual", channel="cpu-plan",
                             external_drives=True, with_firmware=False, lock_timeout_s=None,
                             poll_idle_cpus=True, firmware_cpu=firmware_cpu)
    with RealtimeSession(options) as session:
        control, emulate = session._control_args(), session._emulate_args()
        assert control[control.index("--cpu") + 1] == str(firmware_cpu)
        assert [emulate[i + 1] for i, arg in enumerate(emulate) if arg == "--cpu"] == [
            str(cpu) for cpu in others]
        recorder_ids = [t.native_id for t in threading.enumerate()
                        if t.name.startswith("can-recorder") and t.native_id is not None]
        assert len(recorder_ids) == 2
        for native_id in recorder_ids:
            assert sorted(os.sched_getaffinity(native_id)) == others
        assert sorted(session.group.pids()) == [f"idle-poll-cpu{firmware_cpu}"]
    summary = session.summary
    assert summary is not None
    assert summary["system"]["idle_poll_cpus"] == [firmware_cpu]
    assert summary["system"]["cpu_plan"] == {"firmware": [firmware_cpu], "others": others,
                                             "polled": [firmware_cpu]}


def test_bench_realtime_names_a_firmware_cpu_it_may_not_use_and_exits_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cpu = max(AFFINITY, default=0) + 1
    code = main(["bench", "--realtime", "--interface", "virtual", "--channel", "cpu-plan-cli",
                 "--out", str(tmp_path / "run"), "--firmware-cpu", str(cpu)])
    assert code == 2
    assert f"broach bench: error: firmware CPU {cpu} is not one this session may run on" in (
        capsys.readouterr().err)
    assert not (tmp_path / "run").exists()


def test_a_summary_s_plan_reads_as_one_line() -> None:
    assert describe_plan(None) == "shared: every process may run on every CPU"
    assert describe_plan(CpuPlan(None, None, (0, 1)).as_dict()) == (
        "shared: every process may run on every CPU")
    assert describe_plan(CpuPlan((3,), (0, 1, 2), (3,)).as_dict()) == (
        "the firmware alone on CPU 3; the emulator, the recorder and the dashboard on CPU "
        "0, 1, 2")
