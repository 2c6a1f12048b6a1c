"""Idle polling: a session can keep its CPUs from halting when they have nothing to run.

``rig.idle_poll`` spins at ``SCHED_IDLE`` on one CPU (it runs only when nothing else wants that
CPU); ``SessionOptions.poll_idle_cpus`` starts one per CPU before the session's programs and
ends them with the session.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from rig import idle_poll
from rig.procs import ProcessGroup, group_members
from rig.session import RealtimeSession, SessionOptions

pytestmark = pytest.mark.skipif(idle_poll.available() is not None,
                                reason=idle_poll.available() or "")
STOP_TIMEOUT_S = 10.0
CPU = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0


def _policy(pid: int) -> int:
    """The scheduling policy of process ``pid`` (``/proc/PID/stat``'s 41st field)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat[stat.rindex(")") + 2:].split()[38])


def test_the_spinner_runs_at_idle_priority_on_its_cpu_and_ends_with_0() -> None:
    """Once it says it polls, it is at SCHED_IDLE on the CPU given; SIGTERM ends it with 0."""
    child = subprocess.Popen([sys.executable, "-m", "rig.idle_poll", str(CPU)],
                             stdout=subprocess.PIPE)
    try:
        assert child.stdout is not None
        assert child.stdout.readline().decode().strip() == idle_poll.READY
        assert _policy(child.pid) == os.SCHED_IDLE
        assert os.sched_getaffinity(child.pid) == {CPU}
    finally:
        child.terminate()
        code = child.wait(STOP_TIMEOUT_S)
        if child.stdout is not None:
            child.stdout.close()
    assert code == 0


def test_a_cpu_it_may_not_run_on_is_refused_by_number() -> None:
    """A CPU outside the process's affinity: exit 2, the CPU named, nothing spun."""
    cpu = max(os.sched_getaffinity(0)) + 1
    done = subprocess.run([sys.executable, "-m", "rig.idle_poll", str(cpu)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert f"CPU {cpu} is not one this process may run on" in done.stderr
    assert idle_poll.READY not in done.stdout


def test_a_child_s_stdout_is_a_pipe_or_a_file_never_both(tmp_path: Path) -> None:
    """``ProcessGroup.spawn``: asking for both is a mistake, named before anything starts."""
    group = ProcessGroup()
    with pytest.raises(ValueError, match="pipe_stdout and output"):
        group.spawn("x", [sys.executable, "-c", "pass"], output=tmp_path / "x.out",
                    pipe_stdout=True)
    assert group.children == {}


def test_a_session_polls_every_cpu_until_it_ends(tmp_path: Path) -> None:
    """A session with ``poll_idle_cpus`` (here one with neither emulator nor firmware: the
    drives external, no master) has one spinner per CPU it may use while it runs, says so in
    its summary, and leaves none behind, each ended with 0."""
    options = SessionOptions(out_dir=tmp_path, interface="virtual", channel="idle-poll",
                             external_drives=True, with_firmware=False, lock_timeout_s=None,
                             poll_idle_cpus=True)
    cpus = sorted(os.sched_getaffinity(0))
    with RealtimeSession(options) as session:
        spinners = {name: pid for name, pid in session.group.pids().items()
                    if name.startswith("idle-poll-cpu")}
        assert sorted(spinners) == [f"idle-poll-cpu{cpu}" for cpu in cpus]
        assert all(_policy(pid) == os.SCHED_IDLE for pid in spinners.values())
    summary = session.summary
    assert summary is not None
    assert summary["system"]["idle_poll_cpus"] == cpus
    assert all(summary["exit_codes"][name] == 0 for name in spinners)
    assert not any("idle-poll" in fault for fault in summary["faults"])
    assert group_members(summary["process_group"]) == []
