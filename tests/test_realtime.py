"""The real-time runner, its timing statistics and the drives attached in a thread (in-process)."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import cast

import can
import pytest

import drive_emulator
from controller_fw.config import FirmwareConfig
from controller_fw.firmware import Firmware
from controller_fw.realtime import RealtimeOptions, RealtimeReport, RealtimeRunner
from controller_fw.runner import CycleRunner, VirtualWait
from controller_fw.status import Phase
from controller_fw.timing import TimingStats
from dbc import load_contract
from dbc.cia301 import SYNC_COB_ID, FunctionCode, NmtCommand, NmtState, cob_id
from drive_emulator.attach import EmulatorConfig, default_drives
from rig import session as rig_session
from rig.procs import ProcessGroup
from rig.realtime_summary import host_stalls, host_starved
from tools.cli import build_parser, main
from tools.control_cmd import realtime_options
from tools.session import realtime_cmd
from transports.clock import Histogram, VirtualClock, WallClock

PERIOD_NS = 1_000_000
TIMEOUT_S = 10.0
ATTEMPTS = 3


@pytest.fixture
def virtual_channel() -> str:
    """A python-can ``virtual`` channel no other test uses."""
    return f"rt-{uuid.uuid4().hex}"


@pytest.fixture
def observer(virtual_channel: str) -> Iterator[can.BusABC]:
    """A bus that watches the test's virtual channel."""
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    yield bus
    bus.shutdown()


def _frames(bus: can.BusABC) -> list[can.Message]:
    frames = []
    while (msg := bus.recv(0.0)) is not None:
        frames.append(msg)
    return frames


def _wait_for(bus: can.BusABC, cob_id: int, timeout_s: float = TIMEOUT_S) -> can.Message:
    clock = WallClock()
    give_up_ns = clock.now_ns() + round(timeout_s * 1e9)
    while (remaining_ns := give_up_ns - clock.now_ns()) > 0:
        msg = bus.recv(remaining_ns / 1e9)
        if msg is not None and msg.arbitration_id == cob_id:
            return msg
    raise AssertionError(f"no frame 0x{cob_id:03X} within {timeout_s} s")


# ------------------------------------------------------------------------------- statistics
def test_histogram_percentiles_are_those_of_the_sorted_samples() -> None:
    histogram = Histogram()
    samples = [*range(1, 1001), 25_000]  # one beyond the last bin
    for value in samples:
        histogram.add(value)
    assert histogram.percentile(0.5) == 501
    assert histogram.percentile(0.99) == 991
    assert histogram.max_us == 25_000
    assert histogram.figures("x")["x_max_us"] == 25_000
    assert histogram.percentile(1.0) == 25_000
    assert Histogram().percentile(0.99) == 0


def test_sync_jitter_is_the_period_deviation_and_lateness_the_deadline_miss() -> None:
    stats = TimingStats(PERIOD_NS)
    stats.record_sync(0, 10_000)  # 10 µs late
    stats.record_sync(PERIOD_NS, PERIOD_NS + 40_000)  # period 1.030 ms
    stats.record_sync(3 * PERIOD_NS, 3 * PERIOD_NS, slots=2)  # one slot skipped, period 2 T
    assert stats.lateness.max_us == 40
    assert stats.jitter.count == 2
    assert stats.jitter.max_us == 40  # |2.960 ms - 2 T| for the skipped slot
    assert stats.take_window() == (40, 40)
    assert stats.take_window() == (0, 0)


def test_compute_ends_with_the_commands_and_the_telemetry_after_them_is_timed_apart() -> None:
    stats = TimingStats(PERIOD_NS)
    stats.record_cycle(deadline_ns=0, sync_ns=5_000, cycle_start_ns=205_000,
                       commands_ns=265_000, cycle_end_ns=305_000)
    figures = stats.summary()
    assert (figures["tpdo_wait_max_us"], figures["compute_max_us"],
            figures["telemetry_max_us"]) == (200, 60, 40)
    worst = figures["worst_cycles"][0]
    assert worst["end_after_deadline_us"] == 305  # telemetry included
    assert (worst["sync_late_us"], worst["tpdo_wait_us"], worst["compute_us"],
            worst["telemetry_us"]) == (5, 200, 60, 40)


class _TimedFirmware:
    """Stands in for the firmware on a virtual clock: its cycle takes 30 µs, its telemetry
    50 µs; what it did, and when, is in ``calls``."""

    def __init__(self, clock: VirtualClock) -> None:
        self.clock = clock
        self.period_ns = PERIOD_NS
        self.next_deadline_ns = 0
        self.machine = SimpleNamespace(bus=SimpleNamespace(compute_offset_ns=400_000))
        self.calls: list[tuple[str, int]] = []

    def sync(self) -> None:
        self.calls.append(("sync", self.clock.now_ns()))

    def cycle(self) -> None:
        self.clock.advance_ns(30_000)
        self.calls.append(("commands", self.clock.now_ns()))

    def publish(self) -> None:
        self.clock.advance_ns(50_000)
        self.calls.append(("telemetry", self.clock.now_ns()))


@pytest.mark.pure_build("hands the runner a stand-in for the firmware")
def test_the_runner_marks_the_cycle_s_end_before_the_telemetry_goes_out() -> None:
    clock = VirtualClock()
    firmware = _TimedFirmware(clock)
    runner = CycleRunner(cast(Firmware, firmware), VirtualWait(clock), start_ns=PERIOD_NS)
    runner.step()
    assert firmware.calls == [("sync", PERIOD_NS), ("commands", PERIOD_NS + 430_000),
                              ("telemetry", PERIOD_NS + 480_000)]
    assert runner.cycle_end_ns == PERIOD_NS + 430_000


def test_consecutive_missed_deadlines_form_runs_that_end_with_a_met_one() -> None:
    stats = TimingStats(PERIOD_NS)
    assert stats.record_deadline(met=False) == 1
    assert stats.record_deadline(met=False, skipped_slots=3) == 5
    assert stats.record_deadline(met=True) == 0
    assert stats.record_deadline(met=True, skipped_slots=2) == 2
    assert stats.overruns == 7
    assert stats.skipped_syncs == 5
    assert stats.max_consecutive_overruns == 5
    assert stats.consecutive_overruns == 0


def test_tpdo_outcomes_are_counted_per_drive() -> None:
    stats = TimingStats(PERIOD_NS)
    stats.record_tpdos(on_time={1, 2}, late=set(), expected={1, 2})
    stats.record_tpdos(on_time={1}, late={2}, expected={1, 2})
    stats.record_tpdos(on_time=set(), late=set(), expected={1, 2})
    summary = stats.summary()
    assert summary["tpdo"] == {"1": {"on_time": 2, "late": 0, "missing": 1},
                               "2": {"on_time": 1, "late": 1, "missing": 1}}
    assert summary["missed_tpdo_cycles"] == 2


def test_ctrl_timing_carries_the_window_p99_max_overruns_and_missed_tpdos() -> None:
    codec = load_contract().codec("CTRL_TIMING")
    stats = TimingStats(PERIOD_NS)
    for k in range(101):
        stats.record_sync(k * PERIOD_NS, k * PERIOD_NS + (70_000 if k == 50 else 0))
    stats.record_deadline(met=False, skipped_slots=2)
    stats.record_tpdos(on_time=set(), late=set(), expected={1})
    frame = codec.decode(stats.timing_frame(codec))
    assert (frame.sync_jitter_p99, frame.sync_jitter_max, frame.overruns,
            frame.missed_tpdo) == (70, 70, 3, 1)


# ----------------------------------------------------------------------------- the runner
def _runner(channel: str, options: RealtimeOptions) -> tuple[RealtimeRunner, can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    return RealtimeRunner(bus, config=FirmwareConfig(), options=options), bus


HOST_STALL_TOLERANT = 1_000_000
"""Missed deadlines in a row a test's loop takes without faulting: these tests check what the
loop counts and how it stops, not the overrun policy (tested on its own), and a busy host
(SCHED_OTHER here) can hold a loop up for tens of periods."""


def _held_up(report: RealtimeReport) -> bool:
    """The run's own counters show the host held the loop up beyond what the wall-clock
    checks allow: more than one slot in ten skipped (the loop kept from running for more than
    ``max_sync_late_ns``), or half of the SYNCs more than 0.1 ms off their period."""
    timing = report.timing
    return bool(timing["skipped_syncs"] * 10 > timing["deadlines"]
                or timing["sync_jitter_p50_us"] > 100)


@pytest.mark.realtime
def test_runner_sends_sync_at_absolute_deadlines_and_publishes_its_timing(
        virtual_channel: str) -> None:
    """What the loop counts agrees with the bus in every run; the wall-clock figures (rate,
    period, spacing) are checked on a run the host did not hold up, by the run's own counters;
    a run that was held up runs again, at most ``ATTEMPTS`` times."""
    for attempt in range(1, ATTEMPTS + 1):
        options = RealtimeOptions(priority=None, cpu_latency_us=None, lock_memory=False,
                                  max_duration_ns=300_000_000, stop_linger_ns=0,
                                  max_consecutive_overruns=HOST_STALL_TOLERANT)
        runner, bus = _runner(f"{virtual_channel}-{attempt}", options)
        watcher = can.Bus(interface="virtual", channel=f"{virtual_channel}-{attempt}")
        try:
            report = runner.run()
        finally:
            runner.view.shutdown()
            bus.shutdown()
        frames = _frames(watcher)
        watcher.shutdown()
        syncs = [msg.timestamp for msg in frames if msg.arbitration_id == SYNC_COB_ID]
        assert report.stopped_by == "duration reached"
        assert runner.firmware.status.phase is Phase.ESTOP  # still booting: nothing answered
        assert len(syncs) == report.timing["cycles"]
        assert report.timing["deadlines"] == (report.timing["cycles"]
                                              + report.timing["skipped_syncs"])
        timing = [msg for msg in frames
                  if msg.arbitration_id == load_contract().codec("CTRL_TIMING").frame_id]
        assert len(timing) == report.timing["cycles"] // 100
        assert set(report.as_dict()["scheduling"]) >= {"sched_fifo_priority", "notes"}
        if not _held_up(report):
            break
        warnings.warn(f"attempt {attempt} of {ATTEMPTS}: the host held the loop up "
                      f"({report.timing['overruns']} missed deadlines, "
                      f"{report.timing['skipped_syncs']} skipped SYNCs); running it again",
                      stacklevel=1)
    else:
        pytest.skip(f"the host held the loop up in all {ATTEMPTS} attempts")
    assert 250 <= len(syncs) <= 302
    periods_s = sorted(b - a for a, b in itertools.pairwise(syncs))
    assert periods_s[len(periods_s) // 2] == pytest.approx(1e-3, abs=1e-4)
    # no SYNC went out late (none was skipped), so none is sent in a burst (µs apart): any two
    # are at least a period less twice the late limit apart, less the timestamping jitter
    assert periods_s[0] > 0.3e-3


@pytest.mark.pure_build
@pytest.mark.realtime
def test_missed_deadlines_are_counted_and_n_in_a_row_fault_the_firmware(
    virtual_channel: str, observer: can.BusABC
) -> None:
    options = RealtimeOptions(priority=None, cpu_latency_us=None, lock_memory=False,
                              max_consecutive_overruns=4, stop_linger_ns=20_000_000,
                              max_duration_ns=2_000_000_000)
    runner, bus = _runner(virtual_channel, options)
    firmware, clock = runner.firmware, WallClock()
    real_cycle = firmware.cycle

    def overloaded_cycle() -> None:  # 1.5 periods of compute while booting, then normal
        real_cycle()
        if firmware.status.phase is not Phase.FAULT:
            clock.sleep_until_ns(clock.now_ns() + 1_500_000, spin_ns=1_500_000)

    firmware.cycle = overloaded_cycle  # type: ignore[method-assign]
    try:
        report = runner.run()
    finally:
        runner.view.shutdown()
        bus.shutdown()
    assert firmware.status.phase is Phase.FAULT
    assert firmware.status.fault is not None
    assert "consecutive missed deadlines" in firmware.status.fault
    assert report.stopped_by == "fault"
    assert report.timing["overruns"] >= 4
    assert report.timing["max_consecutive_overruns"] >= 4
    syncs = [msg.timestamp for msg in _frames(observer) if msg.arbitration_id == SYNC_COB_ID]
    assert min(b - a for a, b in itertools.pairwise(syncs)) > 0.5e-3


@pytest.mark.realtime
def test_the_loop_can_run_through_a_fault_until_its_duration(virtual_channel: str) -> None:
    options = RealtimeOptions(priority=None, cpu_latency_us=None, lock_memory=False,
                              max_consecutive_overruns=1, run_through_faults=True,
                              max_duration_ns=200_000_000, stop_linger_ns=0)
    runner, bus = _runner(virtual_channel, options)
    runner.firmware.fail("a fault at the start")
    try:
        report = runner.run()
    finally:
        runner.view.shutdown()
        bus.shutdown()
    assert runner.firmware.status.phase is Phase.FAULT
    assert report.stopped_by == "duration reached"
    assert report.timing["deadlines"] >= 150


def test_a_stop_request_ends_the_run_after_an_emergency_stop(virtual_channel: str) -> None:
    options = RealtimeOptions(priority=None, cpu_latency_us=None, lock_memory=False,
                              stop_linger_ns=10_000_000, max_duration_ns=5_000_000_000,
                              max_consecutive_overruns=HOST_STALL_TOLERANT)
    runner, bus = _runner(virtual_channel, options)
    runner.request("estop")
    try:
        report = runner.run()
    finally:
        runner.view.shutdown()
        bus.shutdown()
    assert report.stopped_by == "emergency stop requested"
    assert runner.firmware.status.phase is Phase.ESTOP
    assert report.timing["cycles"] < 100
    with pytest.raises(ValueError, match="unknown request"):
        runner.request("pause")


# ----------------------------------------------------------------------- attached drives
@pytest.mark.realtime
def test_attached_drives_boot_and_answer_sdo_and_sync(virtual_channel: str,
                                                      observer: can.BusABC) -> None:
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        with drive_emulator.attach(bus) as drives:
            assert drives.running
            for node in (1, 2):
                boot_up = _wait_for(observer, cob_id(FunctionCode.HEARTBEAT, node))
                assert boot_up.data == bytes([NmtState.INITIALISING])
            observer.send(can.Message(arbitration_id=cob_id(FunctionCode.SDO_RX, 2),
                                      is_extended_id=False,
                                      data=b"\x40\x00\x10\x00\x00\x00\x00\x00"))
            answer = _wait_for(observer, cob_id(FunctionCode.SDO_TX, 2))
            assert int.from_bytes(answer.data[4:8], "little") == 0x00020192  # CiA 402 servo
            observer.send(can.Message(arbitration_id=FunctionCode.NMT, is_extended_id=False,
                                      data=bytes([NmtCommand.START, 1])))
            # factory state: TPDO1 is the statusword, sent when it changes (here: at start)
            assert len(_wait_for(observer, cob_id(FunctionCode.TPDO1, 1)).data) == 2
        assert drives.wait(timeout_s=0.0)  # the service thread has ended
        summary = drives.summary()
    finally:
        bus.shutdown()
    assert [drive["node_id"] for drive in summary["drives"]] == [1, 2]
    assert summary["drives"][0]["nmt_state"] == "operational"
    assert summary["sync_answer_max_us"] >= 0
    assert summary["error"] is None


@pytest.mark.realtime
def test_the_service_loop_keeps_running_when_the_bus_falls_silent(virtual_channel: str,
                                                                  observer: can.BusABC) -> None:
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    config = EmulatorConfig(service_period_ns=200_000)
    try:
        with drive_emulator.attach(bus, config) as drives:
            _wait_for(observer, cob_id(FunctionCode.HEARTBEAT, 2))
            before = drives.stats.services
            clock = WallClock()
            give_up_ns = clock.now_ns() + round(TIMEOUT_S * 1e9)
            while drives.stats.services < before + 100 and clock.now_ns() < give_up_ns:
                observer.recv(0.01)  # waits; nobody sends
            assert drives.stats.services >= before + 100
    finally:
        bus.shutdown()


def test_attach_rejects_duplicate_node_ids() -> None:
    cfg = default_drives()[0]
    with pytest.raises(ValueError, match="duplicate node-IDs"):
        EmulatorConfig(drives=(cfg, cfg))


_SIGNATURES_SCRIPT = """
import json, sys
from drive_emulator import loop_kernel
from drive_emulator.attach import default_drives
from drive_emulator.drive import compile_drive_kernels
from drive_emulator.plant import kernel
from rig.lockstep import BenchOptions, LockstepBench

def signatures():
    return sorted(str(s) for f in (loop_kernel.loops_kernel, kernel.advance_kernel)
                  for s in f.signatures)

for cfg in default_drives():
    compile_drive_kernels(cfg)
ahead = signatures()
bench = LockstepBench(BenchOptions(seed=1, machine_cycle=True))
for _ in range(6000):  # boot, homing (speed loop) and the start of the cycle (CSP, CST)
    bench.step()
bench.close()
json.dump({"ahead": ahead, "running": signatures(),
           "step": bench.firmware.sequencer.step.name}, sys.stdout)
"""


def test_the_kernels_a_running_drive_calls_are_compiled_before_real_time() -> None:
    """In a fresh interpreter: what ``compile_drive_kernels`` compiled is all that booting,
    homing and running both drives needed (no compile later, in the real-time thread)."""
    done = subprocess.run([sys.executable, "-c", _SIGNATURES_SCRIPT], capture_output=True,
                          text=True, timeout=300, check=True)
    result = json.loads(done.stdout)
    assert result["step"] not in ("", "prepare", "clamp")  # the lift and main axes moved
    assert result["ahead"]  # the kernels were compiled ahead ...
    assert result["running"] == result["ahead"]  # ... and running needed nothing more


_PLAN_HELD_AT_EXIT = """
import threading
from controller_fw.trajectory import StrokeSpec
ready = threading.Event()

def loop():
    plan = StrokeSpec().plan()
    plan.sample(0.5)
    ready.set()
    threading.Event().wait()

threading.Thread(target=loop, daemon=True).start()
ready.wait()
print("last line")
"""


def test_a_plan_held_by_a_thread_at_exit_prints_nothing_after_the_run() -> None:
    """A loop thread that still holds its motion plan when the interpreter exits (a daemon
    thread's frame is never freed) leaves no "leaked instance" lines on standard error."""
    done = subprocess.run([sys.executable, "-c", _PLAN_HELD_AT_EXIT], capture_output=True,
                          text=True, timeout=120, check=True)
    assert done.stdout == "last line\n"
    assert done.stderr == ""


# --------------------------------------------------------------------------- command lines
def _exit_code(argv: list[str]) -> int:
    """The exit code of ``broach argv``, whether argparse or the command refused."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["control", "-i", "virtual", "-c", "x", "--cycles", "-1"], "--cycles must be >= 0"),
        (["control", "-i", "virtual", "-c", "x", "--config", "/nonexistent/fw.toml"],
         "/nonexistent/fw.toml"),
        (["control", "-i", "virtual", "-c", "x", "--spin-us", "-5"],
         "argument --spin-us: spin-us must be 0..10000, got -5"),
        (["control", "-i", "virtual", "-c", "x", "--tpdo-wait-us", "100000000000000000000"],
         "argument --tpdo-wait-us: tpdo-wait-us must be 0..10000, got 100000000000000000000"),
        (["control", "-i", "virtual", "-c", "x", "--max-overruns", "0"],
         "argument --max-overruns: max-overruns must be 1..1000000, got 0"),
        (["control", "-i", "virtual", "-c", "x", "--feedback-loss-cycles", "0"],
         "argument --feedback-loss-cycles: feedback-loss-cycles must be 1..1000000, got 0"),
        (["emulate", "-i", "virtual", "-c", "x", "--service-period-us", "5"],
         "--service-period-us must be 10..1000"),
        (["emulate", "-i", "virtual", "-c", "x", "--sync-loss-factor", "1"],
         "argument --sync-loss-factor: sync-loss-factor must be 1.5..1000, got 1"),
        (["emulate", "-i", "virtual", "-c", "x", "--sync-loss-factor", "nan"],
         "sync-loss-factor must be 1.5..1000, got nan"),
        (["bench", "--realtime", "--cycles", "-2"], "--cycles must be >= 0"),
    ],
)
def test_bad_real_time_options_exit_2_naming_them(argv: list[str], message: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert message in err and f"broach {argv[0]}: error:" in err


@pytest.fixture
def no_session(monkeypatch: pytest.MonkeyPatch) -> None:
    """Starting a real-time session (a child process, the recorder) fails the test."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a real-time session was started")

    monkeypatch.setattr(rig_session.RealtimeSession, "start", refuse)
    monkeypatch.setattr(ProcessGroup, "spawn", refuse)


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--max-overruns", "-3", "max-overruns must be 1..1000000, got -3"),
    ("--max-overruns", "2.5", "max-overruns must be a whole number, got '2.5'"),
    ("--feedback-loss-cycles", "0", "feedback-loss-cycles must be 1..1000000, got 0"),
    ("--feedback-loss-cycles", "10000000", "feedback-loss-cycles must be 1..1000000"),
    ("--sync-loss-factor", "1", "sync-loss-factor must be 1.5..1000, got 1"),
    ("--sync-loss-factor", "inf", "sync-loss-factor must be 1.5..1000, got inf"),
    ("--sync-loss-factor", "nan", "sync-loss-factor must be 1.5..1000, got nan"),
    ("--rpdo-deadline-ms", "70000", "rpdo-deadline-ms must be 1..65535, got 70000"),
    ("--seed", "-1", "seed must be in 0..2**63-1, got -1"),
    ("--material-factor", "nan", "material-factor must be > 0"),
    ("--duration", "1e20", "duration must be > 0"),
])
def test_bench_realtime_refuses_each_forwarded_option_before_anything_starts(
        option: str, value: str, message: str, no_session: None,
        capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(["bench", "--realtime", option, value]) == 2
    err = capsys.readouterr().err
    assert f"broach bench: error: argument {option}: {message}" in err


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--plot", None, "--plot draws from a lockstep run's trace.npz"),
    ("--start-time", "2026-01-01T08:00:00Z", "--start-time dates a lockstep run's logs"),
])
def test_bench_realtime_refuses_lockstep_only_options(
        option: str, value: str | None, message: str, no_session: None,
        capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "--realtime", option] + ([] if value is None else [value])
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert f"broach bench: error: {message}" in err and "leave it out with --realtime" in err


def test_bench_realtime_runs_the_controller_it_is_given(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--controller`` reaches the session's firmware configuration, as in lockstep."""
    seen: list[rig_session.SessionOptions] = []

    def capture(options: rig_session.SessionOptions) -> None:
        seen.append(options)
        raise rig_session.SessionError("captured")

    monkeypatch.setattr(realtime_cmd, "run_session", capture)
    monkeypatch.setattr("tools.bench_cmd.open_bus", lambda args: can.Bus(interface="virtual"))
    code = _exit_code(["bench", "--realtime", "--controller", "pid", "--out",
                       str(tmp_path / "run"), "--interface", "virtual", "--channel", "x"])
    assert code == 1 and [o.firmware.controller.type for o in seen] == ["pid"]


@pytest.mark.parametrize("extreme", [0, -1], ids=["smallest", "largest"])
def test_what_bench_realtime_accepts_its_children_accept(extreme: int, tmp_path: Path) -> None:
    """The forwarded values at the ends of the bench's ranges parse in ``control`` and
    ``emulate`` too: a session never starts children that refuse their options."""
    ends = {"--sync-loss-factor": ("1.5", "1000"), "--max-overruns": ("1", "1000000"),
            "--rpdo-deadline-ms": ("1", "65535"), "--feedback-loss-cycles": ("1", "1000000"),
            "--seed": ("0", str(2**63 - 1)), "--material-factor": ("1e-9", "3"),
            "--duration": ("1e-9", "36000")}
    argv = ["bench", "--realtime", "--out", str(tmp_path)]
    for option, values in ends.items():
        argv += [option, values[extreme]]
    args = build_parser().parse_args(argv)
    options = rig_session.SessionOptions(
        out_dir=tmp_path, seed=args.seed, material_factor=args.material_factor,
        duration_s=args.duration, sync_loss_factor=args.sync_loss_factor,
        max_overruns=args.max_overruns, rpdo_deadline_ms=args.rpdo_deadline_ms,
        feedback_loss_cycles=args.feedback_loss_cycles)
    session = rig_session.RealtimeSession(options)
    bus = ["-i", "virtual", "-c", "x"]
    control = build_parser().parse_args(["control", *bus, *session._control_args()])
    emulate = build_parser().parse_args(["emulate", *bus, *session._emulate_args()])
    assert control.max_overruns == args.max_overruns
    assert control.feedback_loss_cycles == args.feedback_loss_cycles
    assert control.rpdo_deadline_ms == args.rpdo_deadline_ms
    assert control.duration == args.duration
    assert emulate.sync_loss_factor == args.sync_loss_factor
    assert (emulate.seed, emulate.material_factor) == (args.seed, args.material_factor)


# ----------------------------------------------------------- starved host or defect
def _failed_session(fault: str, firmware_missed: int = 0, emulator_gap_us: int = 0
                    ) -> dict[str, object]:
    timing = {"max_consecutive_overruns": firmware_missed, "period_us": 1000}
    return {"faults": [fault],
            "host_stalls": host_stalls(timing, {"max_service_gap_us": emulator_gap_us})}


def test_host_stalls_are_the_longest_missed_run_and_service_gap_in_ms() -> None:
    stalls = host_stalls({"max_consecutive_overruns": 7, "period_us": 1000},
                         {"max_service_gap_us": 12_500})
    assert stalls == {"firmware_longest_missed_ms": 7.0, "emulator_longest_gap_ms": 12.5}
    assert host_stalls(None, None) == {"firmware_longest_missed_ms": None,
                                       "emulator_longest_gap_ms": None}


@pytest.mark.parametrize(("session", "starved"), [
    (_failed_session("firmware: node 1 (main): no cyclic TPDO (0x181) for 10 cycles"), True),
    (_failed_session("node 2 EMCY 0x8700 sync controller: SYNC lost"), True),
    (_failed_session("firmware: main following error 0.7 mm", firmware_missed=12), True),
    (_failed_session("firmware: main following error 0.7 mm", emulator_gap_us=9_000), True),
    (_failed_session("firmware: main following error 0.7 mm", firmware_missed=2,
                     emulator_gap_us=1_200), False),
    (_failed_session("firmware: main torque command saturated for 0.3 s"), False),
])
def test_a_failed_session_counts_as_starved_only_when_its_own_figures_say_so(
    session: dict[str, object], starved: bool
) -> None:
    assert host_starved(session) is starved


def test_broach_control_waits_for_tpdos_as_long_as_the_description_says_unless_told() -> None:
    """Without --tpdo-wait-us the loop takes the machine description's compute offset (the
    runner reads bus.compute_offset_us); the option overrides it."""
    bus = ["control", "-i", "virtual", "-c", "x"]
    assert realtime_options(build_parser().parse_args(bus)).tpdo_wait_ns is None
    told = build_parser().parse_args([*bus, "--tpdo-wait-us", "300"])
    assert realtime_options(told).tpdo_wait_ns == 300_000
