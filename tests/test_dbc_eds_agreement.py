"""The DBC and the EDS describe the same PDOs, and both load with their tools."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import canopen
import cantools
import pytest
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable, datatypes
from cantools.database.can import Database, Message

from dbc import (
    CONTROLLER_NODE_ID,
    DBC_PATH,
    EDS_PATH,
    LIFT_NODE_ID,
    MAIN_NODE_ID,
    load_contract,
)

DATA_DIR = Path(__file__).resolve().parents[1] / "dbc"
DBC_FILE = DATA_DIR / "broach.dbc"
EDS_FILE = DATA_DIR / "broach_drive.eds"
NODE_IDS = (MAIN_NODE_ID, LIFT_NODE_ID)
PDO_NAME = re.compile(r"^(?P<dir>[RT])PDO(?P<number>\d)_N(?P<node>\d+)$")


def _db() -> Database:
    db = cantools.database.load_file(DBC_FILE)
    assert isinstance(db, Database)
    return db


def _od(node_id: int) -> ObjectDictionary:
    od: ObjectDictionary = canopen.import_od(str(EDS_FILE), node_id)
    return od


def _pdo_messages(db: Database, node_id: int) -> list[tuple[Message, str, int]]:
    """(message, "R" or "T", PDO number) of every drive PDO of a node."""
    found = []
    for message in db.messages:
        match = PDO_NAME.match(message.name)
        if match and int(match["node"]) == node_id:
            found.append((message, match["dir"], int(match["number"])))
    return found


def _attribute(owner: Message | object, name: str) -> int:
    specifics = getattr(owner, "dbc", None)
    assert specifics is not None and name in specifics.attributes, f"{owner}: no {name}"
    return int(specifics.attributes[name].value)


def _entry(od: ObjectDictionary, index: int, subindex: int) -> ODVariable:
    obj = od[index]
    if isinstance(obj, ODRecord | ODArray):
        obj = obj[subindex]
    else:
        assert subindex == 0, f"0x{index:04X} is a variable, mapped with sub {subindex}"
    assert isinstance(obj, ODVariable)
    return obj


def _default(od: ObjectDictionary, index: int, subindex: int = 0) -> int:
    value = _entry(od, index, subindex).default
    assert isinstance(value, int), f"0x{index:04X}:{subindex} has no integer default"
    return value


def test_paths_point_at_the_data_files() -> None:
    assert DBC_PATH == DBC_FILE
    assert EDS_PATH == EDS_FILE


@pytest.mark.parametrize("node_id", NODE_IDS)
def test_pdo_communication_and_mapping_agree(node_id: int) -> None:
    db, od = _db(), _od(node_id)
    pdos = _pdo_messages(db, node_id)
    expected = [("R", k) for k in range(1, 5)] + [("T", k) for k in range(1, 4)]
    assert sorted((d, n) for _, d, n in pdos) == expected
    for message, direction, number in pdos:
        comm = (0x1400 if direction == "R" else 0x1800) + number - 1
        mapping = comm + 0x200
        assert _default(od, comm, 1) == message.frame_id, message.name
        assert _default(od, comm, 2) == _attribute(message, "CANopenTransmissionType")
        count = _default(od, mapping, 0)
        eds_entries = [_default(od, mapping, sub) for sub in range(1, count + 1)]
        signals = sorted(message.signals, key=lambda signal: signal.start)
        dbc_entries = [
            _attribute(s, "CANopenIndex") << 16 | _attribute(s, "CANopenSubIndex") << 8 | s.length
            for s in signals
        ]
        assert eds_entries == dbc_entries, message.name
        assert list(load_contract().pdo_mapping(message.name)) == dbc_entries
        position_bits = 0
        for signal in signals:  # contiguous from bit 0, little-endian, filling the DLC
            assert signal.byte_order == "little_endian"
            assert signal.start == position_bits, f"{message.name}.{signal.name}"
            position_bits += signal.length
        assert position_bits == 8 * message.length, message.name


@pytest.mark.parametrize("node_id", NODE_IDS)
def test_mapped_objects_exist_with_matching_types(node_id: int) -> None:
    db, od = _db(), _od(node_id)
    for message, direction, _ in _pdo_messages(db, node_id):
        for signal in message.signals:
            index = _attribute(signal, "CANopenIndex")
            subindex = _attribute(signal, "CANopenSubIndex")
            where = f"{message.name}.{signal.name} -> 0x{index:04X}:{subindex}"
            entry = _entry(od, index, subindex)
            assert entry.pdo_mappable, where
            assert len(entry) == signal.length, where
            assert (entry.data_type in datatypes.SIGNED_TYPES) == signal.is_signed, where
            assert entry.data_type in datatypes.INTEGER_TYPES, where
            assert entry.writable if direction == "R" else entry.readable, where


@pytest.mark.parametrize("node_id", NODE_IDS)
def test_unused_eds_pdos_are_absent(node_id: int) -> None:
    od = _od(node_id)
    assert [index for index in range(0x1400, 0x1600) if index in od] == [
        0x1400 + k for k in range(4)
    ]
    assert [index for index in range(0x1800, 0x1A00) if index in od] == [
        0x1800 + k for k in range(3)
    ]
    assert od.device_information.nr_of_RXPDO == 4
    assert od.device_information.nr_of_TXPDO == 3


@pytest.mark.parametrize("node_id", NODE_IDS)
def test_communication_objects_agree_with_dbc(node_id: int) -> None:
    contract, od = load_contract(), _od(node_id)
    assert _default(od, 0x1000) == 0x00020192
    assert _default(od, 0x1005) == contract.codec("SYNC").frame_id
    assert _default(od, 0x1006) == 1000 * contract.cycle_time_ms("SYNC")
    assert _default(od, 0x1014) == contract.pdo("EMCY", node_id).frame_id
    assert _default(od, 0x1017) == contract.cycle_time_ms(f"HEARTBEAT_N{node_id}")
    consumer = _default(od, 0x1016, 1)
    assert consumer >> 16 == CONTROLLER_NODE_ID
    assert consumer & 0xFFFF == 2 * contract.cycle_time_ms("HEARTBEAT_CTRL")
    assert contract.codec("HEARTBEAT_CTRL").frame_id == 0x700 + CONTROLLER_NODE_ID
    assert _default(od, 0x1018, 1) == 0x42524348
    assert _default(od, 0x6060) == 10  # CST
    assert _default(od, 0x6502) == (1 << 5) | (1 << 7) | (1 << 8) | (1 << 9)


def test_factor_group_matches_dbc_scaling_comments() -> None:
    db, od = _db(), _od(MAIN_NODE_ID)
    increments_per_rev = _default(od, 0x608F, 1) / _default(od, 0x608F, 2)
    gear = _default(od, 0x6091, 1) / _default(od, 0x6091, 2)
    feed_m_per_shaft_rev = _default(od, 0x6092, 1) * 1e-6 / _default(od, 0x6092, 2)
    m_per_inc = feed_m_per_shaft_rev / (gear * increments_per_rev)
    assert m_per_inc == pytest.approx(5e-9)
    position = db.get_message_by_name("TPDO1_N1").get_signal_by_name("PositionActual")
    assert position.comment is not None and "5e-9 m" in position.comment
    torque = db.get_message_by_name("TPDO1_N1").get_signal_by_name("TorqueActual")
    assert torque.comment is not None and "rated 75 N*m" in torque.comment
    assert _default(od, 0x6076) == 75_000  # mN*m


@pytest.mark.parametrize("node_id", NODE_IDS)
def test_every_default_lies_within_its_limits(node_id: int) -> None:
    od = _od(node_id)
    limited = 0
    for obj in od.values():
        entries = list(obj.values()) if isinstance(obj, ODRecord | ODArray) else [obj]
        for entry in entries:
            assert entry.access_type in {"ro", "wo", "rw", "rwr", "rww", "const"}, entry.name
            if entry.min is not None or entry.max is not None:
                limited += 1
                assert isinstance(entry.default, int), entry.name
                assert entry.min is None or entry.min <= entry.default, entry.name
                assert entry.max is None or entry.default <= entry.max, entry.name
    assert limited >= 20  # LowLimit/HighLimit parse (canopen drops malformed ones silently)
    assert (_entry(od, 0x605A, 0).min, _entry(od, 0x605A, 0).max) == (0, 8)


def test_cantools_loads_and_dumps_the_dbc() -> None:
    db = _db()
    assert len(db.messages) == 28
    cantools_script = Path(sys.executable).with_name("cantools")
    command = (
        [str(cantools_script)] if cantools_script.exists() else [sys.executable, "-m", "cantools"]
    )
    result = subprocess.run(
        [*command, "dump", str(DBC_FILE)], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr
    assert "CTRL_ASMPID" in result.stdout and "TPDO1_N2" in result.stdout


def test_every_signal_has_a_unit_and_a_comment_naming_its_object() -> None:
    db = _db()
    for message in db.messages:
        assert message.comment, message.name
        for signal in message.signals:
            where = f"{message.name}.{signal.name}"
            assert signal.unit and signal.comment, where
            specifics = signal.dbc
            if specifics is not None and "CANopenIndex" in specifics.attributes:
                index = _attribute(signal, "CANopenIndex")
                subindex = _attribute(signal, "CANopenSubIndex")
                assert signal.comment.startswith(f"0x{index:04X}:{subindex:02X} "), where
