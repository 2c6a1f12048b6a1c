"""Keeps one CPU from halting when it has nothing to run (``python -m rig.idle_poll CPU``).

A CPU with nothing to run halts until its next interrupt, and waking it takes time. On a
bare-metal bench the CPU wake-up latency request every real-time process of a session makes
(PM QoS, ``/dev/cpu_dma_latency``) keeps that short; a virtual machine's vCPU without a cpuidle
driver halts into its host whatever the request says, and takes tens of µs to resume: on every
frame a process asleep in its receive has to wake for, and on every wake-up one CPU sends
another. This program spins on its CPU at ``SCHED_IDLE``, so that the CPU never halts, as the
kernel's ``idle=poll`` would: it runs only when nothing else wants the CPU and gives way to any
other task at once. It costs that CPU's idle time (power and heat), and ends with its parent
(the session) or on SIGTERM, with exit code 0.
"""

from __future__ import annotations

import argparse
import os
import signal
from collections.abc import Sequence
from types import FrameType

from rig.procs import die_with_parent

READY: str = "polling"
"""The line printed once the spinner runs at ``SCHED_IDLE`` on its CPU."""


def available() -> str | None:
    """Why idle polling cannot run here (it needs Linux's ``SCHED_IDLE`` and CPU affinity),
    None when it can."""
    if not hasattr(os, "SCHED_IDLE") or not hasattr(os, "sched_setaffinity"):
        return "idle polling needs Linux (SCHED_IDLE and CPU affinity)"
    return None


def _stop(signum: int, frame: FrameType | None) -> None:
    # at once, without the interpreter's shutdown: at SCHED_IDLE on a CPU kept busy by other
    # work the spinner gets a few ms of CPU a second, too little for a whole shutdown before
    # the session's SIGKILL (it has nothing to flush: its one line went out at start)
    os._exit(0)


def main(argv: Sequence[str] | None = None) -> int:
    """Spin on the CPU given at ``SCHED_IDLE`` until SIGTERM or the parent's end."""
    parser = argparse.ArgumentParser(prog="python -m rig.idle_poll",
                                     description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("cpu", type=int, help="the CPU to keep awake")
    parser.add_argument("--parent-pid", type=int, default=None,
                        help="end when this process (the session) ends")
    args = parser.parse_args(argv)
    problem = available()
    if problem is not None:
        parser.error(problem)
    if args.cpu not in os.sched_getaffinity(0):
        parser.error(f"CPU {args.cpu} is not one this process may run on: "
                     f"{sorted(os.sched_getaffinity(0))}")
    if args.parent_pid is not None:
        die_with_parent(args.parent_pid)
    signal.signal(signal.SIGTERM, _stop)
    os.sched_setaffinity(0, {args.cpu})
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    print(READY, flush=True)
    while True:
        pass


if __name__ == "__main__":
    raise SystemExit(main())
