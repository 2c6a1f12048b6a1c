"""Instructions per control cycle of the lockstep machine cycle, counted by valgrind.

Wall-time ratios (``lockstep_stroke.py``) swing by several per cent on a shared machine; a
count of instructions does not: the same code, inputs and build give the same count whatever
else the machine is doing, so a hot-path change of 1 % shows. Two runs of the machine cycle of
``broach bench`` (every frame through python-can and the DBC codec, the trace recorded) go
under ``valgrind --tool=callgrind``, side by side, one ``--warmup`` + ``--cycles`` cycles
long and one ``--cycles`` longer; the difference over ``--cycles`` is the count per cycle,
start-up and the warm-up cancelled. Instructions are not time: a cache miss costs none,
so it ranks changes of the same kind, and ``lockstep_stroke.py`` stays the speed figure. The
first line says which build runs. Needs valgrind (Debian: ``apt install valgrind``); a few
minutes, most of them valgrind starting Python.

    python benchmarks/lockstep_instructions.py [--seed N] [--warmup K] [--cycles N]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys

from dbc import load_machine
from rig.build import build_kind
from rig.lockstep import BenchOptions, LockstepBench

COLLECTED = re.compile(r"Collected : (\d+)")


def run_cycles(seed: int, cycles: int) -> None:
    """The counted part: the first ``cycles`` cycles of the machine cycle, run as ``broach
    bench`` runs them (:meth:`LockstepBench.run`, the trace recorded)."""
    period_s = load_machine().bus.period_ns / 1e9
    bench = LockstepBench(BenchOptions(seed=seed, machine_cycle=True,
                                       duration_s=cycles * period_s))
    try:
        bench.run([])
    finally:
        bench.close()


def count_instructions(seed: int, warmup: int, cycle_counts: tuple[int, int]) -> list[int]:
    """Instructions of a whole run for each number of cycles, the runs side by side.

    Each run has one BLAS thread: the worker threads OpenBLAS starts with numpy spin-wait
    for a while whenever they wake, and valgrind counts their spinning, as many instructions
    as the scheduler happens to give them (up to 10^8 a run, a hundred thousand a cycle of
    the difference), while the lockstep loop calls no BLAS routine.
    """
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    runs = [subprocess.Popen(
        ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable,
         __file__, "--seed", str(seed), "--child", str(warmup + cycles)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
        for cycles in cycle_counts]
    counts: list[int] = []
    for run, cycles in zip(runs, cycle_counts, strict=True):
        _, err = run.communicate()
        found = COLLECTED.search(err)
        if run.returncode != 0 or found is None:
            raise SystemExit(f"the run of {cycles} cycles under valgrind failed "
                             f"(exit {run.returncode}):\n{err[-2000:]}")
        counts.append(int(found.group(1)))
    return counts


def main() -> None:
    """Count and print instructions per cycle (or, as ``--child``, run the cycles)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--warmup", type=int, default=3000,
                        help="cycles before the counted ones (homing and the first moves)")
    parser.add_argument("--cycles", type=int, default=2000, help="cycles counted")
    parser.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.warmup < 0 or args.cycles < 1:
        parser.error("--warmup must be >= 0 and --cycles >= 1")
    if args.child is not None:
        run_cycles(args.seed, args.child)
        return
    if shutil.which("valgrind") is None:
        parser.error("valgrind is not on PATH (Debian: apt install valgrind)")
    print(f"build: {build_kind()} (python -m rig.build)")
    # the same cycles once without valgrind first: numba's disk cache then holds every kernel
    # the runs call, and no run compiles one (after a change to a kernel's source, the runs
    # would compile it side by side, and the one that finds the other's cache counts less)
    run_cycles(args.seed, args.warmup + args.cycles)
    short, long = count_instructions(args.seed, args.warmup, (args.cycles, 2 * args.cycles))
    per_cycle = (long - short) / args.cycles
    print(f"lockstep machine cycle, seed {args.seed}, cycles {args.warmup + args.cycles} to "
          f"{args.warmup + 2 * args.cycles}:")
    print(f"  {per_cycle:,.0f} instructions per control cycle (valgrind --tool=callgrind)")


if __name__ == "__main__":
    main()
