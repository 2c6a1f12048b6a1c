"""The 1 kHz loop across processes: SYNC jitter, missed deadlines and late TPDOs.

Runs a real-time bench session (``broach emulate`` and ``broach control`` as separate
processes, the machine cycling without end) for ``--seconds`` and prints the firmware's timing
figures against the goals of DESIGN §8: SYNC jitter p99 ≤ 100 µs, missed deadlines ≤ 0.01 %,
SYNC to all TPDOs p99 ≤ 250 µs (the drives' answer) and ``firmware cycle()`` p99 ≤ 100 µs
(from the TPDOs read to the commands written; the telemetry sent after it is timed apart);
and how many SYNCs the drives sampled late (after the SYNC's time on the bus: their plants
wait for an expected SYNC, so only one earlier than expected, or read after they stopped
waiting) and how many expected SYNCs their plants stopped waiting for (none came within
0.8 ms).
The loop keeps running through a fault (the axes then stand quick-stopped), so that the
figures always cover the whole time; the faults are printed at the end.

Usage::

    python benchmarks/realtime_loop.py [--seconds 60] [--interface unixcan] [--channel C]
                                       [--pin] [--out DIR] [--poll-idle-cpus]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

from controller_fw.config import FirmwareConfig
from rig.cpu_plan import CpuPlanError, describe_plan
from rig.session import SessionOptions, run_session
from transports.clock import Histogram

GOAL_P99_US: Final = 100
GOAL_MISS_RATE: Final = 0.0001
GOAL_TPDO_P99_US: Final = 250
GOAL_CYCLE_P99_US: Final = 100


def _verdict(ok: bool) -> str:
    return "meets the goal" if ok else "misses the goal"


def report(summary: dict[str, Any], seconds: float) -> list[str]:
    """The lines the benchmark prints."""
    timing = summary["timing"]
    emulator = summary["emulator"] or {}
    system = summary["system"]
    lines = [
        f"1 kHz loop across processes on {summary['interface']}:{summary['channel']}, "
        f"{seconds:g} s, {system['cpus']} CPUs",
        f"firmware scheduling  {_grant(system['firmware_scheduling'])}",
        f"emulator scheduling  {_grant(system['emulator_scheduling'])}",
        f"CPUs                 {describe_plan(system.get('cpu_plan'))}",
        f"idle CPUs            {_idle(system.get('idle_poll_cpus'))}",
    ]
    qlen = system["unix_max_dgram_qlen"]
    if qlen:
        lines.append(f"unix datagram queue  {qlen['note']}")
    lines += [
        f"SYNC period jitter   {Histogram.describe(timing, 'sync_jitter')}",
        f"SYNC lateness        {Histogram.describe(timing, 'sync_lateness')}",
        f"SYNC to all TPDOs    {Histogram.describe(timing, 'tpdo_wait')}",
        f"firmware cycle()     {Histogram.describe(timing, 'compute')}",
        f"telemetry after it   {Histogram.describe(timing, 'telemetry')}",
    ]
    if emulator:
        lines.append(f"emulator SYNC read   {Histogram.describe(emulator, 'sync_receive')}")
        lines.append(f"emulator samples     {_late_samples(emulator)}")
        if emulator.get("spin_ms") is not None:
            lines.append(f"emulator busy-polls  ±{emulator['sync_spin_us']} µs around each "
                         f"expected SYNC: {emulator['spin_ms']} ms of CPU time in "
                         f"{seconds:g} s ({emulator['spin_ms'] / (10 * seconds):.1f} % of a CPU)")
    missed = timing["overruns"]
    rate = timing["missed_deadline_rate"]
    lines += [
        f"deadlines {timing['deadlines']}, missed {missed} ({100 * rate:.3f} %: "
        f"{timing['skipped_syncs']} SYNC slots skipped, longest run "
        f"{timing['max_consecutive_overruns']}), cycles with a late or missing TPDO "
        f"{timing['missed_tpdo_cycles']}",
    ]
    for node, counts in timing["tpdo"].items():
        lines.append(f"  node {node} TPDO1: on time {counts['on_time']}, late {counts['late']}, "
                     f"missing {counts['missing']}")
    lines += [
        f"goal p99 jitter <= {GOAL_P99_US} µs: {timing['sync_jitter_p99_us']} µs, "
        f"{_verdict(timing['sync_jitter_p99_us'] <= GOAL_P99_US)}",
        f"goal misses <= {100 * GOAL_MISS_RATE:g} %: {100 * rate:.3f} %, "
        f"{_verdict(rate <= GOAL_MISS_RATE)}",
        f"goal SYNC to all TPDOs p99 <= {GOAL_TPDO_P99_US} µs: {timing['tpdo_wait_p99_us']} µs, "
        f"{_verdict(timing['tpdo_wait_p99_us'] <= GOAL_TPDO_P99_US)}",
        f"goal firmware cycle() p99 <= {GOAL_CYCLE_P99_US} µs: {timing['compute_p99_us']} µs, "
        f"{_verdict(timing['compute_p99_us'] <= GOAL_CYCLE_P99_US)}",
        f"machine cycles completed {summary['machine_cycles_completed']}, faults: "
        f"{', '.join(summary['faults']) or 'none'}",
    ]
    return lines


def _late_samples(emulator: dict[str, Any]) -> str:
    late = emulator.get("late_samples")
    if late is None:  # an emulator that does not count them
        return "late samples not counted"
    text = (f"{late} SYNCs sampled late (a plant already past the SYNC's time), "
            f"latest by {emulator.get('max_sample_late_us', 0)} µs")
    given_up = emulator.get("sync_waits_given_up")
    if given_up is not None:  # an emulator whose plants wait for SYNC
        text += f"; waits for an expected SYNC given up {given_up}"
    return text


def _idle(cpus: list[int] | None) -> str:
    if not cpus:
        return "halt (the system's own idle)"
    return f"polled, not halted: CPUs {', '.join(map(str, cpus))} (--poll-idle-cpus)"


def _grant(grant: dict[str, Any] | None) -> str:
    if not grant:
        return "unknown"
    parts = [f"SCHED_FIFO {grant['sched_fifo_priority']}"
             if grant["sched_fifo_priority"] is not None else "SCHED_OTHER"]
    if grant.get("cpus"):
        parts.append(f"CPUs {grant['cpus']}")
    if grant.get("memory_locked"):
        parts.append("memory locked")
    if grant.get("cpu_latency_limit_us") is not None:
        parts.append(f"CPU wake-up latency <= {grant['cpu_latency_limit_us']} µs")
    return ", ".join(parts + list(grant.get("notes", [])))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the session and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the run")
    parser.add_argument("--interface", default=None, help="default: vcan0 if present, else unixcan")
    parser.add_argument("--channel", default=None)
    parser.add_argument("--pin", action="store_true",
                        help="give the firmware the last CPU to itself: the emulator and the "
                        "recorder run on the others, and --poll-idle-cpus keeps only the "
                        "firmware's CPU from halting (rig.cpu_plan)")
    parser.add_argument("--out", type=Path, default=None, help="run folder (default: temporary)")
    parser.add_argument("--poll-idle-cpus", action="store_true",
                        help="keep the CPUs (with --pin: the firmware's) from halting when "
                        "idle (rig.idle_poll)")
    args = parser.parse_args(argv)
    firmware_cpu = max(os.sched_getaffinity(0)) if args.pin else None
    through = ("--run-through-faults",)  # a fault (a starved host) must not end the measurement
    with tempfile.TemporaryDirectory(prefix="realtime-loop-") as scratch:
        options = SessionOptions(
            out_dir=args.out or Path(scratch), interface=args.interface, channel=args.channel,
            firmware=FirmwareConfig(cycles=0), duration_s=args.seconds,
            control_args=through, poll_idle_cpus=args.poll_idle_cpus, firmware_cpu=firmware_cpu,
        )
        try:
            summary = run_session(options, timeout_s=args.seconds + 120.0)
        except CpuPlanError as exc:  # --pin on a machine with one CPU
            parser.error(str(exc))
    if summary["timing"] is None:
        print("the firmware wrote no timing; faults:", ", ".join(summary["faults"]))
        return 1
    print("\n".join(report(summary, args.seconds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
