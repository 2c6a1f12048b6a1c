"""The machine cycle of DESIGN §1 as a sequence of steps, one call per control cycle.

A cycle: clamp, lift down, engage, cut (main axis up at cutting speed), retrieve (lift up
part way), return (main axis down at return speed), unclamp, lift up. Every move is planned
once, when the sequencer is built; a step ends when its moves are done and its input
condition holds. Pause and resume scale the plan's time with a feed rate that ramps between
0 and 1 (a feed hold), so the axes slow down along their paths instead of stopping dead.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from controller_fw.config import FirmwareConfig
from controller_fw.trajectory import Move, Segment

FEED_RAMP_S = 0.2
START_TOLERANCE_M = 0.0005


@dataclass(frozen=True)
class Step:
    """One step: optional moves of each axis, an output to set, an input to wait for."""

    name: str
    main: Segment | None = None
    lift: Segment | None = None
    clamp: bool | None = None
    dwell_s: float = 0.0

    @cached_property
    def duration_s(self) -> float:
        """Planned duration: the longest move or the dwell."""
        durations = [self.dwell_s]
        durations += [s.duration_s for s in (self.main, self.lift) if s is not None]
        return max(durations)


@dataclass(frozen=True, slots=True)
class Reference:
    """Position m, velocity m/s, acceleration m/s² of one axis at one instant."""

    position_m: float
    velocity_m_s: float
    acceleration_m_s2: float


def machine_cycle(config: FirmwareConfig) -> list[Step]:
    """The steps of one machine cycle (or of the main stroke alone without a lift)."""
    stroke, cycle = config.stroke, config.cycle
    bottom, top = stroke.bottom_m, stroke.bottom_m + stroke.stroke_m
    if config.lift is None:
        return [
            Step("settle", dwell_s=stroke.settle_s),
            Step("cut", main=Move("cut", bottom, top, stroke.cut)),
            Step("top_dwell", dwell_s=stroke.top_dwell_s),
            Step("return", main=Move("return", top, bottom, stroke.ret)),
            Step("bottom_dwell", dwell_s=stroke.bottom_dwell_s),
        ]
    park, down, retrieve = cycle.lift_park_m, cycle.lift_down_m, cycle.lift_retrieve_m
    return [
        Step("clamp", clamp=True, dwell_s=cycle.clamp_dwell_s),
        Step("lift_down", lift=Move("lift_down", park, down, cycle.lift)),
        Step("engage", dwell_s=max(cycle.engage_s, stroke.settle_s)),
        Step("cut", main=Move("cut", bottom, top, stroke.cut)),
        Step("retrieve", lift=Move("retrieve", down, retrieve, cycle.lift),
             dwell_s=stroke.top_dwell_s),
        Step("return", main=Move("return", top, bottom, stroke.ret)),
        Step("unclamp", clamp=False, dwell_s=max(stroke.bottom_dwell_s, cycle.clamp_dwell_s)),
        Step("lift_up", lift=Move("lift_up", retrieve, park, cycle.lift)),
    ]


class Sequencer:
    """Runs machine cycles; holds each axis at its last reference between moves."""

    def __init__(self, config: FirmwareConfig, period_s: float) -> None:
        self.config = config
        self.period_s = period_s
        self.steps = machine_cycle(config)
        self.planned_cycle_s = sum(step.duration_s for step in self.steps)
        self.index = 0
        self.step_time_s = 0.0
        self.step_elapsed_s = 0.0
        self.cycles_completed = 0
        self.cycles_wanted = config.cycles
        self.feed_rate = 1.0
        self.feed_target = 1.0
        self.stop_requested = False
        self.finished = False
        self.clamp_output = False
        self.error: str | None = None
        self.step_durations_s: list[tuple[int, str, float]] = []
        self.main = Reference(config.stroke.bottom_m, 0.0, 0.0)
        lift_start = config.cycle.lift_park_m
        self.lift = Reference(lift_start, 0.0, 0.0)

    @property
    def step(self) -> Step:
        """The step running now."""
        return self.steps[self.index]

    def start_at(self, main_m: float, lift_m: float | None) -> None:
        """Begin from the axes' measured positions.

        An axis within ``START_TOLERANCE_M`` of where the cycle starts is held there (the
        first moves start exactly at the planned positions); an axis further away is first
        brought there by a ``prepare`` step at the return-stroke and lift limits.
        """
        main_start = self.config.stroke.bottom_m
        lift_start = self.config.cycle.lift_park_m
        prepare_main = prepare_lift = None
        if abs(main_m - main_start) > START_TOLERANCE_M:
            prepare_main = Move("prepare", main_m, main_start, self.config.stroke.ret)
        if lift_m is not None and abs(lift_m - lift_start) > START_TOLERANCE_M:
            prepare_lift = Move("prepare", lift_m, lift_start, self.config.cycle.lift)
        self.main = Reference(main_m if prepare_main else main_start, 0.0, 0.0)
        if lift_m is not None:
            self.lift = Reference(lift_m if prepare_lift else lift_start, 0.0, 0.0)
        if prepare_main or prepare_lift:
            self.steps = [Step("prepare", main=prepare_main, lift=prepare_lift), *self.steps]

    def pause(self) -> None:
        """Feed hold: slow the axes to a stop along their paths."""
        self.feed_target = 0.0

    def resume(self) -> None:
        """Release the feed hold."""
        self.feed_target = 1.0

    def stop_at_end_of_cycle(self) -> None:
        """Finish the running cycle, then stop."""
        self.stop_requested = True

    def tick(self, clamp_closed: bool | None, dt_s: float | None = None) -> None:
        """Advance one period (or ``dt_s``); ``clamp_closed`` is the clamp sensor (None: none)."""
        if self.finished or self.error is not None:
            return
        dt = self.period_s if dt_s is None else dt_s
        step_rate = dt / FEED_RAMP_S
        previous_rate = self.feed_rate
        if self.feed_rate < self.feed_target:
            self.feed_rate = min(self.feed_target, self.feed_rate + step_rate)
        elif self.feed_rate > self.feed_target:
            self.feed_rate = max(self.feed_target, self.feed_rate - step_rate)
        rate = self.feed_rate
        rate_change = (rate - previous_rate) / dt
        self.step_time_s += rate * dt
        self.step_elapsed_s += dt
        step = self.step
        self.main = self._sample(step.main, self.main, rate, rate_change)
        self.lift = self._sample(step.lift, self.lift, rate, rate_change)
        if step.clamp is not None:
            self.clamp_output = step.clamp
        if self.step_time_s < step.duration_s:
            return
        if step.clamp is not None and clamp_closed is not None and clamp_closed != step.clamp:
            if self.step_elapsed_s > step.duration_s + self.config.cycle.clamp_timeout_s:
                what = "close" if step.clamp else "open"
                self.error = (f"clamp sensor did not {what} within "
                              f"{self.config.cycle.clamp_timeout_s:g} s")
            return
        self._next_step()

    def _sample(self, segment: Segment | None, last: Reference, rate: float,
                rate_change: float) -> Reference:
        if segment is None:  # held: the last reference, at rest
            if last.velocity_m_s == 0.0 and last.acceleration_m_s2 == 0.0:
                return last
            return Reference(last.position_m, 0.0, 0.0)
        t = min(self.step_time_s, segment.duration_s)
        position, velocity, acceleration = segment.sample(t)
        if t >= segment.duration_s:
            return Reference(position, 0.0, 0.0)
        return Reference(position, rate * velocity,
                         rate * rate * acceleration + rate_change * velocity)

    def _next_step(self) -> None:
        self.step_durations_s.append((self.cycles_completed, self.step.name,
                                      self.step_elapsed_s))
        self.step_time_s = self.step_elapsed_s = 0.0
        if self.steps[0].name == "prepare":
            self.steps = self.steps[1:]
            return
        self.index += 1
        if self.index < len(self.steps):
            return
        self.index = 0
        self.cycles_completed += 1
        done_all = self.cycles_wanted and self.cycles_completed >= self.cycles_wanted
        if done_all or self.stop_requested:
            self.finished = True
