"""The machine description: the paper's file loads, round-trips, derives the DBC, and every
mistake is refused with the file and the dotted key named."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from dbc import DBC_PATH, DescriptionError, contract_for, load_machine
from dbc.dbc_file import render_dbc
from dbc.machine_docs import DOCS_PATH, render_docs
from dbc.machine_file import (
    MACHINE_PATH,
    dump_machine,
    loads_machine,
    only_axes,
    variant,
    with_rpdo_deadline,
    with_sync_period,
)
from dbc.machine_file import load_machine as load_file

TEXT = MACHINE_PATH.read_text(encoding="utf-8")


def _with(old: str, new: str) -> str:
    """The paper's description with one passage replaced (it must be there)."""
    assert old in TEXT, old
    return TEXT.replace(old, new, 1)


def test_the_paper_machine_has_its_two_axes() -> None:
    machine = load_machine()
    assert [(a.name, a.node_id, a.mode) for a in machine.axes] == [("main", 1, "cst"),
                                                                  ("lift", 2, "csp")]
    assert machine.cutting_axis is machine.axis("main")
    assert machine.axis("main").scaling.metres_per_increment == pytest.approx(5e-9)
    assert machine.axis("lift").scaling.metres_per_increment == pytest.approx(2e-8)
    assert machine.bus.sync_period_us == 1000


def test_the_description_round_trips_through_toml() -> None:
    machine = load_machine()
    assert loads_machine(dump_machine(machine)) == machine


def test_the_checked_in_dbc_is_written_from_the_description() -> None:
    assert DBC_PATH.read_text(encoding="utf-8") == render_dbc(load_machine()), (
        "dbc/broach.dbc is stale: run python -m dbc")


def test_the_reference_is_up_to_date() -> None:
    text = DOCS_PATH.read_text(encoding="utf-8")
    assert render_docs(text) == text, "docs/machine.md is stale: run python -m dbc"


def test_cantools_reads_the_dbc() -> None:
    result = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr
    assert "TPDO1_N1" in result.stdout and "CTRL_COMMAND" in result.stdout


def test_every_cyclic_pdo_of_the_description_is_a_frame_with_its_mapping() -> None:
    machine = load_machine()
    contract = contract_for(machine)
    for axis in machine.axes:
        for transmit, pdos in ((True, axis.tpdos), (False, axis.rpdos)):
            for pdo in pdos:
                name = f"{'T' if transmit else 'R'}PDO{pdo.number}_N{axis.node_id}"
                codec = contract.codec(name)
                assert codec.frame_id == pdo.frame_cob_id(transmit, axis.node_id)
                assert codec.field_names == tuple(obj.name for obj in pdo.mapped)
                assert contract.pdo_mapping(name) == tuple(obj.entry for obj in pdo.mapped)
                assert contract.transmission_type(name) == pdo.transmission_type


def test_a_two_millisecond_sync_period_changes_the_frames_cycle_times() -> None:
    machine = with_sync_period(load_machine(), 2000)
    contract = contract_for(machine)
    assert contract.cycle_time_ms("SYNC") == 2
    assert contract.cycle_time_ms("TPDO1_N1") == 2
    assert contract.cycle_time_ms("TPDO2_N1") == 20  # every 10th SYNC


def test_the_stroke_alone_keeps_the_cutting_axis_and_its_steps() -> None:
    machine = only_axes(load_machine(), ("main",))
    assert [a.name for a in machine.axes] == ["main"]
    assert [s.name for s in machine.cycle.steps] == ["engage", "cut", "retrieve", "return",
                                                      "unclamp"]
    assert all(s.clamp is None for s in machine.cycle.steps)


def test_variants_change_only_what_they_name() -> None:
    machine = load_machine()
    varied = variant(machine, stroke_m=0.3, cut_speed_m_s=0.05, return_speed_m_s=0.15)
    assert [m.to_m for m in varied.axis("main").moves] == [0.3, 0.0]
    assert varied.cycle.profile("cut").velocity_m_s == 0.05
    assert varied.cycle.profile("return").velocity_m_s == 0.15
    assert varied.cycle.profile("lift") == machine.cycle.profile("lift")
    assert varied.axis("lift") == machine.axis("lift")
    deadlines = with_rpdo_deadline(machine, 20)
    assert [p.event_timer_ms for a in deadlines.axes for p in a.rpdos] == [20, 0, 20]


BAD = [
    (('objects = ["statusword", "position_actual", "torque_actual"]',
      'objects = ["statusword", "positon_actual", "torque_actual"]'),
     r"axes\[0\]\.tpdos\[0\]\.objects: unknown object 'positon_actual': one of "),
    (('{ step = "cut", to_m = 1.235, profile = "cut" }',
      '{ step = "cutt", to_m = 1.235, profile = "cut" }'),
     r"axes\[0\]\.moves: step 'cutt' is not a cycle step"),
    (('{ step = "cut", to_m = 1.235, profile = "cut" }',
      '{ step = "cut", to_m = 1.235, profile = "fast" }'),
     r"axes\[0\]\.moves: profile 'fast' is not a cycle profile"),
    (('{ step = "return", to_m = 0.0, profile = "return" }',
      '{ step = "return", to_m = 0.5, profile = "return" }'),
     r"axes\[0\]\.moves: the last move \(return\) ends at 0.5 m, not at park_m 0.0"),
    (("sync_period_us = 1000", "sync_period_us = 100000"),
     r"bus\.sync_period_us: must be 250\.\.10000 µs, got 100000"),
    (("name = \"lift\"\nnode_id = 2", "name = \"lift\"\nnode_id = 1"),
     r"axes: node-IDs repeat: \[1, 1\]"),
    (("name = \"lift\"\nnode_id = 2", "name = \"lift\"\nnode_id = 127"),
     r"axes: node-ID 127 is the controller's"),
    (('mode = "cst"\ncutting = true', 'mode = "csp"\ncutting = true'),
     r"axes\[0\]\.rpdos: no synchronous RPDO maps controlword and target_position"),
    (('{ number = 1, objects = ["controlword", "target_torque"], transmission_type = 1, '
      'event_timer_ms = 10 }',
      '{ number = 1, objects = ["controlword", "target_torque", "statusword"], '
      'transmission_type = 1 }'),
     r"axes\[0\]\.rpdos: RPDO1 maps statusword, which the firmware does not command"),
    (('{ number = 2, objects = ["controlword", "target_position"], transmission_type = 1, '
      'event_timer_ms = 10 }',
      '{ number = 4, objects = ["controlword", "target_position"], transmission_type = 1, '
      'cob_id = 0x501 }'),
     r"axes: lift RPDO4 and main RPDO4 share COB-ID 0x501"),
    (('mode = "cst"\ncutting = true\npark_m = 0.0',
      'mode = "cst"\ncutting = true\npark_m = 0.0\nspeed = 3'),
     r"unknown key 'axes\[0\]\.speed'"),
]


@pytest.mark.parametrize(("change", "message"), BAD, ids=[m[:40] for _, m in BAD])
def test_a_mistake_is_refused_naming_the_key(change: tuple[str, str], message: str,
                                             tmp_path: Path) -> None:
    path = tmp_path / "machine.toml"
    path.write_text(_with(*change), encoding="utf-8")
    with pytest.raises(DescriptionError, match=rf"^{path}: {message}"):
        load_file(path)


def test_an_unreadable_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(DescriptionError, match=r"cannot read the machine description .*nope"):
        load_file(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ", encoding="utf-8")
    with pytest.raises(DescriptionError, match=r"bad.toml: not valid TOML"):
        load_file(bad)


def test_a_variant_the_machine_cannot_run_is_refused() -> None:
    machine = load_machine()
    shared = dataclasses.replace(machine, axes=(
        machine.axis("main"), machine.replace_axis(
            "lift", moves=tuple(dataclasses.replace(m, profile="cut")
                                for m in machine.axis("lift").moves)).axis("lift")))
    with pytest.raises(DescriptionError, match="profile 'cut' is also used by another axis"):
        variant(shared, cut_speed_m_s=0.05)
