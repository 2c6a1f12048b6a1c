"""Figures of machine cycles measured from the bus alone (any rig target, real drives too).

The cutting axis's cyclic TPDO gives the ram position (through its factor group), the
firmware's CTRL_STATUS the cycle step, the tracking error and the cutting-force estimate; the
machine description says which frames and step codes those are.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import can
import numpy as np

from dbc import MachineDescription, contract_for

PLATEAU_TRIM = 0.15  # ignore the first and last 15 % of a step: acceleration and braking


@dataclass
class _Step:
    step: int
    positions: list[tuple[float, float]] = field(default_factory=list)
    error_peak_mm: float = 0.0
    force_peak_kn: float = 0.0


class CycleMeter(can.Listener):
    """Collects per step the ram positions, the tracking-error peak and the force peak."""

    def __init__(self, machine: MachineDescription) -> None:
        contract = contract_for(machine)
        axis = machine.cutting_axis
        pdo = axis.feedback_pdo if axis is not None else None
        if axis is None or pdo is None:
            raise ValueError(f"{machine.name} has no cutting axis to measure")
        self._feedback = contract.pdo(f"TPDO{pdo.number}", axis.node_id)
        self._status = contract.codec("CTRL_STATUS")
        self._mm_per_inc = axis.scaling.metres_per_increment * 1e3
        self.cut_step, self.return_step = machine.stroke_steps()
        self.cycle_steps = tuple(step.code for step in machine.cycle.steps)
        self.steps: list[_Step] = []
        self.cycle_counts: set[int] = set()

    def on_message_received(self, msg: can.Message) -> None:
        """Take the cutting axis's cyclic feedback and CTRL_STATUS."""
        frame_id = msg.arbitration_id
        if frame_id == self._status.frame_id and len(msg.data) == self._status.length:
            status = self._status.decode(msg.data)
            step = int(status.cycle_step)
            self.cycle_counts.add(int(status.cycle_count))
            if not self.steps or self.steps[-1].step != step:
                self.steps.append(_Step(step))
            current = self.steps[-1]
            current.error_peak_mm = max(current.error_peak_mm, abs(float(status.tracking_error)))
            current.force_peak_kn = max(current.force_peak_kn,
                                        float(status.cutting_force_estimate))
        elif (frame_id == self._feedback.frame_id and self.steps
              and len(msg.data) == self._feedback.length):
            position = self._feedback.decode(msg.data).position_actual
            self.steps[-1].positions.append((msg.timestamp, position * self._mm_per_inc))

    def runs(self, step: int) -> int:
        """How many runs of ``step`` have enough feedback to measure."""
        return len(self._of(step))

    def _of(self, step: int) -> list[_Step]:
        return [s for s in self.steps if s.step == step and len(s.positions) > 100]

    def plateau_speeds_mm_s(self, step: int) -> list[float]:
        """Mean speed of every run of ``step``, over its middle (a line fit), mm/s."""
        speeds = []
        for run in self._of(step):
            samples = np.array(run.positions)
            n = len(samples)
            middle = samples[int(n * PLATEAU_TRIM): int(n * (1 - PLATEAU_TRIM))]
            slope = np.polyfit(middle[:, 0] - middle[0, 0], middle[:, 1], 1)[0]
            speeds.append(abs(float(slope)))
        return speeds

    def peak(self, step: int, what: str) -> float:
        """The largest ``error_peak_mm`` or ``force_peak_kn`` over every run of ``step``."""
        values = [getattr(s, what) for s in self._of(step)]
        return max(values) if values else float("nan")

    def sequence(self) -> list[int]:
        """The steps in the order CTRL_STATUS showed them."""
        return [s.step for s in self.steps]

    def step_counts(self) -> dict[int, int]:
        """How often each step ran."""
        counts: dict[int, int] = defaultdict(int)
        for s in self.steps:
            counts[s.step] += 1
        return dict(counts)
