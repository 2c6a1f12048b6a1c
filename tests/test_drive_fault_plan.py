"""The fault plan's dict / TOML form and its error messages."""

from __future__ import annotations

from pathlib import Path

import pytest
from drive_rig import DriveRig

from drive_emulator.errors import FaultConfigError
from drive_emulator.faults import Fault, FaultInjector, FaultKind, FaultPlan

PLAN_TOML = """
seed = 7

[[faults]]
kind = "drop"
cob_ids = [0x080]
start_s = 2.0
duration_s = 0.5

[[faults]]
kind = "tool_jam"
node_id = 1
at_position_mm = 400.0
extra_force_n = 250000.0

[[faults]]
kind = "bus_off"
node_id = 2
start_s = 1.0
duration_s = 0.2
"""


def test_toml_plan_loads_with_its_seed_and_per_node_faults(tmp_path: Path) -> None:
    path = tmp_path / "faults.toml"
    path.write_text(PLAN_TOML)
    plan = FaultPlan.load(path)
    assert plan.seed == 7
    assert [f.kind for f in plan.faults] == [FaultKind.DROP, FaultKind.TOOL_JAM,
                                             FaultKind.BUS_OFF]
    assert plan.faults[0].cob_ids == (0x080,)
    assert [f.kind for f in plan.for_node(1)] == [FaultKind.DROP, FaultKind.TOOL_JAM]
    assert [f.kind for f in plan.for_node(2)] == [FaultKind.DROP, FaultKind.BUS_OFF]


def test_dict_form_round_trips() -> None:
    plan = FaultPlan(seed=3, faults=(
        Fault(FaultKind.CORRUPT, cob_ids=(0x201, 0x601), rate=0.25, corruption="bitflip"),
        Fault(FaultKind.ENCODER_NOISE, start_s=1.5, noise_inc=40.0, node_id=2),
    ))
    data = plan.to_dict()
    assert data["faults"] == [
        {"kind": "corrupt", "cob_ids": [0x201, 0x601], "rate": 0.25, "corruption": "bitflip"},
        {"kind": "encoder_noise", "start_s": 1.5, "node_id": 2, "noise_inc": 40.0},
    ]
    assert FaultPlan.from_dict(data) == plan


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"faults": [{"kind": "drop"}, {"kind": "drop", "durationn": 1}]},
         r"faults\[1\]\.durationn: unknown key"),
        ({"faults": [{"kind": "melt"}]}, r"faults\[0\]\.kind: 'melt' is not one of"),
        ({"faults": [{"start_s": 1.0}]}, r"faults\[0\]\.kind: missing"),
        ({"faults": [{"kind": "drop", "rate": 2}]}, r"faults\[0\]\.rate: must be <= 1"),
        ({"faults": [{"kind": "delay"}]}, r"faults\[0\]\.delay_ms: must be > 0"),
        ({"faults": [{"kind": "drop", "cob_ids": [0x800]}]}, r"faults\[0\]\.cob_ids: 2048"),
        ({"faults": [{"kind": "drop", "direction": "up"}]}, r"faults\[0\]\.direction"),
        ({"faults": [{"kind": "bus_off", "duration_s": -1}]}, r"faults\[0\]\.duration_s"),
        ({"seed": -1}, r"seed: must be an int >= 0"),
        ({"seeds": 1}, r"seeds: unknown key"),
    ],
)
def test_bad_entries_are_named(data: dict[str, object], message: str) -> None:
    with pytest.raises(FaultConfigError, match=message):
        FaultPlan.from_dict(data)


def test_bad_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[[faults]]\nkind = \n")
    with pytest.raises(FaultConfigError, match=r"bad\.toml"):
        FaultPlan.load(path)
    path.write_text('[[faults]]\nkind = "drop"\nrte = 0.5\n')
    with pytest.raises(FaultConfigError, match=r"bad\.toml: faults\[0\]\.rte: unknown key"):
        FaultPlan.load(path)


def test_injector_from_a_plan_takes_this_nodes_faults(channel: str) -> None:
    rig = DriveRig(channel)
    try:
        plan = FaultPlan.from_dict({"seed": 1, "faults": [
            {"kind": "error_passive", "node_id": 1, "start_s": 0.001},
            {"kind": "bus_off", "node_id": 2},
        ]})
        injector = FaultInjector.from_plan(rig.drive, plan)
        rig.step(3, sync=False)
        assert [f.kind for f in injector.active] == [FaultKind.ERROR_PASSIVE]
        assert rig.emcy() == [(0x8120, 0x11)]
    finally:
        rig.close()
