"""Lockstep speed of the stroke and of the full machine cycle, and the controller's compute.

Runs the main-axis stroke (one drive) and the full machine cycle (both drives, homing, clamp,
lift) of ``broach bench`` — every frame through python-can and the DBC codec, plants at
10 kHz — and prints × real time and µs per 1 ms control cycle for each; then replays the
controller's inputs from the stroke through decode → ASMPID → encode alone and prints its
median and p99 cost per cycle. Figures and ratios measured in one run.

    python benchmarks/lockstep_stroke.py [--seed N] [--repeat K]
"""

from __future__ import annotations

import argparse
import statistics
import time

from controller_fw.control.asmpid import Asmpid
from controller_fw.control.base import Setpoint
from dbc import load_contract, load_machine
from tools.bench import BenchOptions, run_bench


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


def main() -> None:
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=1, help="stroke runs (best is kept)")
    args = parser.parse_args()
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
    print(f"controller compute (decode + ASMPID + encode) over {len(timings)} cycles:")
    print(f"  median {statistics.median(timings):.2f} us, p99 {p99:.2f} us "
          f"(target <= 50 us median: {statistics.median(timings) / 50:.3f} of it)")


if __name__ == "__main__":
    main()
