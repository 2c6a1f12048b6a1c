"""The machine cycle of the machine description, one call per control cycle.

The description lists the cycle's steps and, per axis, the moves it makes in them (DESIGN §1
for the paper's machine: clamp, lift down, engage, cut, retrieve, return, unclamp, lift up).
Every move is planned once, when the sequencer is built, from where the axis's previous move
ends; a step ends when its moves are done, its dwell is over and its clamp condition holds.
Pause and resume scale the plan's time with a feed rate that ramps between 0 and 1 (a feed
hold), so the axes slow down along their paths instead of stopping dead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

from controller_fw.trajectory import MotionLimits, Move, Segment
from dbc.machine import STEP_IDLE, AxisSpec, MachineDescription

FEED_RAMP_S: Final = 0.2
START_TOLERANCE_M = 0.0005
PREPARE = "prepare"


@dataclass(frozen=True)
class Step:
    """One step: moves by axis name, an output to set, a dwell."""

    name: str
    code: int
    moves: dict[str, Segment] = field(default_factory=dict)
    clamp: bool | None = None
    dwell_s: float = 0.0
    duration_s: float = field(init=False)
    """Planned duration: the longest move or the dwell (a field, set once: the sequencer reads
    it every cycle, and the compiled build's ``cached_property`` would not cache)."""

    def __post_init__(self) -> None:
        duration_s = max([self.dwell_s, *(move.duration_s for move in self.moves.values())])
        object.__setattr__(self, "duration_s", duration_s)


class Reference:
    """Position m, velocity m/s, acceleration m/s² of one axis at one instant.

    Never changed once made (its fields are ``Final``): the sequencer makes a new one whenever a
    value changes, every cycle of a move. A class with slots, not a named tuple: built and read
    faster in Python, and native in the compiled build.
    """

    __slots__ = ("acceleration_m_s2", "position_m", "velocity_m_s")

    def __init__(self, position_m: float, velocity_m_s: float,
                 acceleration_m_s2: float) -> None:
        self.position_m: Final = position_m
        self.velocity_m_s: Final = velocity_m_s
        self.acceleration_m_s2: Final = acceleration_m_s2

    def __repr__(self) -> str:
        return (f"Reference(position_m={self.position_m!r}, velocity_m_s={self.velocity_m_s!r}, "
                f"acceleration_m_s2={self.acceleration_m_s2!r})")


def limits(machine: MachineDescription, profile: str) -> MotionLimits:
    """The motion limits of a cycle profile."""
    spec = machine.cycle.profile(profile)
    return MotionLimits(spec.velocity_m_s, spec.acceleration_m_s2, spec.jerk_m_s3)


def machine_cycle(machine: MachineDescription) -> list[Step]:
    """The steps of one machine cycle, each with the moves the axes make in it."""
    moves: dict[str, dict[str, Segment]] = {step.name: {} for step in machine.cycle.steps}
    for axis in machine.axes:
        position_m = axis.park_m
        for move in axis.moves:
            moves[move.step][axis.name] = Move(move.step, position_m, move.to_m,
                                               limits(machine, move.profile))
            position_m = move.to_m
    return [Step(step.name, step.code, moves[step.name], step.clamp, step.dwell_s)
            for step in machine.cycle.steps]


def _return_profile(machine: MachineDescription, axis: AxisSpec) -> MotionLimits | None:
    """The limits of the move that brings ``axis`` back to park (None: it never moves)."""
    if not axis.moves:
        return None
    return limits(machine, axis.moves[-1].profile)


class Sequencer:
    """Runs machine cycles; holds each axis at its last reference between moves."""

    def __init__(self, machine: MachineDescription, cycles: int, period_s: float) -> None:
        self.machine = machine
        self.period_s = period_s
        self.steps = machine_cycle(machine)
        self.planned_cycle_s = sum(step.duration_s for step in self.steps)
        self.index = 0
        self.step_time_s = 0.0
        self.step_elapsed_s = 0.0
        self.cycles_completed = 0
        self.cycles_wanted = cycles
        self.feed_rate = 1.0
        self.feed_target = 1.0
        self.stop_requested = False
        self.finished = False
        self.clamp_output = False
        self.error: str | None = None
        self.step_durations_s: list[tuple[int, str, float]] = []
        self.references: dict[str, Reference] = {
            axis.name: Reference(axis.park_m, 0.0, 0.0) for axis in machine.axes}

    @property
    def step(self) -> Step:
        """The step running now."""
        return self.steps[self.index]

    def reference(self, axis: str) -> Reference:
        """The present reference of ``axis``."""
        return self.references[axis]

    def start_at(self, positions_m: dict[str, float]) -> None:
        """Begin from the axes' measured positions.

        An axis within ``START_TOLERANCE_M`` of its park position is held there (the first
        moves start exactly at the planned positions); an axis further away is first brought
        there by a ``prepare`` step, at the limits of the move that parks it in the cycle.
        """
        prepare: dict[str, Segment] = {}
        for axis in self.machine.axes:
            measured = positions_m[axis.name]
            profile = _return_profile(self.machine, axis)
            if abs(measured - axis.park_m) > START_TOLERANCE_M and profile is not None:
                prepare[axis.name] = Move(PREPARE, measured, axis.park_m, profile)
                self.references[axis.name] = Reference(measured, 0.0, 0.0)
            else:
                self.references[axis.name] = Reference(axis.park_m, 0.0, 0.0)
        if prepare:
            self.steps = [Step(PREPARE, STEP_IDLE, prepare), *self.steps]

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
        step = self.steps[self.index]
        references, moves, step_time_s = self.references, step.moves, self.step_time_s
        for name, last in references.items():
            segment = moves.get(name)
            if segment is None:  # held: the last reference, at rest
                if last.velocity_m_s == 0.0 and last.acceleration_m_s2 == 0.0:
                    continue  # already at rest: the same reference
                references[name] = Reference(last.position_m, 0.0, 0.0)
                continue
            duration_s = segment.duration_s
            t = duration_s if duration_s < step_time_s else step_time_s  # min(step_time_s, ...)
            position, velocity, acceleration = segment.sample(t)
            if t >= duration_s:
                references[name] = Reference(position, 0.0, 0.0)
            else:
                references[name] = Reference(position, rate * velocity,
                                             rate * rate * acceleration + rate_change * velocity)
        if step.clamp is not None:
            self.clamp_output = step.clamp
        if self.step_time_s < step.duration_s:
            return
        if step.clamp is not None and clamp_closed is not None and clamp_closed != step.clamp:
            timeout_s = self.machine.cycle.clamp_timeout_s
            if self.step_elapsed_s > step.duration_s + timeout_s:
                what = "close" if step.clamp else "open"
                self.error = f"clamp sensor did not {what} within {timeout_s:g} s"
            return
        self._next_step()

    def _next_step(self) -> None:
        self.step_durations_s.append((self.cycles_completed, self.step.name,
                                      self.step_elapsed_s))
        self.step_time_s = self.step_elapsed_s = 0.0
        if self.steps[0].name == PREPARE:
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
