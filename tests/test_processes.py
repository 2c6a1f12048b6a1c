"""Real-time bench sessions: emulator and firmware as separate processes at 1 kHz.

Every test here runs processes against the wall clock, with the sessions' defaults: the
drives' SYNC-loss detection widened to 20 periods and the firmware's overrun limit at 20
cycles, because this project's CI machines are shared virtual machines whose host takes a vCPU
away for 3–8 ms about once a second, which the drives' own 3-period detection would (rightly)
call SYNC loss. The host sometimes starves both processes for longer (bursts of such stalls
over a few hundred ms); a session that fails that way, with the timing figures to show it, is
run again (at most three attempts, each with a warning), so that what the tests assert is the
system's behaviour whenever the host gives it real time.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from controller_fw.config import FirmwareConfig, SupervisionConfig
from dbc import load_contract, load_machine
from dbc.cia301 import SYNC_COB_ID, FunctionCode, cob_id
from dbc.cia402 import CMD_QUICK_STOP, SW_FAULT, PowerState, state_from_statusword
from dbc.machine_file import with_stroke
from drive_emulator.emcy import EMCY_HEARTBEAT, EMCY_SYNC_LOST
from rig.procs import group_members, vcan0_present
from rig.realtime_summary import STARVED_STALL_MS, host_starved
from rig.session import RealtimeSession, SessionOptions, run_session

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(900)]  # room to queue behind others

STROKE_MM = 250.0
CUTTING_MM = 170.0  # the first tooth engages at 150 mm
STANDSTILL_M_S = 0.0005
RINGING_M_S = 0.005
SESSION_TIMEOUT_S = 120.0
START_TIMEOUT_S = 60.0
LOCK_TIMEOUT_S = 600.0  # real-time sessions take turns (rig.host_state.MachineLock)
COMMUNICATION_LOSS = (EMCY_SYNC_LOST, EMCY_HEARTBEAT)
ATTEMPTS = 3
MAX_MISSED_RATE = 0.01
"""In spec; above it, a session the host held up (a stall of STARVED_STALL_MS or more) runs
again, one that was not held up fails."""


def _channel() -> str:
    return f"t{uuid.uuid4().hex[:10]}"


MACHINE = with_stroke(load_machine(), STROKE_MM / 1e3)
MAIN = MACHINE.axis("main")
FEEDBACK = load_contract().pdo("TPDO1", MAIN.node_id)


def _options(out_dir: Path, **overrides: Any) -> SessionOptions:
    settings: dict[str, Any] = {"interface": "unixcan", "channel": _channel(),
                                "machine": MACHINE, "lock_timeout_s": LOCK_TIMEOUT_S,
                                **overrides}
    return SessionOptions(out_dir=out_dir, **settings)


def _ram_mm(msg: can.Message) -> float:
    return MAIN.scaling.increments_to_m(FEEDBACK.decode(msg.data).position_actual) * 1e3


def _mid_cut(msg: can.Message) -> bool:
    return (msg.arbitration_id == FEEDBACK.frame_id and len(msg.data) == FEEDBACK.length
            and _ram_mm(msg) > CUTTING_MM)


_starved = host_starved


def _retrying(tmp_path: Path, attempt: Callable[[Path], dict[str, Any] | None]
              ) -> tuple[dict[str, Any], Path]:
    """Run ``attempt`` (None: the host starved it) until it completes; its summary, folder."""
    for number in range(1, ATTEMPTS + 1):
        out = tmp_path / f"attempt{number}"
        summary = attempt(out)
        if summary is not None:
            return summary, out
        warnings.warn(f"attempt {number} of {ATTEMPTS}: the host starved the real-time session "
                      "(see its summary.json); running it again", stacklevel=2)
    pytest.skip(f"the host starved the real-time session in all {ATTEMPTS} attempts (faults "
                "of a starved host, or a process held up for "
                f"{STARVED_STALL_MS:g} ms or more; see {tmp_path}/attempt*/summary.json)")


def _assert_torn_down(summary: dict[str, Any], directory: Path) -> None:
    assert summary["process_group"] is not None
    assert group_members(summary["process_group"]) == []
    assert all(code is not None for code in summary["exit_codes"].values())
    if summary["interface"] == "unixcan":  # no stale sockets, no channel left
        assert not (directory / summary["channel"]).exists()


# ------------------------------------------------------------------------- a whole cycle
@pytest.mark.parametrize("transport", [
    "unixcan",
    pytest.param("vcan0", marks=[pytest.mark.vcan, pytest.mark.skipif(
        not vcan0_present(), reason="no SocketCAN vcan0 here (/sys/class/net/vcan0 missing); "
        "README 'Real-time bench sessions' says how to create it")]),
])
def test_a_machine_cycle_runs_in_real_time_across_two_processes_within_spec(
    transport: str, tmp_path: Path, unixcan_dir: Path
) -> None:
    bus = {"interface": "socketcan", "channel": "vcan0"} if transport == "vcan0" else {}

    def attempt(out: Path) -> dict[str, Any] | None:
        summary = run_session(_options(out, **bus), timeout_s=SESSION_TIMEOUT_S)
        _assert_torn_down(summary, unixcan_dir)
        failed = summary["faults"] or summary["missed_deadline_rate"] >= MAX_MISSED_RATE
        return None if failed and _starved(summary) else summary

    summary, out = _retrying(tmp_path, attempt)
    assert summary["faults"] == []
    assert summary["phase"] == "done"
    assert summary["machine_cycles_completed"] == 1
    assert summary["cut_speed_mean_mm_s"] == pytest.approx(100.0, rel=0.01)
    assert summary["return_speed_mean_mm_s"] == pytest.approx(200.0, rel=0.01)
    assert summary["main_moves"]["up"]["end_mm"] == pytest.approx(STROKE_MM, abs=2.0)
    assert summary["missed_deadline_rate"] < MAX_MISSED_RATE
    assert summary["emulator"]["drives"][0]["peak_cutting_force_n"] > 50e3  # metal was cut
    frames = list(can.LogReader(out / "can.log"))
    assert len(frames) == summary["log"]["frames"]
    assert summary["log"].get("receive_gaps", 0) == 0
    syncs = sum(1 for msg in frames if msg.arbitration_id == SYNC_COB_ID)
    assert syncs == summary["timing"]["cycles"]
    codec = load_contract().codec("CTRL_TIMING")
    timing = [codec.decode(bytes(msg.data)) for msg in frames
              if msg.arbitration_id == codec.frame_id]
    assert len(timing) == summary["timing"]["cycles"] // 100
    assert timing[-1].overruns <= summary["timing"]["overruns"]


# ---------------------------------------------------------------------- a process dies
def _until_mid_cut(session: RealtimeSession) -> bool:
    """Wait until the ram is cutting; False if the session failed first."""
    return session.wait_for_frame(_mid_cut, START_TIMEOUT_S) is not None


def test_killing_the_emulator_mid_cut_brings_the_firmware_to_its_safe_state(
    tmp_path: Path, unixcan_dir: Path
) -> None:
    # let the heartbeat consumer, not TPDO loss, see it
    config = FirmwareConfig(supervision=SupervisionConfig(feedback_loss_cycles=5000))
    killed: dict[Path, float] = {}

    def attempt(out: Path) -> dict[str, Any] | None:
        with RealtimeSession(_options(out, firmware=config,
                                      feedback_loss_cycles=None)) as session:
            if _until_mid_cut(session):
                killed[out] = time.time()
                session.kill("emulator")
                session.wait_child("firmware", SESSION_TIMEOUT_S)
        summary = session.stop()
        _assert_torn_down(summary, unixcan_dir)
        fault = summary["firmware"]["fault"] if summary["firmware"] else ""
        heard = out in killed and fault.startswith("node 1 (main) heartbeat lost")
        return None if not heard and _starved(summary) else summary

    summary, out = _retrying(tmp_path, attempt)
    assert out in killed, "the session did not reach the cut"
    assert summary["exit_codes"]["firmware"] == 1
    firmware = summary["firmware"]
    assert firmware["phase"] == "fault"
    assert firmware["fault"].startswith("node 1 (main) heartbeat lost")
    killed_s = killed[out]
    frames = [msg for msg in can.LogReader(out / "can.log") if msg.timestamp > killed_s]
    contract = load_contract()
    codecs = [contract.pdo("RPDO1", 1), contract.pdo("RPDO2", 2)]  # the cyclic commands
    commands: dict[int, list[tuple[float, int]]] = {codec.frame_id: [] for codec in codecs}
    for msg in frames:
        for codec in codecs:
            if msg.arbitration_id == codec.frame_id:
                word = codec.decode(msg.data).controlword
                commands[msg.arbitration_id].append((msg.timestamp, word))
    first_stop_s = min(t for t, word in commands[codecs[0].frame_id] if word == CMD_QUICK_STOP)
    assert 0.15 <= first_stop_s - killed_s <= 1.0  # heartbeat timeout 300 ms
    for frame_id, words in commands.items():  # from then on every command is a quick stop
        after = [word for t, word in words if t >= first_stop_s]
        assert after, f"no command to 0x{frame_id:03X} after the fault"
        assert set(after) == {CMD_QUICK_STOP}
    syncs_after = sum(1 for msg in frames if msg.arbitration_id == SYNC_COB_ID and
                      msg.timestamp >= first_stop_s)
    assert syncs_after > 100  # SYNC goes on while the quick stops run


def _read_object(session: RealtimeSession, node: int, index: int) -> int:
    """Expedited SDO upload of ``index``:0 from ``node``, over the session's bus."""
    asked_s = time.time()
    session.send(can.Message(arbitration_id=cob_id(FunctionCode.SDO_RX, node),
                             is_extended_id=False,
                             data=bytes([0x40, index & 0xFF, index >> 8, 0, 0, 0, 0, 0])))
    answer = session.wait_for_frame(
        lambda msg: msg.arbitration_id == cob_id(FunctionCode.SDO_TX, node)
        and msg.data[1:3] == index.to_bytes(2, "little") and msg.data[0] & 0xE0 == 0x40,
        timeout_s=5.0, since_s=asked_s)
    assert answer is not None, f"node {node} did not answer the SDO upload of 0x{index:04X}"
    return int.from_bytes(answer.data[4:8], "little", signed=True)


def _communication_loss_emcy(node: int) -> Callable[[can.Message], bool]:
    def matches(msg: can.Message) -> bool:
        return (msg.arbitration_id == cob_id(FunctionCode.EMCY, node) and len(msg.data) >= 2
                and int.from_bytes(msg.data[0:2], "little") in COMMUNICATION_LOSS)

    return matches


def _reaction_complete(session: RealtimeSession) -> bool:
    return all(state_from_statusword(_read_object(session, node, 0x6041)) is PowerState.FAULT
               for node in (1, 2))


def test_killing_the_firmware_mid_cut_makes_the_drives_stop_with_their_fault_reaction(
    tmp_path: Path, unixcan_dir: Path
) -> None:
    def attempt(out: Path) -> dict[str, Any] | None:
        with RealtimeSession(_options(out)) as session:
            if not _until_mid_cut(session):
                summary = session.stop()
                assert _starved(summary), f"the session did not reach the cut: {summary['faults']}"
                return None
            killed_s = time.time()
            session.kill("firmware")
            for node in (1, 2):
                emcy = session.wait_for_frame(_communication_loss_emcy(node), 5.0,
                                              since_s=killed_s)
                assert emcy is not None, f"node {node} sent no EMCY for the lost master"
                assert emcy.timestamp - killed_s < 1.0
                assert _read_object(session, node, 0x6041) & SW_FAULT
            standstill_inc_s = MAIN.scaling.m_to_increments(STANDSTILL_M_S)
            clock_s = time.monotonic()
            while ((abs(_read_object(session, 1, 0x606C)) > standstill_inc_s
                    or not _reaction_complete(session))
                   and time.monotonic() - clock_s < 5.0):
                pass  # each read waits for the drives' answers
            assert abs(_read_object(session, 1, 0x606C)) <= standstill_inc_s  # ram stopped
            assert _reaction_complete(session)  # both in FAULT, brakes on
        return session.stop()

    summary, _ = _retrying(tmp_path, attempt)
    drives = summary["emulator"]["drives"]
    assert [drive["power_state"] for drive in drives] == ["fault", "fault"]
    assert abs(drives[0]["velocity_m_s"]) < RINGING_M_S  # the ram rings on the brake, µm
    assert summary["exit_codes"]["firmware"] == -signal.SIGKILL
    _assert_torn_down(summary, unixcan_dir)


# -------------------------------------------------------------------- stopped by a signal
def _bench_until_running_then(sig: signal.Signals, out: Path) -> tuple[int, str]:
    """Start ``broach bench --realtime`` endless, send ``sig`` once it runs; its exit, output."""
    bench = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "bench", "--realtime", "--cycles", "0",
         "--out", str(out), "--interface", "unixcan", "--channel", _channel()],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )
    try:
        give_up_s = time.monotonic() + LOCK_TIMEOUT_S + START_TIMEOUT_S
        log = out / "can.log"
        while not (log.exists() and log.stat().st_size > 200_000):  # the machine is running
            assert time.monotonic() < give_up_s, "the session did not get going"
            try:
                code = bench.wait(0.1)
            except subprocess.TimeoutExpired:
                continue
            return code, bench.communicate()[0].decode(errors="replace")
        bench.send_signal(sig)
        output, _ = bench.communicate(timeout=SESSION_TIMEOUT_S)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait()
    return bench.returncode, output.decode(errors="replace")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_broach_bench_realtime_tears_the_session_down_cleanly(
    sig: signal.Signals, tmp_path: Path, unixcan_dir: Path
) -> None:
    outputs: dict[Path, tuple[int, str]] = {}

    def attempt(out: Path) -> dict[str, Any] | None:
        outputs[out] = _bench_until_running_then(sig, out)
        summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
        _assert_torn_down(summary, unixcan_dir)
        return None if summary["faults"] and _starved(summary) else summary

    summary, out = _retrying(tmp_path, attempt)
    exit_code, output = outputs[out]
    assert exit_code == 130, output
    assert summary["firmware"]["phase"] == "emergency stop"
    assert summary["stopped_by"] == "emergency stop requested"
    assert summary["exit_codes"] == {"emulator": 0, "firmware": 130}
    assert len(list(can.LogReader(out / "can.log"))) == summary["log"]["frames"]
