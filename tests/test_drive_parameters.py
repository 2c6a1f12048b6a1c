"""0x1010 store parameters and 0x1011 restore defaults: over SDO, across resets and restarts."""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from drive_rig import DriveRig

from dbc.cia301 import FunctionCode, NmtCommand, SdoAbortCode, cob_id
from drive_emulator.config import DriveConfig, lift_drive_config, main_drive_config
from drive_emulator.errors import DriveConfigError

SAVE = int.from_bytes(b"save", "little")  # 0x65766173
LOAD = int.from_bytes(b"load", "little")  # 0x64616F6C
ALL, COMMUNICATION, APPLICATION, MANUFACTURER = 1, 2, 3, 4
QUICK_STOP_DEFAULT = 400_000_000  # 0x6085 of the main drive at power-on
HEARTBEAT_DEFAULT = 0  # 0x1017 at the factory: no heartbeat


@pytest.fixture
def config(tmp_path: Path) -> DriveConfig:
    return replace(main_drive_config(), parameter_file=tmp_path / "node1.json")


@pytest.fixture
def rig(channel: str, config: DriveConfig) -> Iterator[DriveRig]:
    world = DriveRig(channel, config)
    yield world
    world.close()


def _abort_code(answer: bytes) -> int:
    assert answer[0] == 0x80, answer.hex()
    return int(struct.unpack_from("<I", answer, 4)[0])


def _away_from_defaults(rig: DriveRig) -> None:
    """An application parameter and a communication parameter away from their defaults."""
    rig.write_ok(0x6085, 0, 123_456, 4)
    rig.write_ok(0x1017, 0, 50, 2)


def _restarted(channel: str, config: DriveConfig) -> DriveRig:
    """A new drive process: a new :class:`ServoDrive` from the same configuration."""
    return DriveRig(f"{channel}-restarted", config)


def test_reading_store_and_restore_says_the_drive_saves_on_command(rig: DriveRig) -> None:
    assert rig.read(0x1010, 0) == 4 and rig.read(0x1011, 0) == 4
    for sub in (ALL, COMMUNICATION, APPLICATION, MANUFACTURER):
        assert rig.read(0x1010, sub) == 1 and rig.read(0x1011, sub) == 1
    rig.write_ok(0x1010, ALL, SAVE, 4)
    assert rig.read(0x1010, ALL) == 1  # not the signature


def test_stored_values_survive_reset_node(rig: DriveRig) -> None:
    _away_from_defaults(rig)
    rig.write_ok(0x1010, ALL, SAVE, 4)
    rig.write_ok(0x6085, 0, 999, 4)  # changed after the store: not kept
    rig.nmt(NmtCommand.RESET_NODE)
    assert rig.read(0x6085) == 123_456
    assert rig.read(0x1017) == 50
    heartbeats = [m.timestamp for m in rig.step(100, sync=False)
                  if m.arbitration_id == cob_id(FunctionCode.HEARTBEAT, 1)]
    assert len(heartbeats) == 2  # every 50 ms: the stored period is in force


def test_stored_communication_values_survive_reset_communication(rig: DriveRig) -> None:
    _away_from_defaults(rig)
    rig.write_ok(0x1010, COMMUNICATION, SAVE, 4)
    rig.write_ok(0x1017, 0, 70, 2)
    rig.nmt(NmtCommand.RESET_COMMUNICATION)
    assert rig.read(0x1017) == 50


def test_each_group_stores_only_its_own_range(rig: DriveRig) -> None:
    _away_from_defaults(rig)
    rig.write_ok(0x1010, APPLICATION, SAVE, 4)
    rig.nmt(NmtCommand.RESET_NODE)
    assert rig.read(0x6085) == 123_456
    assert rig.read(0x1017) == HEARTBEAT_DEFAULT  # communication was not stored


def test_stored_values_survive_a_restart_from_the_same_file(channel: str, rig: DriveRig,
                                                            config: DriveConfig) -> None:
    rig.configure()  # TPDO1 (factory: the statusword on change): 8 bytes on every SYNC
    _away_from_defaults(rig)
    rig.write_ok(0x1010, ALL, SAVE, 4)
    rig.close()
    again = _restarted(channel, config)
    try:
        assert again.read(0x6085) == 123_456
        assert again.read(0x1017) == 50
        assert again.drive.quick_stop_rad_s2() == pytest.approx(123_456 / again.drive.inc_per_rad)
        again.nmt(NmtCommand.START)
        tpdo1 = again.of(cob_id(FunctionCode.TPDO1, 1), again.step(2))
        assert [len(data) for data in tpdo1] == [8, 8]
    finally:
        again.close()


def test_without_a_file_the_values_survive_resets_but_not_a_restart(channel: str) -> None:
    rig = DriveRig(channel)
    try:
        _away_from_defaults(rig)
        rig.write_ok(0x1010, ALL, SAVE, 4)
        rig.nmt(NmtCommand.RESET_NODE)
        assert rig.read(0x6085) == 123_456
    finally:
        rig.close()
    again = _restarted(channel, main_drive_config())
    try:
        assert again.read(0x6085) == QUICK_STOP_DEFAULT
    finally:
        again.close()


def test_restore_defaults_acts_at_the_next_reset_node(rig: DriveRig) -> None:
    _away_from_defaults(rig)
    rig.write_ok(0x1010, ALL, SAVE, 4)
    rig.write_ok(0x1011, ALL, LOAD, 4)
    assert rig.read(0x6085) == 123_456  # nothing changes until the reset
    rig.nmt(NmtCommand.RESET_NODE)
    assert rig.read(0x6085) == QUICK_STOP_DEFAULT
    assert rig.read(0x1017) == HEARTBEAT_DEFAULT


def test_restoring_communication_defaults_acts_at_reset_communication(rig: DriveRig) -> None:
    _away_from_defaults(rig)
    rig.write_ok(0x1010, ALL, SAVE, 4)
    rig.write_ok(0x1011, COMMUNICATION, LOAD, 4)
    rig.nmt(NmtCommand.RESET_COMMUNICATION)
    assert rig.read(0x1017) == HEARTBEAT_DEFAULT
    rig.nmt(NmtCommand.RESET_NODE)
    assert rig.read(0x6085) == 123_456  # the application values stay stored


def test_restored_defaults_are_the_drives_own_power_on_values(channel: str,
                                                              tmp_path: Path) -> None:
    config = replace(lift_drive_config(), parameter_file=tmp_path / "node2.json")
    rig = DriveRig(channel, config)
    try:
        power_on = rig.read(0x6085)
        assert power_on != QUICK_STOP_DEFAULT  # the lift's own value, not the EDS default
        rig.write_ok(0x6085, 0, 777, 4)
        rig.write_ok(0x1010, APPLICATION, SAVE, 4)
        rig.nmt(NmtCommand.RESET_NODE)
        assert rig.read(0x6085) == 777  # stored wins over the power-on value
        rig.write_ok(0x1011, APPLICATION, LOAD, 4)
        rig.nmt(NmtCommand.RESET_NODE)
        assert rig.read(0x6085) == power_on
    finally:
        rig.close()


@pytest.mark.parametrize(("index", "value"), [
    (0x1010, LOAD), (0x1010, 0), (0x1010, SAVE + 1), (0x1011, SAVE), (0x1011, 1)])
def test_a_wrong_signature_is_refused_and_changes_nothing(rig: DriveRig, config: DriveConfig,
                                                          index: int, value: int) -> None:
    _away_from_defaults(rig)
    assert _abort_code(rig.write(index, ALL, value, 4)) == SdoAbortCode.STORE
    rig.nmt(NmtCommand.RESET_NODE)
    assert rig.read(0x6085) == QUICK_STOP_DEFAULT
    assert config.parameter_file is not None and not config.parameter_file.exists()


def test_the_file_holds_parameters_only_and_is_replaced_whole(rig: DriveRig,
                                                             config: DriveConfig) -> None:
    _away_from_defaults(rig)
    rig.write_ok(0x1010, ALL, SAVE, 4)
    rig.write_ok(0x6085, 0, 654_321, 4)
    rig.write_ok(0x1010, APPLICATION, SAVE, 4)
    path = config.parameter_file
    assert path is not None
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary file left
    objects = json.loads(path.read_text(encoding="utf-8"))["objects"]
    assert objects["0x6085:0"] == 654_321 and objects["0x1017:0"] == 50
    for live_or_command in ("0x6041:0", "0x6064:0", "0x6040:0", "0x607A:0", "0x1003:0",
                            "0x1010:1", "0x1018:2", "0x2103:0"):
        assert live_or_command not in objects


def test_a_store_that_cannot_be_written_is_aborted_and_keeps_the_old_values(
        rig: DriveRig, config: DriveConfig) -> None:
    _away_from_defaults(rig)
    rig.write_ok(0x1010, ALL, SAVE, 4)
    path = config.parameter_file
    assert path is not None
    path.unlink()
    path.parent.rmdir()  # the directory is gone: the store cannot write
    rig.write_ok(0x6085, 0, 999, 4)
    assert _abort_code(rig.write(0x1010, ALL, SAVE, 4)) == SdoAbortCode.HARDWARE
    rig.nmt(NmtCommand.RESET_NODE)
    assert rig.read(0x6085) == 123_456


def _refused(channel: str, config: DriveConfig, text: str) -> str:
    assert config.parameter_file is not None
    config.parameter_file.write_text(text, encoding="utf-8")
    with pytest.raises(DriveConfigError, match=re.escape(str(config.parameter_file))) as refused:
        DriveRig(channel, config)
    return str(refused.value)


def test_a_corrupt_file_is_refused_with_its_name(channel: str, config: DriveConfig) -> None:
    assert "not valid JSON" in _refused(channel, config, '{"format": "broach drive para')


def test_a_file_of_another_node_is_refused(channel: str, config: DriveConfig) -> None:
    lift = replace(lift_drive_config(), parameter_file=config.parameter_file)
    rig = DriveRig(f"{channel}-lift", lift)
    try:
        rig.write_ok(0x1010, ALL, SAVE, 4)
    finally:
        rig.close()
    assert config.parameter_file is not None
    text = config.parameter_file.read_text(encoding="utf-8")
    assert "another device" in _refused(channel, config, text)


@pytest.mark.parametrize(("objects", "problem"), [
    ({"0x6085:0": 123_456, "0x6041:0": 0x27}, "not a parameter"),  # the statusword
    ({"0x6085:0": 123_456, "0x6007:0": 9}, "maximum"),  # 0x6007 is 0..3
    ({"0x6085:0": "fast"}, "not a number"),
    ({"0x6085:0": 2**32}, "does not fit"),
    ({"6085sub0": 1}, "not a parameter"),
])
def test_a_file_with_a_bad_entry_is_refused_whole(channel: str, config: DriveConfig,
                                                  objects: dict[str, object],
                                                  problem: str) -> None:
    device = {"vendor_id": 0x42524348, "product_code": config.product_code, "node_id": 1}
    text = json.dumps({"format": "broach drive parameters", "version": 1, "device": device,
                       "objects": objects})
    assert problem in _refused(channel, config, text)


def test_a_well_formed_file_written_by_hand_is_applied(channel: str,
                                                       config: DriveConfig) -> None:
    device = {"vendor_id": 0x42524348, "product_code": config.product_code, "node_id": 1}
    assert config.parameter_file is not None
    config.parameter_file.write_text(json.dumps({
        "format": "broach drive parameters", "version": 1, "device": device,
        "objects": {"0x6085:0": 222_222, "0x1029:1": 2}}), encoding="utf-8")
    rig = DriveRig(channel, config)
    try:
        assert rig.read(0x6085) == 222_222 and rig.read(0x1029, 1) == 2
    finally:
        rig.close()
