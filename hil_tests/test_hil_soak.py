"""Soak: 100 machine cycles in lockstep. Not in the default run: ``pytest -m soak hil_tests``."""

from __future__ import annotations

import resource
from collections.abc import Callable

import can
import pytest

from controller_fw.control.asmpid import AsmpidParams
from dbc import load_contract
from hil_tests.rig import Rig
from hil_tests.summary import HilSummary
from rig.lockstep import BenchOptions

CYCLES = 100
MEMORY_GROWTH_LIMIT_MB = 30.0


class GainWatch(can.Listener):
    """The extremes of the ASMPID gains published in CTRL_ASMPID."""

    def __init__(self) -> None:
        self.codec = load_contract().codec("CTRL_ASMPID")
        self.low = [float("inf")] * 3
        self.high = [float("-inf")] * 3

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.codec.frame_id:
            _, kp, ki, kd = self.codec.decode(msg.data)
            for i, value in enumerate((kp, ki, kd)):
                self.low[i] = min(self.low[i], float(value))
                self.high[i] = max(self.high[i], float(value))


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@pytest.mark.soak
def test_hundred_cycles_without_fault_gains_bounded_memory_flat(
    open_rig: Callable[..., Rig], hil: HilSummary
) -> None:
    rig = open_rig(BenchOptions(machine_cycle=True, cycles=CYCLES, trace=False,
                                duration_s=CYCLES * 30.0))
    gains = GainWatch()
    rig.add_listener(gains)
    assert rig.run_until(lambda r: (r.model.cycle_count or 0) >= 10, timeout_s=400.0)
    rss_at_10 = _rss_mb()
    assert rig.run_until(lambda r: (r.model.cycle_count or 0) >= CYCLES, timeout_s=3000.0)
    growth = _rss_mb() - rss_at_10
    params = AsmpidParams()
    hil.figure("soak: cycles", CYCLES)
    hil.figure("soak: memory growth after cycle 10", growth, "MB")
    hil.figure("soak: K̂P range max", gains.high[0])
    hil.figure("soak: K̂D range max", gains.high[2], "")
    assert rig.firmware.status.fault is None
    for (low, high), lo, hi in zip((params.kp_bounds, params.ki_bounds, params.kd_bounds),
                                   gains.low, gains.high, strict=True):
        assert low - 0.01 <= lo and hi <= high + 0.01
    assert growth < MEMORY_GROWTH_LIMIT_MB
