"""Inject a fault in the middle of a cut and measure, from the bus, what follows."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from hil_tests.rig import Rig

MID_CUT_MM = 400.0
STANDSTILL_MM_PER_10MS = 0.005
SAFE_STATES = ("switch on disabled", "fault", "quick stop active", "fault reaction active")


@dataclass
class Outcome:
    """What the bus showed after the fault."""

    stopped: bool
    seconds_to_standstill: float
    travel_mm: float
    peak_position_mm: float
    emcy: dict[int, list[int]] = field(default_factory=dict)
    states: dict[int, str | None] = field(default_factory=dict)
    step_name: str | None = None


def run_to_mid_cut(rig: Rig, timeout_s: float = 30.0) -> None:
    """Run until the ram is 400 mm up its cut."""
    cut_step, _ = rig.machine.stroke_steps()
    cutting = rig.machine.cutting_axis
    assert cutting is not None, f"{rig.machine.name} has no cutting axis"

    def mid_cut(r: Rig) -> bool:
        return (r.model.step == cut_step
                and (r.drive(cutting.node_id).position_mm or 0.0) > MID_CUT_MM)

    assert rig.run_until(mid_cut, timeout_s), "the cut was not reached"


def inject_and_watch(rig: Rig, inject: Callable[[], None], timeout_s: float = 3.0,
                     settle_s: float = 0.3) -> Outcome:
    """Inject, then run until every axis is in a safe state and the ram stands still."""
    start_s = rig.now_s()
    start_mm = rig.ram_position_mm()
    nodes = [axis.node_id for axis in rig.machine.axes]
    emcy_before = {n: rig.drive(n).emcy_count for n in nodes}
    inject()
    last = [start_mm, start_mm]
    stopped_at: list[float] = []

    def safe_and_still(r: Rig) -> bool:
        position = r.ram_position_mm()
        last[1] = max(last[1], position)
        moving = abs(position - last[0]) > STANDSTILL_MM_PER_10MS
        last[0] = position
        states_safe = all(r.drive_state(n) in SAFE_STATES for n in nodes)
        if moving or not states_safe:
            stopped_at.clear()
            return False
        if not stopped_at:
            stopped_at.append(r.now_s())
        return r.now_s() - stopped_at[0] >= settle_s

    stopped = rig.run_until(safe_and_still, timeout_s)
    snap = rig.snapshot()
    emcy = {}
    for view in snap.drives:
        new = view.emcy_count - emcy_before[view.node_id]
        emcy[view.node_id] = [e.code for e in reversed(view.emcy_history[:new])] if new else []
    end_mm = rig.ram_position_mm()
    return Outcome(
        stopped=stopped,
        seconds_to_standstill=(stopped_at[0] - start_s) if stopped_at else float("inf"),
        travel_mm=end_mm - start_mm,
        peak_position_mm=last[1],
        emcy=emcy,
        states={n: rig.drive_state(n) for n in (1, 2)},
        step_name=snap.machine.step_name,
    )
