"""``broach replay``: frames, order and timing reproduced on a bus."""

from __future__ import annotations

import threading
import time
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from rig.lockstep import BenchOptions, run_bench
from rig.log_io import load_log
from tools.bus.replay import replay
from tools.cli import main

RECEIVE_TIMEOUT_S = 30.0
ATTEMPTS = 3
HELD_UP_S = 0.01
"""A player thread that waited this long for a CPU during a 0.4 s replay was held up by the
host: its timing says nothing about the pacing."""


@pytest.fixture(scope="module")
def bench_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "run"
    run_bench(BenchOptions(out_dir=out, stroke_mm=300, duration_s=1.5))
    return out / "can.log"


@pytest.fixture(scope="module")
def excerpt(bench_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """0.4 s of the cut in three formats: .log (candump), .asc and .blf."""
    frames = [f for f in load_log(bench_log) if 0.8 <= f.timestamp < 1.2]
    folder = tmp_path_factory.mktemp("excerpt")
    for suffix in (".log", ".asc", ".blf"):
        writer = can.Logger(folder / f"excerpt{suffix}")
        for msg in frames:
            writer.on_message_received(msg)
        writer.stop()
    return folder / "excerpt.log"


@pytest.fixture
def virtual_channel() -> str:
    return f"replay-{uuid.uuid4().hex}"


@pytest.fixture
def receiver(virtual_channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        yield bus
    finally:
        bus.shutdown()


def _receive(bus: can.BusABC, count: int) -> list[can.Message]:
    frames: list[can.Message] = []
    deadline = time.monotonic() + RECEIVE_TIMEOUT_S
    while len(frames) < count and time.monotonic() < deadline:
        msg = bus.recv(0.1)
        if msg is not None:
            frames.append(msg)
    return frames


def _same_frames(got: list[can.Message], want: list[can.Message]) -> None:
    assert len(got) == len(want)
    for received, recorded in zip(got, want, strict=True):
        assert received.arbitration_id == recorded.arbitration_id
        assert received.is_extended_id == recorded.is_extended_id
        assert received.dlc == recorded.dlc
        assert bytes(received.data) == bytes(recorded.data)


def _cpu_wait_s() -> float | None:
    """How long the calling thread has waited, ready to run, for a CPU (the kernel's
    run-queue wait, ``/proc/thread-self/schedstat``); None where the kernel does not say."""
    try:
        return int(Path("/proc/thread-self/schedstat").read_text().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return None


class _Player(threading.Thread):
    """Replays frames on a channel; knows how long the host kept it waiting for a CPU."""

    def __init__(self, frames: list[can.Message], channel: str, pacing: str,
                 loops: int) -> None:
        super().__init__(daemon=True)
        self.frames, self.channel, self.pacing, self.loops = frames, channel, pacing, loops
        self.held_up_s: float | None = None

    def run(self) -> None:
        with can.Bus(interface="virtual", channel=self.channel) as bus:
            before_s = _cpu_wait_s()
            replay(self.frames, bus, pacing=self.pacing, loops=self.loops)
            after_s = _cpu_wait_s()
        if before_s is not None and after_s is not None:
            self.held_up_s = after_s - before_s


def _play(frames: list[can.Message], channel: str, pacing: str,
          loops: int = 1) -> _Player:
    player = _Player(frames, channel, pacing, loops)
    player.start()
    return player


@pytest.mark.parametrize("pacing", ["realtime", "precise"])
def test_realtime_replay_keeps_order_data_and_timing(
        excerpt: Path, receiver: can.BusABC, virtual_channel: str, pacing: str) -> None:
    """Frames, order and data in every run; the timing on a run the host did not hold up
    (the player thread's own wait for a CPU says so), which runs again at most
    ``ATTEMPTS`` times."""
    recorded = load_log(excerpt)
    want_s = np.array([m.timestamp for m in recorded]) - recorded[0].timestamp
    for attempt in range(1, ATTEMPTS + 1):
        player = _play(recorded, virtual_channel, pacing)
        got = _receive(receiver, len(recorded))
        player.join(RECEIVE_TIMEOUT_S)
        _same_frames(got, recorded)
        got_s = np.array([m.timestamp for m in got]) - got[0].timestamp
        error_s = np.abs(got_s - want_s)
        timed = (got_s[-1] == pytest.approx(want_s[-1], abs=0.02)
                 and float(np.median(error_s)) < 0.002 and float(np.max(error_s)) < 0.05)
        held_up_s = player.held_up_s
        if timed or held_up_s is None or held_up_s < HELD_UP_S:
            break
        warnings.warn(f"attempt {attempt} of {ATTEMPTS}: the player waited {held_up_s:.3f} s "
                      "for a CPU; running it again", stacklevel=1)
    else:
        pytest.skip(f"the host kept the player from a CPU in all {ATTEMPTS} attempts "
                    f"({held_up_s:.3f} s in the last)")
    assert got_s[-1] == pytest.approx(want_s[-1], abs=0.02)
    assert float(np.median(error_s)) < 0.002
    assert float(np.max(error_s)) < 0.05


def test_fast_replay_sends_everything_at_once_and_loops(
        excerpt: Path, receiver: can.BusABC, virtual_channel: str) -> None:
    recorded = load_log(excerpt)
    started = time.monotonic()
    player = _play(recorded, virtual_channel, "fast", loops=2)
    got = _receive(receiver, 2 * len(recorded))
    player.join(RECEIVE_TIMEOUT_S)
    _same_frames(got, recorded + recorded)
    assert time.monotonic() - started < 0.4 * 2  # faster than the 0.4 s it lasted, twice


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_the_command_replays_any_python_can_format(
        excerpt: Path, suffix: str, receiver: can.BusABC, virtual_channel: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    log = excerpt.with_suffix(suffix)
    recorded = load_log(log)
    codes: list[int] = []
    player = threading.Thread(target=lambda: codes.append(main(
        ["replay", str(log), "-i", "virtual", "-c", virtual_channel, "--fast"])), daemon=True)
    player.start()
    got = _receive(receiver, len(recorded))
    player.join(RECEIVE_TIMEOUT_S)
    assert codes == [0]
    _same_frames(got, recorded)
    assert f"{len(recorded)} sent, 0 refused" in capsys.readouterr().out


def test_replay_stops_when_asked(excerpt: Path, receiver: can.BusABC,
                                 virtual_channel: str) -> None:
    stop = threading.Event()
    stop.set()
    with can.Bus(interface="virtual", channel=virtual_channel) as bus:
        result = replay(load_log(excerpt), bus, pacing="fast", loops=None, stop=stop)
    assert result.frames_sent == 0 and result.passes == 0


@pytest.mark.parametrize(("name", "content", "message"), [
    ("missing.log", None, "no such log file"),
    ("run.xyz", "x", 'unknown log format ".xyz"'),
    ("broken.blf", "not a blf file", "malformed"),
])
def test_bad_logs_exit_2_naming_the_file(tmp_path: Path, name: str, content: str | None,
                                         message: str, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    assert main(["replay", str(path), "-i", "virtual", "-c", "unused"]) == 2
    err = capsys.readouterr().err
    assert message in err and name in err


def test_a_bus_that_cannot_be_opened_exits_2(excerpt: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(excerpt), "-i", "socketcan", "-c", "vcan-does-not-exist"]) == 2
    assert "cannot open the CAN bus socketcan:vcan-does-not-exist" in capsys.readouterr().err


def test_without_an_interface_the_error_says_how_to_give_one(
        excerpt: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    monkeypatch.chdir(tmp_path)  # no ./can.ini
    assert main(["replay", str(excerpt)]) == 2
    assert "no CAN interface given: pass -i/--interface" in capsys.readouterr().err


def test_the_interface_can_come_from_the_environment(
        excerpt: Path, receiver: can.BusABC, virtual_channel: str,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", virtual_channel)
    recorded = load_log(excerpt)
    assert main(["replay", str(excerpt), "--fast"]) == 0
    _same_frames(_receive(receiver, len(recorded)), recorded)
