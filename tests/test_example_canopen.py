"""``examples/canopen_master.py``: python canopen, as a user would write it, reaches OPERATION
ENABLED on the emulated drives as they ship (``broach emulate``'s drives, in this process on
python-can's ``virtual`` bus), moves the ram in CSP by ``rpdo.start`` and disables it by a
controlword over SDO."""

from __future__ import annotations

import importlib.util
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import can
import pytest

from drive_emulator.attach import EmulatorConfig, attach, default_drives

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "canopen_master.py"
MOVE_MM = 1.0

pytestmark = pytest.mark.timeout(120)


def _example() -> ModuleType:
    spec = importlib.util.spec_from_file_location("canopen_master_example", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def bus() -> Iterator[can.BusABC]:
    """A ``virtual`` bus with the drives of ``broach emulate`` (factory state) on it."""
    channel = f"example-{uuid.uuid4().hex}"
    drives_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    emulator = attach(drives_bus, EmulatorConfig(drives=default_drives()))
    emulator.start()
    try:
        yield master_bus
    finally:
        emulator.stop()
        assert emulator.error is None, emulator.error
        master_bus.shutdown()
        drives_bus.shutdown()


def test_the_canopen_master_example_enables_moves_and_disables_the_main_drive(
        bus: can.BusABC) -> None:
    outcome = _example().main(bus, node_id=1, move_mm=MOVE_MM)
    assert outcome.enabled_state == "OPERATION ENABLED"
    assert outcome.increments_per_mm == pytest.approx(200_000)  # 5 nm per increment
    moved_mm = (outcome.reached_inc - outcome.start_inc) / outcome.increments_per_mm
    assert moved_mm == pytest.approx(MOVE_MM, abs=0.01)
    assert outcome.target_inc - outcome.start_inc == round(MOVE_MM * 200_000)
    assert outcome.final_state == "READY TO SWITCH ON"
