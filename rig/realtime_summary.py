"""The figures of a real-time bench session: its summary.json, and whether the host starved it.

The summary joins what each part wrote: the firmware's figures and the loop's timing
(``firmware.json``), the drives' states and EMCYs (``emulator.json``), the speeds measured
from the cutting axis's cyclic feedback positions in the CAN log, and what the system
permitted.
An EMCY counts as a fault of the run when the drive sent it before the controller's loop
ended; those after it (the drives noticing the controller is gone) are listed apart.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from dbc import MachineDescription, contract_for
from dbc.cia301 import SYNC_COB_ID
from dbc.emcy import emcy_meaning
from rig.log_io import LogError, read_log
from rig.procs import vcan0_present
from rig.realtime_log import axis_moves_from_log

TIMING_KEYS: Final = (
    "cycles", "deadlines", "overruns", "missed_deadline_rate", "missed_tpdo_cycles",
    "sync_jitter_p50_us", "sync_jitter_p99_us", "sync_jitter_p999_us", "sync_jitter_max_us",
    "sync_lateness_p99_us", "compute_p50_us", "compute_max_us",
)
EXPECTED_EXIT: Final = {"firmware": (0, 130), "emulator": (0,), "dashboard": (0, 130, -15)}


def _load(path: Path) -> dict[str, Any] | None:
    try:
        loaded: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return loaded


def _emcy(emulator: dict[str, Any] | None, end_ns: int | None) -> tuple[list[str], list[str]]:
    during: list[str] = []
    after: list[str] = []
    for drive in (emulator or {}).get("drives", []):
        for entry in drive.get("emcy", []):
            if entry["code"] == 0:
                continue
            text = f"node {drive['node_id']} EMCY 0x{entry['code']:04X} {entry['meaning']}"
            late = end_ns is not None and entry["monotonic_ns"] > end_ns
            (after if late else during).append(text)
    return during, after


def _emcy_from_log(log_path: Path, machine: MachineDescription,
                   wall_s: float | None) -> tuple[list[str], list[str]]:
    """The EMCYs of external drives as the CAN log has them: those sent while the
    controller's loop ran, and those after it (the log's clock is the bus's, so the end is the
    loop's length after its first SYNC)."""
    during: list[str] = []
    after: list[str] = []
    if not log_path.exists():
        return during, after
    contract = contract_for(machine)
    codecs = {codec.frame_id: (axis.node_id, codec) for axis in machine.axes
              for codec in (contract.pdo("EMCY", axis.node_id),)}
    first_sync_s: float | None = None
    try:
        frames = list(read_log(log_path))
    except LogError:
        return during, after
    for msg in frames:
        if msg.arbitration_id == SYNC_COB_ID and first_sync_s is None:
            first_sync_s = msg.timestamp
        found = codecs.get(msg.arbitration_id)
        if found is None or len(msg.data) != found[1].length:
            continue
        node_id, codec = found
        code = codec.decode(msg.data).error_code
        if code == 0:
            continue
        text = f"node {node_id} EMCY 0x{code:04X} {emcy_meaning(code)}"
        late = (wall_s is not None and first_sync_s is not None
                and msg.timestamp - first_sync_s > wall_s)
        (after if late else during).append(text)
    return during, after


@dataclass(frozen=True)
class SessionFacts:
    """What a session knows of itself when it ends, for its summary.

    Attributes:
        out_dir: the run folder, holding the children's files and the CAN log.
        interface, channel: the bus.
        machine: the machine the session ran.
        cycles_requested: machine cycles asked for (0: until stopped).
        external_drives: the drives were not the session's own emulator.
        qlen: the queue-depth change on the host (as its ``as_dict()``), None if none.
        exit_codes, pids: the children's, by name.
        process_group: the children's process group.
        notes: what the session noted (refused requests, stale sockets removed).
        idle_poll_cpus: the CPUs kept from halting when idle (:mod:`rig.idle_poll`), None if
            none were.
        cpu_plan: which CPUs the parts ran on (:meth:`rig.cpu_plan.CpuPlan.as_dict`), None if
            not told.
    """

    out_dir: Path
    interface: str
    channel: str
    machine: MachineDescription
    cycles_requested: int
    external_drives: bool
    qlen: dict[str, object] | None
    exit_codes: dict[str, int | None]
    pids: dict[str, int]
    process_group: int | None
    notes: list[str]
    idle_poll_cpus: list[int] | None = None
    cpu_plan: dict[str, Any] | None = None


def session_summary(session: SessionFacts, recorder: dict[str, Any]) -> dict[str, Any]:
    """The session's summary from its children's files and its own observations."""
    out = session.out_dir
    firmware_file = _load(out / "firmware.json")
    emulator = _load(out / "emulator.json")
    firmware = firmware_file["firmware"] if firmware_file else None
    timing = firmware_file["realtime"] if firmware_file else None
    exit_codes = session.exit_codes
    faults: list[str] = []
    if firmware is None:
        faults.append("the firmware wrote no summary (it did not end by itself)")
    elif firmware["phase"] == "fault":
        faults.append(f"firmware: {firmware['fault']}")
    external = session.external_drives
    if emulator is None and not external:
        faults.append("the emulator wrote no summary (it did not end by itself)")
    if external:
        during, after = _emcy_from_log(out / "can.log", session.machine,
                                       timing["wall_s"] if timing else None)
    else:
        during, after = _emcy(emulator, timing["end_monotonic_ns"] if timing else None)
    faults += during
    for name, code in exit_codes.items():
        if code not in EXPECTED_EXIT.get(name, (0,)):
            faults.append(f"{name} ended with exit code {code}")
    summary: dict[str, Any] = {
        "mode": "realtime", "interface": session.interface, "channel": session.channel,
        "cycles_requested": session.cycles_requested,
        "drives": "external" if external else "emulated",
        "phase": firmware["phase"] if firmware else None,
        "machine_cycles_completed": firmware["machine_cycles_completed"] if firmware else 0,
        "stopped_by": timing["stopped_by"] if timing else None,
    }
    summary |= _speeds(out / "can.log", session.machine)
    summary |= {key: timing[key] for key in TIMING_KEYS} if timing else {}
    summary |= {
        "faults": faults,
        "emcy_after_controller_stopped": after,
        "host_stalls": host_stalls(timing, emulator),
        "system": {
            "cpus": os.cpu_count(), "vcan0_present": vcan0_present(),
            "unix_max_dgram_qlen": session.qlen,
            "idle_poll_cpus": session.idle_poll_cpus,
            "cpu_plan": session.cpu_plan,
            "firmware_scheduling": timing["scheduling"] if timing else None,
            "emulator_scheduling": emulator["scheduling"] if emulator else None,
        },
        "log": recorder | {"files": sorted(p.name for p in out.glob("can.*"))},
        "exit_codes": exit_codes,
        "pids": session.pids,
        "process_group": session.process_group,
        "notes": session.notes,
        "timing": timing,
        "firmware": firmware,
        "emulator": emulator,
    }
    return summary


def _speeds(log_path: Path, machine: MachineDescription) -> dict[str, Any]:
    nan = float("nan")
    # the log has the drives' encoder positions only: the ripple is the encoder's (lockstep
    # runs give the true ram's and the 20 ms averaged one too, rig.summary)
    figures: dict[str, Any] = {"cut_speed_mean_mm_s": nan, "cut_speed_ripple_encoder_pct": nan,
                               "return_speed_mean_mm_s": nan, "main_moves": {}}
    axis = machine.cutting_axis
    if not log_path.exists() or axis is None:
        return figures
    try:
        moves = axis_moves_from_log(log_path, machine, axis)
    except (LogError, ValueError) as exc:
        figures["main_moves_error"] = str(exc)
        return figures
    if "up" in moves:
        figures["cut_speed_mean_mm_s"] = moves["up"].plateau_speed_mm_s
        figures["cut_speed_ripple_encoder_pct"] = moves["up"].plateau_ripple_pct
    if "down" in moves:
        figures["return_speed_mean_mm_s"] = moves["down"].plateau_speed_mm_s
    figures["main_moves"] = {name: move.as_dict() for name, move in moves.items()}
    return figures


STARVED_FAULTS = ("consecutive missed deadlines", "RPDO timeout", "SYNC lost", "heartbeat lost",
                  "no cyclic TPDO", "0x8130", "0x8700", "0x8250")
"""Faults that say the host did not let a session run, rather than a defect: missed deadlines,
TPDOs or heartbeats missing at the firmware, and the drives' watchdogs (master heartbeat
0x8130, SYNC 0x8700, RPDO deadline 0x8250)."""
STARVED_STALL_MS: Final = 5.0
"""A stall this long in either process starves the session: five periods is where the
firmware's following-error supervision (5 cycles) can trip, while on a real-time host the
longest is well under one period (DESIGN §8)."""


def host_stalls(timing: dict[str, Any] | None, emulator: dict[str, Any] | None
                ) -> dict[str, float | None]:
    """The longest time each process was held up: the firmware's longest run of missed
    deadlines and the emulator's longest gap between services, ms (None: not reported)."""
    firmware_ms = None
    if timing:
        firmware_ms = timing["max_consecutive_overruns"] * timing["period_us"] / 1e3
    emulator_ms = None
    if emulator and emulator.get("max_service_gap_us") is not None:
        emulator_ms = emulator["max_service_gap_us"] / 1e3
    return {"firmware_longest_missed_ms": firmware_ms, "emulator_longest_gap_ms": emulator_ms}


def host_starved(summary: dict[str, Any]) -> bool:
    """Whether a session that failed did so because the host did not let it run.

    Its own figures say so: a fault of the kinds a starved host causes
    (:data:`STARVED_FAULTS`), or one of the processes held up for :data:`STARVED_STALL_MS` or
    more during the session.
    """
    faults = summary.get("faults") or []
    if any(mark in fault for fault in faults for mark in STARVED_FAULTS):
        return True
    stalls = summary.get("host_stalls") or {}
    return any(ms is not None and ms >= STARVED_STALL_MS for ms in stalls.values())
