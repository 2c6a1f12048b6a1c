"""The broach handed over between lift and ram at engagement and retrieval (docs/plant.md)."""

from __future__ import annotations

import pytest

from dbc import load_machine
from dbc.machine_file import variant
from drive_emulator.config import DriveConfig
from drive_emulator.machine import drive_configs
from drive_emulator.plant import BROACH_KG, AxisModel, PayloadHandover

GRAVITY_M_S2 = 9.81
SETTLE_S = 0.4  # the axial mode (ζ ≈ 0.03 at 105–150 Hz) has died out by then


def _paper_configs() -> tuple[DriveConfig, DriveConfig]:
    main, lift = drive_configs(load_machine())
    return main, lift


def _carrying(*models: AxisModel) -> tuple[bool, ...]:
    """Which of ``models`` hold the broach now."""
    return tuple(model.carries_payload for model in models)


def _held(model: AxisModel, duration_s: float = SETTLE_S) -> None:
    """Advance with the brake on and no torque: the screw alone carries the load."""
    model.advance(0.0, duration_s, brake_engaged=True)


def test_the_cycle_hands_the_broach_over_at_engage_and_retrieve() -> None:
    main, lift = _paper_configs()
    assert main.axis.payload is not None and lift.axis.payload is not None
    handover = main.axis.payload.handover
    assert lift.axis.payload.handover is handover and handover.mass_kg == BROACH_KG
    assert main.axis.moving_mass_kg == pytest.approx(897.2 + 4.0)  # ram body and workpiece
    assert lift.axis.moving_mass_kg == pytest.approx(150.0 - BROACH_KG)
    # the machine description's positions: ram at the bottom, lift down; ram up, lift at 350 mm
    assert handover.engage_m == (0.0, 0.0)
    assert handover.retrieve_m == (1.235, 0.350)
    assert not handover.on_puller  # at power-on the broach hangs on the parked lift


def test_ram_mass_and_holding_force_change_by_the_broach_at_engagement() -> None:
    main, lift = _paper_configs()
    ram = AxisModel(main.axis, position_m=0.0)
    lifter = AxisModel(lift.axis, position_m=0.700)
    _held(ram)
    _held(lifter)
    assert _carrying(ram, lifter) == (False, True)
    before_kg, before_n = ram.moving_mass_kg, ram.screw_force_n
    lift_before_n = lifter.screw_force_n
    # the lift brings the broach down into the pulling head: engagement
    lifter.reset(0.0)
    _held(lifter)
    _held(ram)
    assert _carrying(ram, lifter) == (True, False)
    assert ram.moving_mass_kg - before_kg == pytest.approx(BROACH_KG)
    weight_n = BROACH_KG * GRAVITY_M_S2
    # guide friction (58 N on the ram, 26 N on the lift) may hold part of a step
    assert ram.screw_force_n - before_n == pytest.approx(weight_n, abs=60.0)
    assert lift_before_n - lifter.screw_force_n == pytest.approx(weight_n, abs=30.0)
    # the ram pulls it up through the part; at the top the lift's retrieving head takes it
    ram.reset(1.235)
    _held(ram)
    assert _carrying(ram, lifter) == (True, False)  # the lift still down: nobody takes it
    lifter.reset(0.350)
    _held(lifter)
    _held(ram)
    assert _carrying(ram, lifter) == (False, True)
    assert ram.moving_mass_kg == pytest.approx(before_kg)


def test_homing_near_the_bottom_does_not_engage_the_broach() -> None:
    handover = PayloadHandover(BROACH_KG, (0.0, 0.0), (1.235, 0.35))
    handover.puller.report(0.0)  # the ram homes at the bottom
    handover.retriever.report(0.700)  # the lift parked up
    handover.puller.report(0.0005)
    assert (handover.puller.carried, handover.retriever.carried) == (False, True)
    assert handover.retriever.report(0.0008) is False  # lift down within 1 mm: engaged
    assert (handover.puller.carried, handover.retriever.carried) == (True, False)


def test_main_stroke_alone_keeps_the_broach_on_the_ram() -> None:
    (main,) = drive_configs(variant(load_machine(), stroke_only=True))
    assert main.axis.payload is None
    assert main.axis.moving_mass_kg == pytest.approx(936.6)  # P: ram, broach and workpiece
