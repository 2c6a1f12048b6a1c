"""Figures of machine cycles measured from the bus alone (any rig target, real drives too).

The main drive's TPDO1 gives the ram position (through the factor group's scaling), the
firmware's CTRL_STATUS the cycle step, the tracking error and the cutting-force estimate.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import can
import numpy as np

from controller_fw.telemetry import CYCLE_STEPS
from dbc import MAIN_NODE_ID, load_contract
from tools.decode import AXIS_SCALES

STEP_CUT, STEP_RETURN = CYCLE_STEPS["cut"], CYCLE_STEPS["return"]
PLATEAU_TRIM = 0.15  # ignore the first and last 15 % of a step: acceleration and braking


@dataclass
class _Step:
    step: int
    positions: list[tuple[float, float]] = field(default_factory=list)
    error_peak_mm: float = 0.0
    force_peak_kn: float = 0.0


class CycleMeter(can.Listener):
    """Collects per step the ram positions, the tracking-error peak and the force peak."""

    def __init__(self) -> None:
        contract = load_contract()
        self._tpdo1 = contract.pdo("TPDO1", MAIN_NODE_ID)
        self._status = contract.codec("CTRL_STATUS")
        self._mm_per_inc = AXIS_SCALES[MAIN_NODE_ID].metre_per_inc * 1e3
        self.steps: list[_Step] = []
        self.cycle_counts: set[int] = set()

    def on_message_received(self, msg: can.Message) -> None:
        """Take TPDO1 of the main drive and CTRL_STATUS."""
        frame_id = msg.arbitration_id
        if frame_id == self._status.frame_id and len(msg.data) == 8:
            step, count, error_mm, force_kn, _ = self._status.decode(msg.data)
            self.cycle_counts.add(int(count))
            if not self.steps or self.steps[-1].step != step:
                self.steps.append(_Step(int(step)))
            current = self.steps[-1]
            current.error_peak_mm = max(current.error_peak_mm, abs(float(error_mm)))
            current.force_peak_kn = max(current.force_peak_kn, float(force_kn))
        elif frame_id == self._tpdo1.frame_id and self.steps and len(msg.data) == 8:
            _, position, _ = self._tpdo1.decode(msg.data)
            self.steps[-1].positions.append((msg.timestamp, position * self._mm_per_inc))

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

    def step_counts(self) -> dict[int, int]:
        """How often each step ran."""
        counts: dict[int, int] = defaultdict(int)
        for s in self.steps:
            counts[s.step] += 1
        return dict(counts)
