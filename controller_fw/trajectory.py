"""Jerk-limited motion plans: named segments of holds and point-to-point moves.

Each move is planned once, before it runs, by ruckig (time-optimal, jerk-limited, exact);
inside the 1 kHz loop a plan is only sampled. Units are SI: m, m/s, m/s², m/s³.
"""

from __future__ import annotations

import atexit
import itertools
import weakref
from bisect import bisect_right
from dataclasses import dataclass

from ruckig import InputParameter, Result, Ruckig, Trajectory

from controller_fw.errors import ConfigError


@dataclass(frozen=True)
class MotionLimits:
    """Velocity, acceleration and jerk limits of one move (all > 0)."""

    velocity_m_s: float
    acceleration_m_s2: float
    jerk_m_s3: float

    def __post_init__(self) -> None:
        for name in ("velocity_m_s", "acceleration_m_s2", "jerk_m_s3"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"motion limit {name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True, slots=True)
class Sample:
    """Reference at one instant: position m, velocity m/s, acceleration m/s², phase name."""

    position_m: float
    velocity_m_s: float
    acceleration_m_s2: float
    phase: str


class Segment:
    """One named piece of a plan with a fixed duration."""

    def __init__(self, phase: str, start_m: float, end_m: float, duration_s: float) -> None:
        self.phase = phase
        self.start_m = start_m
        self.end_m = end_m
        self.duration_s = duration_s

    def sample(self, t_s: float) -> tuple[float, float, float]:
        """Position, velocity and acceleration at ``t_s`` into the segment."""
        return self.end_m, 0.0, 0.0


class Hold(Segment):
    """Stand still at a position."""

    def __init__(self, phase: str, position_m: float, duration_s: float) -> None:
        if duration_s < 0:
            raise ConfigError(f"hold {phase!r} duration must be >= 0 s, got {duration_s}")
        super().__init__(phase, position_m, position_m, duration_s)


class Move(Segment):
    """A time-optimal jerk-limited move from rest to rest."""

    def __init__(self, phase: str, start_m: float, end_m: float, limits: MotionLimits) -> None:
        inp = InputParameter(1)
        inp.current_position = [start_m]
        inp.target_position = [end_m]
        inp.max_velocity = [limits.velocity_m_s]
        inp.max_acceleration = [limits.acceleration_m_s2]
        inp.max_jerk = [limits.jerk_m_s3]
        trajectory = Trajectory(1)
        result = Ruckig(1).calculate(inp, trajectory)
        if result != Result.Working:
            raise ConfigError(f"move {phase!r} from {start_m} m to {end_m} m cannot be planned")
        self._trajectory: Trajectory | None = trajectory
        self.limits = limits
        super().__init__(phase, start_m, end_m, float(trajectory.duration))
        _LIVE_MOVES.add(self)

    def sample(self, t_s: float) -> tuple[float, float, float]:
        """Position, velocity and acceleration at ``t_s`` into the move (at rest at its end
        once released)."""
        trajectory = self._trajectory
        if trajectory is None:
            return self.end_m, 0.0, 0.0
        position, velocity, acceleration = trajectory.at_time(t_s)
        return position[0], velocity[0], acceleration[0]

    def release(self) -> None:
        """Drop the ruckig trajectory (:func:`release_trajectories`)."""
        self._trajectory = None


_LIVE_MOVES: weakref.WeakSet[Move] = weakref.WeakSet()


@atexit.register
def release_trajectories() -> None:
    """Drop every move's ruckig trajectory at interpreter exit.

    A move still referenced then (by a daemon thread's frame, which is never freed) would keep
    its trajectory past the extension's teardown, which reports it as a leaked instance on
    standard error after everything else a run printed.
    """
    for move in list(_LIVE_MOVES):
        move.release()


class MotionPlan:
    """Segments back to back from t = 0; sampled by time, held at the end."""

    def __init__(self, segments: list[Segment]) -> None:
        if not segments:
            raise ConfigError("a motion plan needs at least one segment")
        for before, after in itertools.pairwise(segments):
            if abs(before.end_m - after.start_m) > 1e-12:
                raise ConfigError(
                    f"segment {after.phase!r} starts at {after.start_m} m but "
                    f"{before.phase!r} ends at {before.end_m} m"
                )
        self.segments = segments
        self.starts_s: list[float] = []
        t_s = 0.0
        for segment in segments:
            self.starts_s.append(t_s)
            t_s += segment.duration_s
        self.duration_s = t_s

    def segment_at(self, t_s: float) -> tuple[Segment, float]:
        """The segment running at ``t_s`` and the time into it."""
        if t_s >= self.duration_s:
            last = self.segments[-1]
            return last, last.duration_s
        index = max(bisect_right(self.starts_s, t_s) - 1, 0)
        return self.segments[index], t_s - self.starts_s[index]

    def sample(self, t_s: float) -> Sample:
        """The reference at ``t_s`` (clamped to the plan's ends)."""
        segment, local_s = self.segment_at(max(t_s, 0.0))
        position, velocity, acceleration = segment.sample(local_s)
        return Sample(position, velocity, acceleration, segment.phase)

    def phase_windows(self) -> list[tuple[str, float, float]]:
        """(phase, start s, end s) of every segment, in order."""
        return [
            (segment.phase, start, start + segment.duration_s)
            for segment, start in zip(self.segments, self.starts_s, strict=True)
        ]


@dataclass(frozen=True)
class StrokeSpec:
    """The main-axis stroke: up through the part at cutting speed, back at return speed."""

    bottom_m: float = 0.0
    stroke_m: float = 1.235
    cut: MotionLimits = MotionLimits(0.100, 1.0, 10.0)
    ret: MotionLimits = MotionLimits(0.200, 1.0, 10.0)
    settle_s: float = 0.5
    top_dwell_s: float = 0.3
    bottom_dwell_s: float = 0.3

    def __post_init__(self) -> None:
        if not self.stroke_m > 0:
            raise ConfigError(f"stroke_m must be > 0, got {self.stroke_m}")
        for name in ("settle_s", "top_dwell_s", "bottom_dwell_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0 s, got {getattr(self, name)}")

    def plan(self) -> MotionPlan:
        """Settle, cut up, dwell at the top, return down, dwell at the bottom."""
        top_m = self.bottom_m + self.stroke_m
        return MotionPlan([
            Hold("settle", self.bottom_m, self.settle_s),
            Move("cut", self.bottom_m, top_m, self.cut),
            Hold("top_dwell", top_m, self.top_dwell_s),
            Move("return", top_m, self.bottom_m, self.ret),
            Hold("bottom_dwell", self.bottom_m, self.bottom_dwell_s),
        ])
