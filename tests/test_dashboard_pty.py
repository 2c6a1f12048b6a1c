"""``broach dashboard`` in a real terminal (a pty), fed by ``broach replay`` over ``unixcan``."""

from __future__ import annotations

import codecs
import contextlib
import fcntl
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import tempfile
import termios
import time
import uuid
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from rig.lockstep import BenchOptions, run_bench
from rig.log_io import load_log

ROWS, COLUMNS = 30, 100
ANSI = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b\][^\x07]*\x07|\x1b[()][A-Za-z0-9]|\x1b[=>]")
HOME = "\x1b[H"
LEAVE_ALTERNATE_SCREEN = "\x1b[?1049l"
SHOW_CURSOR = "\x1b[?25h"
TAIL_CHARS = 1 << 16
QUIT_TIMEOUT_S = 60.0
"""How long a quit (q, Ctrl-C) may take to end the program: on a host busy with other work a
process can wait seconds for a CPU; a program that does not end at all still fails."""


REFERENCE_RECEIVER = """
import sys, time, can
bus = can.Bus(interface="unixcan", channel=sys.argv[1])
print("ready", flush=True)
count, last_s = 0, None
while last_s is None or time.monotonic() - last_s < 1.0:
    if bus.recv(0.1) is not None:
        count, last_s = count + 1, time.monotonic()
print(count, bus.stats.receive_gaps, flush=True)
bus.shutdown()
"""


def _force_kn(screen: str) -> float:
    found = re.findall(r"force\s+(-?\d+\.\d+) kN", screen)
    return float(found[0]) if found else float("nan")


class Terminal:
    """A child process on a pty of fixed size, and what it has written."""

    def __init__(self, argv: list[str], env: dict[str, str], rows: int = ROWS,
                 columns: int = COLUMNS) -> None:
        pid, fd = pty.fork()
        if pid == 0:  # the child: size its terminal and become the program
            try:
                fcntl.ioctl(0, termios.TIOCSWINSZ, struct.pack("HHHH", rows, columns, 0, 0))
                # as a shell starts a job in a terminal: Ctrl-C and Ctrl-\ act, even when this
                # test run was started in the background (which ignores SIGINT and SIGQUIT)
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                signal.signal(signal.SIGQUIT, signal.SIG_DFL)
                os.execve(sys.executable, [sys.executable, *argv], env)
            finally:
                os._exit(127)
        self.pid, self.fd = pid, fd
        self._chunks: list[str] = []
        self._tail = ""  # the last few screens, where screen() looks
        self._decoder = codecs.getincrementaldecoder("utf-8")("ignore")
        self.exit_code: int | None = None
        self.started_s = time.monotonic()

    @property
    def output(self) -> str:
        """Everything the child wrote so far."""
        return "".join(self._chunks)

    def pump(self, timeout_s: float) -> None:
        """Read what the child wrote within ``timeout_s``."""
        readable, _, _ = select.select([self.fd], [], [], timeout_s)
        if not readable:
            return
        try:
            data = os.read(self.fd, 1 << 16)
        except OSError:  # the child closed the terminal
            data = b""
        text = self._decoder.decode(data)
        self._chunks.append(text)
        self._tail = (self._tail + text)[-TAIL_CHARS:]

    def screen(self) -> str:
        """The last complete screen (between the last two cursor-home), without escapes."""
        tail = self._tail
        last = tail.rfind(HOME)
        previous = tail.rfind(HOME, 0, last) if last > 0 else -1
        if previous < 0:
            return ANSI.sub("", tail[last + 1:] if last >= 0 else tail)
        return ANSI.sub("", tail[previous + len(HOME):last])

    def wait_for(self, check: Callable[[str], bool], timeout_s: float, what: str) -> str:
        """Pump until ``check(screen)`` holds; fail naming ``what`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.pump(0.05)
            screen = self.screen()
            if check(screen):
                return screen
            if self.poll() is not None:
                break
        raise AssertionError(f"{what} not seen within {timeout_s} s; last screen:\n"
                             f"{self.screen()}\nexit code {self.exit_code}")

    def held_up_share(self) -> float | None:
        """The largest share of its life one of the child's threads spent ready to run but
        waiting for a CPU (the kernel's run-queue wait, ``/proc/<pid>/task/*/schedstat``):
        what a busy host took from it. None where the kernel does not say."""
        elapsed_s = time.monotonic() - self.started_s
        waits_s = []
        for path in Path(f"/proc/{self.pid}/task").glob("*/schedstat"):
            try:
                waits_s.append(int(path.read_text().split()[1]) / 1e9)
            except (OSError, IndexError, ValueError):  # the thread ended meanwhile
                continue
        return max(waits_s) / elapsed_s if waits_s and elapsed_s > 0 else None

    def send(self, keys: bytes) -> None:
        """Type keys."""
        os.write(self.fd, keys)

    def poll(self) -> int | None:
        """The exit code once the child has ended."""
        if self.exit_code is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid == self.pid:
                self.exit_code = os.waitstatus_to_exitcode(status)
        return self.exit_code

    def wait_exit(self, timeout_s: float) -> int:
        """Pump until the child ends; its exit code."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.pump(0.05)
            code = self.poll()
            if code is not None:
                self.pump(0.0)
                return code
        raise AssertionError(f"still running after {timeout_s} s; where its threads wait: "
                             f"{self.waiting_in()}; screen:\n{self.screen()}")

    def waiting_in(self) -> dict[str, str]:
        """Each of the child's threads: its name and the kernel function it sleeps in."""
        where = {}
        for task in Path(f"/proc/{self.pid}/task").glob("*"):
            try:
                name = (task / "comm").read_text().strip()
                where[f"{task.name} {name}"] = (task / "wchan").read_text().strip() or "running"
            except OSError:  # the thread ended meanwhile
                continue
        return where

    def close(self) -> None:
        """Kill the child if it still runs and close the terminal."""
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
        os.close(self.fd)


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pty") / "run"
    run_bench(BenchOptions(out_dir=out, stroke_mm=300, duration_s=4.0))
    return out / "can.log"


@pytest.fixture
def env() -> Iterator[dict[str, str]]:
    environment = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    # a short directory: AF_UNIX socket paths are limited to 107 bytes
    with tempfile.TemporaryDirectory(prefix="ucan-") as directory:
        environment.update(UNIXCAN_DIR=directory, TERM="xterm-256color")
        yield environment


@pytest.fixture
def channel() -> str:
    return f"dash-{uuid.uuid4().hex[:8]}"


@contextlib.contextmanager
def dashboard(env: dict[str, str], channel: str) -> Iterator[Terminal]:
    terminal = Terminal(["-m", "tools.cli", "dashboard", "-i", "unixcan", "-c", channel], env)
    try:
        yield terminal
    finally:
        terminal.close()


ATTEMPTS = 3
HELD_UP_SHARE = 0.2
"""A run in which one of the dashboard's threads waited this share of its life for a CPU was
held up by the host: if it then kept up less well than the figures below, it runs again."""
MIN_SCREENS_PER_S = 8.0


def test_dashboard_shows_a_replayed_run_and_quits_on_q(log: Path, env: dict[str, str],
                                                       channel: str) -> None:
    """The replayed run, live; how well the dashboard keeps up (frames lost beyond a bare
    receiver's, screens per second) is judged on a run the host did not hold up, by the
    kernel's own count of the time it kept the dashboard waiting for a CPU."""
    for attempt in range(1, ATTEMPTS + 1):
        held_up = _replay_into_dashboard(log, env, f"{channel}-{attempt}")
        if held_up is None:
            return
        warnings.warn(f"attempt {attempt} of {ATTEMPTS}: {held_up}; running it again",
                      stacklevel=1)
    pytest.skip(f"the host held the dashboard up in all {ATTEMPTS} attempts")


def _replay_into_dashboard(log: Path, env: dict[str, str], channel: str) -> str | None:
    """One replay into the dashboard, checked; None, or why the host held it up when it kept
    up less well than a dashboard on a free CPU does."""
    frames = len(load_log(log))
    with dashboard(env, channel) as term:
        term.wait_for(lambda s: "BUS SILENT: no frame received yet" in s, 60, "the empty view")
        reference = subprocess.Popen([sys.executable, "-c", REFERENCE_RECEIVER, channel],
                                     env=env, stdout=subprocess.PIPE, text=True)
        assert reference.stdout is not None
        assert select.select([reference.stdout], [], [], 60)[0], "reference receiver not ready"
        assert reference.stdout.readline() == "ready\n"
        replay = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "replay", str(log), "-i", "unixcan",
             "-c", channel], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            live = term.wait_for(
                lambda s: "step 5 cut" in s and "· live" in s and _force_kn(s) > 10.0
                and re.search(r"load\s+[1-9]\d\.\d % worst", s) is not None, 60,
                "the cut, live, with its force and bus load")
            deadline = time.monotonic() + 60
            while replay.poll() is None and time.monotonic() < deadline:
                term.pump(0.05)  # keep reading: a terminal nobody reads blocks the view
        finally:
            if replay.poll() is None:
                replay.kill()
            replay.wait()
        assert replay.returncode == 0
        assert "node 1 · main" in live and "node 2 · lift" in live
        assert "NMT operational · CST" in live
        assert "operation enabled" in live
        assert "absent: no frame from this node" in live  # no lift on this bench
        load = float(re.findall(r"load\s+(\d+\.\d) % worst", live)[0])
        assert 25.0 < load < 60.0
        assert 10.0 < _force_kn(live) < 90.0
        assert re.search(r"pos\s+\d+\.\d{3} mm", live)
        assert re.search(r"trq\s+-?\d+\.\d{2} N·m", live)
        assert re.search(r"KP \d+\.\d{2} KI -?\d+ KD -?\d\.\d{5}", live)
        assert re.search(r"\b1000 frames|\d{4} frames/s", live)
        assert "181 TPDO1_N1" in live and "080 SYNC" in live
        done = term.wait_for(lambda s: "BUS SILENT: no frame for" in s, 30, "the silence")
        for line in done.splitlines():
            assert len(line) <= COLUMNS
        # every frame that reached the dashboard's socket is in the model; what the transport
        # dropped before it (a busy machine, a short socket queue) is counted and shown
        shown = int(re.findall(r"total (\d+)", done)[0])
        lost = int(re.findall(r"lost (\d+)", done)[0])
        reference_out, _ = reference.communicate(timeout=30)
        reference_got, reference_lost = map(int, reference_out.split())
        print(f"dashboard: {shown} of {frames} frames, {lost} lost by the transport; "
              f"a bare receiver: {reference_got}, {reference_lost} lost")
        assert frames - 3 <= shown + lost <= frames
        held_up_share = term.held_up_share()
        term.send(b"q")
        assert term.wait_exit(QUIT_TIMEOUT_S) == 0
        tail = ANSI.sub("", term.output[term.output.rfind(LEAVE_ALTERNATE_SCREEN):])
        assert SHOW_CURSOR in term.output[term.output.rfind(HOME):]
        assert f"broach dashboard: {shown} frames from unixcan:{channel}" in tail
        screens_per_s = float(re.findall(r"(\d+\.\d) screens/s", tail)[0])
        waited = "?" if held_up_share is None else f"{100 * held_up_share:.0f} %"
        print(f"dashboard: {screens_per_s} screens/s; a thread waited for a CPU {waited}")
    # the dashboard keeps up about as well as a receiver that does nothing else (on a quiet
    # machine both lose nothing; on a busy one both lose frames from the socket queue), and
    # draws its screens at their rate
    kept_up = lost <= reference_lost + frames // 10 and screens_per_s >= MIN_SCREENS_PER_S
    if not kept_up and held_up_share is not None and held_up_share >= HELD_UP_SHARE:
        return (f"a dashboard thread waited {100 * held_up_share:.0f} % of its life for a CPU "
                f"({lost} frames lost, a bare receiver {reference_lost}; "
                f"{screens_per_s} screens/s)")
    assert lost <= reference_lost + frames // 10, (lost, reference_lost)
    assert screens_per_s >= MIN_SCREENS_PER_S
    return None


def test_the_replay_option_shows_a_log_without_a_bus(log: Path, env: dict[str, str]) -> None:
    frames = len(load_log(log))
    term = Terminal(["-m", "tools.cli", "dashboard", "--replay", str(log), "--fast"], env)
    try:
        screen = term.wait_for(lambda s: f"total {frames} " in s and "step 5 cut" in s, 60,
                               "the whole log")
        assert "operation enabled" in screen
        assert f"{log.parent.name}/{log.name} · {frames} frames" in screen  # the path's end
        term.send(b"Q")
        assert term.wait_exit(QUIT_TIMEOUT_S) == 0
    finally:
        term.close()


def test_at_80x24_a_fast_replay_ends_whole_and_finished(log: Path, env: dict[str, str]) -> None:
    frames = len(load_log(log))
    term = Terminal(["-m", "tools.cli", "dashboard", "--replay", str(log), "--fast"], env,
                    rows=24, columns=80)
    try:
        screen = term.wait_for(lambda s: "replay finished" in s, 60, "the end of the replay")
        # a second later a silent bus would say so: the finished replay keeps its values
        later = term.wait_for(lambda s: term.output.count("replay finished") > 30, 60,
                              "thirty screens after the end")
        print(later)
        lines = later.splitlines()
        assert len(lines) <= 24 and max(len(line) for line in lines) <= 80
        assert "BUS SILENT" not in term.output[term.output.find("replay finished"):]
        for line in lines:
            if line.startswith(("│", "╭")):
                assert "…" not in line, f"cut at 80x24: {line!r}"
        assert f"total {frames}" in later and f"{frames} frames · replay finished" in later
        assert re.search(r"\d+ frames/s", later) and not re.search(r"\b0 frames/s", later)
        assert re.search(r"load [1-9]\d\.\d % worst · \d+\.\d % nominal", later)
        assert re.search(r"jitter p99 \d+ µs · max \d+ µs", later)
        assert re.search(r"\d Mbit/s", later)
        assert "operation enabled" in screen
        term.send(b"q")
        assert term.wait_exit(QUIT_TIMEOUT_S) == 0
    finally:
        term.close()


def test_dashboard_quits_cleanly_on_ctrl_c(env: dict[str, str], channel: str) -> None:
    with dashboard(env, channel) as term:
        term.wait_for(lambda s: "BUS SILENT" in s, 60, "the first screen")
        term.send(b"\x03")
        assert term.wait_exit(QUIT_TIMEOUT_S) == 0
        assert LEAVE_ALTERNATE_SCREEN in term.output
        assert "broach dashboard: 0 frames" in ANSI.sub("", term.output)


@pytest.mark.parametrize(("bus", "message"), [
    (["-i", "socketcan", "-c", "vcan-does-not-exist"], "cannot open the CAN bus socketcan:"),
    (["-i", "unixcan", "-c", "no/such/channel"], "cannot open the CAN bus unixcan:"),
])
def test_a_bus_that_cannot_be_opened_exits_2_with_a_message(
        bus: list[str], message: str, env: dict[str, str]) -> None:
    done = subprocess.run([sys.executable, "-m", "tools.cli", "dashboard", *bus], env=env,
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert message in done.stderr
    assert "Traceback" not in done.stderr


def test_the_replay_option_needs_an_existing_log(env: dict[str, str], tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "tools.cli", "dashboard", "--replay", str(tmp_path / "x.log")],
        env=env, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert "no such log file" in done.stderr
