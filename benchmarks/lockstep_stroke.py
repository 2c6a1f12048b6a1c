"""Lockstep speed of the stroke and of the full machine cycle, and the controller's compute.

Runs the main-axis stroke (one drive) and the full machine cycle (both drives, homing, clamp,
lift) of ``broach bench`` — every frame through python-can and the DBC codec, plants at
10 kHz — and prints × real time and µs per 1 ms control cycle for each; then replays the
controller's inputs from the stroke through decode → ASMPID → encode alone and prints its
median and p99 cost per cycle. Figures and ratios measured in one run.

The ratios to the skeleton bench (``../shared/bench/skeleton_lockstep.py``, DESIGN §8) come
from runs that alternate with the skeleton's in this process, each bench run divided by the
geometric mean of the skeleton runs on either side, so that the load of a shared machine
cancels; the best of ``--repeat`` is printed with the range. The cost per part of one machine
cycle (drives, firmware, trace, logger, and the lockstep bus inside the drives' and the
firmware's calls) is timed around each part's calls, which adds a little to every part; on
the pure build only (the compiled build's methods cannot be wrapped). The first line says
which build runs (setup.py: ``BROACH_COMPILE=1`` at install compiles the hot path).

    python benchmarks/lockstep_stroke.py [--seed N] [--repeat K]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

from controller_fw.control.asmpid import Asmpid
from controller_fw.control.base import Setpoint
from dbc import load_contract, load_machine
from rig.build import build_kind
from rig.lockstep import BenchOptions, LockstepBench, run_bench
from transports.lockstep import LockstepBus

SKELETON_PATH = Path(__file__).resolve().parents[2] / "shared" / "bench" / "skeleton_lockstep.py"
SKELETON_CYCLES = 10_000
SKELETON_REPEAT = 2
PARTS = ("drives", "firmware", "bus", "trace", "logger")


def controller_compute_us(samples: list[tuple[float, float, float, int]]) -> list[float]:
    """Time decode TPDO1 → ASMPID update → encode RPDO1 per cycle, µs."""
    contract = load_contract()
    main = load_machine().axis("main")
    tpdo1 = contract.pdo("TPDO1", main.node_id)
    rpdo1 = contract.pdo("RPDO1", main.node_id)
    ctl = Asmpid()
    inc_per_mm = 200_000.0
    frames = [tpdo1.encode((0x1637, round(pos * inc_per_mm), 100)) for _, _, pos, _ in samples]
    timings: list[float] = []
    prev_mm = samples[0][2]
    clock = time.perf_counter_ns
    for (ref_mm, ref_v, _, _), data in zip(samples, frames, strict=True):
        start = clock()
        position_inc = tpdo1.decode(data).position_actual
        position_mm = position_inc / inc_per_mm
        velocity = (position_mm - prev_mm) / 1e-3
        prev_mm = position_mm
        out = ctl.update(Setpoint(ref_mm, ref_v, 0.0), position_mm, velocity, 1e-3)
        rpdo1.encode((0x000F, round(out.torque_permille)))
        timings.append((clock() - start) / 1e3)
    return timings


def load_skeleton(path: Path = SKELETON_PATH) -> ModuleType | None:
    """The skeleton bench as a module, or None when it is not there."""
    spec = importlib.util.spec_from_file_location("skeleton_lockstep", path)
    if spec is None or spec.loader is None or not path.is_file():
        return None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def skeleton_ratios(skeleton: ModuleType, seed: int, repeat: int) -> dict[str, list[float]]:
    """Machine cycle and stroke × real time over the skeleton's, run alternately."""
    def skeleton_factor() -> float:
        factor: float = skeleton.realtime_factor(SKELETON_CYCLES, SKELETON_REPEAT)
        return factor

    ratios: dict[str, list[float]] = {"machine cycle": [], "stroke": []}
    before = skeleton_factor()
    for _ in range(max(repeat, 1)):
        for name in ratios:
            factor = run_bench(BenchOptions(seed=seed, machine_cycle=name == "machine cycle"))
            after = skeleton_factor()
            ratios[name].append(factor.summary["realtime_factor"] / (before * after) ** 0.5)
            before = after
    return ratios


class _PartTimer:
    """Wall time per part of a bench's cycle: each part's calls timed, a part's time inside
    another's (the bus inside the drives' and the firmware's) counted to the inner part."""

    def __init__(self) -> None:
        self.ns = dict.fromkeys(PARTS, 0)
        self._stack: list[tuple[str, int]] = []

    def wrap(self, part: str, call: Callable[..., Any]) -> Callable[..., Any]:
        """``call`` timed as ``part``."""
        clock, stack, totals = time.perf_counter_ns, self._stack, self.ns

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = clock()
            stack.append((part, start))
            try:
                return call(*args, **kwargs)
            finally:
                stack.pop()
                spent = clock() - start
                totals[part] += spent
                if stack:
                    totals[stack[-1][0]] -= spent

        return timed


def part_costs_us(seed: int) -> dict[str, float]:
    """µs per control cycle of each part of the machine cycle (timed as it runs)."""
    bench = LockstepBench(BenchOptions(seed=seed, machine_cycle=True))
    timer = _PartTimer()
    fw, trace = bench.firmware, bench.trace
    for name in ("sync", "cycle"):
        setattr(fw, name, timer.wrap("firmware", getattr(fw, name)))
    for drive in bench.drives:
        drive.service = timer.wrap("drives", drive.service)  # type: ignore[method-assign]
    for name in ("sample_plant", "record"):
        setattr(trace, name, timer.wrap("trace", getattr(trace, name)))
    for bus in bench.buses:
        assert isinstance(bus, LockstepBus)
        for name in ("send", "recv"):
            setattr(bus, name, timer.wrap("bus", getattr(bus, name)))
    bench.log_bus.drain = timer.wrap("logger", bench.log_bus.drain)  # type: ignore[method-assign]
    try:
        bench.run([])
    finally:
        bench.close()
    return {part: ns / 1e3 / max(bench.cycles, 1) for part, ns in timer.ns.items()}


def main() -> None:
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=1,
                        help="stroke runs (best is kept) and ratio rounds")
    args = parser.parse_args()
    print(f"build: {build_kind()} (python -m rig.build)")
    best = None
    for _ in range(max(args.repeat, 1)):
        result = run_bench(BenchOptions(seed=args.seed))
        if best is None or result.summary["wall_s"] < best.summary["wall_s"]:
            best = result
    assert best is not None
    s = best.summary
    cycle = run_bench(BenchOptions(seed=args.seed, machine_cycle=True)).summary
    trace = best.trace
    samples = list(zip(trace.column("ref_position_mm"), trace.column("ref_velocity_mm_s"),
                       trace.column("position_mm"), [0] * trace.rows, strict=True))
    timings = sorted(controller_compute_us(samples))
    p99 = timings[int(0.99 * (len(timings) - 1))]
    print(f"lockstep stroke: {s['simulated_s']:.2f} s simulated in {s['wall_s']:.2f} s wall")
    print(f"  speed                 {s['realtime_factor']:.1f} x real time "
          f"(goal 50x, floor 20x: {s['realtime_factor'] / 20:.2f} of the floor)")
    print(f"  per control cycle     {s['us_per_cycle']:.1f} us (1000 us of machine time)")
    print(f"lockstep machine cycle (both drives): {cycle['simulated_s']:.2f} s simulated in "
          f"{cycle['wall_s']:.2f} s wall")
    print(f"  speed                 {cycle['realtime_factor']:.1f} x real time "
          f"(goal 50x, floor 20x: {cycle['realtime_factor'] / 20:.2f} of the floor)")
    print(f"  per control cycle     {cycle['us_per_cycle']:.1f} us")
    if build_kind() == "pure":
        costs = part_costs_us(args.seed)
        print("  per part, us per cycle (timed around each part's calls):  " + ", ".join(
            f"{part} {costs[part]:.1f}" for part in PARTS))
    else:  # a compiled class's methods cannot be wrapped in a timer
        print("  per part: measured on the pure build only (python -m rig.build --clean)")
    print(f"controller compute (decode + ASMPID + encode) over {len(timings)} cycles:")
    print(f"  median {statistics.median(timings):.2f} us, p99 {p99:.2f} us "
          f"(target <= 50 us median: {statistics.median(timings) / 50:.3f} of it)")
    skeleton = load_skeleton()
    if skeleton is None:
        print(f"ratios to the skeleton: not measured ({SKELETON_PATH} not found)")
        return
    ratios = skeleton_ratios(skeleton, args.seed, args.repeat)
    print(f"ratio to the skeleton (alternating in this process, best of {args.repeat}):")
    for name, goal in (("machine cycle", 1.0), ("stroke", 1.5)):
        values = ratios[name]
        print(f"  {name:14s} {max(values):.3f}x (range {min(values):.3f}-{max(values):.3f}, "
              f"goal >= {goal:g}x)")


if __name__ == "__main__":
    main()
