"""Every number of the settings files has a range, and no file content gives a traceback.

The firmware configuration, the fault plan and the machine description refuse NaN, ±inf and
out-of-range numbers naming the key, and refuse a file that is not a regular UTF-8 TOML file
of sane nesting naming the file (a UTF-8 byte order mark is accepted).
"""

from __future__ import annotations

import dataclasses
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from controller_fw.config import FirmwareConfig
from controller_fw.config_file import dump_config, load_config, loads_config, type_hints
from controller_fw.control import AsmpidParams
from controller_fw.errors import ConfigError
from dbc import DescriptionError, MachineDescription, load_machine
from dbc.machine_file import MACHINE_PATH
from dbc.toml_file import MAX_DEPTH, MAX_FILE_BYTES, MAX_LINE_CHARS
from drive_emulator.errors import FaultConfigError
from drive_emulator.fault_plan import FaultPlan
from tools.cli import main


# ------------------------------------------------------------------- firmware configuration
def _float_keys(cls: type[Any], path: str = "") -> Iterator[tuple[str, str]]:
    """(table, key) of every number field reachable from ``cls``."""
    for name, hint in type_hints(cls).items():
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            yield from _float_keys(hint, f"{path}.{name}" if path else name)
        elif hint is float or hint == float | None:
            yield path, name


FIRMWARE_FLOATS = list(_float_keys(FirmwareConfig))


def _setting(table: str, key: str, value: str) -> str:
    return (f"[{table}]\n" if table else "") + f"{key} = {value}\n"


def test_the_firmware_configuration_has_numbers_to_check() -> None:
    assert ("", "drive_efficiency") in FIRMWARE_FLOATS
    assert ("controller.asmpid", "lambda_1_s") in FIRMWARE_FLOATS
    assert len(FIRMWARE_FLOATS) > 25


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e300", "-1e300"])
@pytest.mark.parametrize(("table", "key"), FIRMWARE_FLOATS,
                         ids=[f"{t}.{k}".lstrip(".") for t, k in FIRMWARE_FLOATS])
def test_every_number_of_the_firmware_configuration_is_bounded_and_finite(
        table: str, key: str, value: str) -> None:
    dotted = f"{table}.{key}".lstrip(".")
    with pytest.raises(ConfigError, match=rf"^{dotted}: must be"):
        loads_config(_setting(table, key, value))


@pytest.mark.parametrize(("text", "message"), [
    ("drive_efficiency = nan", r"^drive_efficiency: must be a finite number, > 0 and <= 1, "
                               r"got nan$"),
    ("drive_efficiency = 1.5", r"^drive_efficiency: must be <= 1, got 1.5$"),
    ("moving_mass_kg = inf", r"^moving_mass_kg: must be a finite number, >= 0 and <= 1e6"),
    ("moving_mass_kg = -1", r"^moving_mass_kg: must be >= 0, got -1.0$"),
    ("[controller.pid]\ntorque_limit_permille = 40000",
     r"^controller.pid.torque_limit_permille: must be <= 32767, got 40000.0$"),
    ("[controller.asmpid]\nkp_bounds = [nan, 1000.0]",
     r"^controller.asmpid.kp_bounds: \(nan, 1000.0\) must contain the initial gain "
     rf"{AsmpidParams().kp0}$"),
])
def test_an_out_of_range_number_names_its_key_and_the_bound(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        loads_config(text)


def test_unbounded_gain_projections_and_the_defaults_are_accepted() -> None:
    config = loads_config("[controller.asmpid]\nkp_bounds = [-inf, inf]\n")
    assert config.controller.asmpid.kp_bounds == (float("-inf"), float("inf"))
    assert loads_config(dump_config(FirmwareConfig())) == FirmwareConfig()


# ---------------------------------------------------------------------------- fault plan
PLAN_FLOATS = ["start_s", "at_position_mm", "duration_s", "rate", "delay_ms", "noise_inc",
               "i2t_load", "extra_force_n"]


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e300", "-1e300"])
@pytest.mark.parametrize("key", PLAN_FLOATS)
@pytest.mark.parametrize("kind", ["drop", "delay", "tool_jam"])
def test_every_number_of_a_fault_is_bounded_and_finite(kind: str, key: str, value: str,
                                                       tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(f'[[faults]]\nkind = "{kind}"\ndelay_ms = 1.0\nextra_force_n = 1.0\n'
                    .replace(f"{key} = 1.0\n", "") + f"{key} = {value}\n")
    with pytest.raises(FaultConfigError, match=rf"^{path}: faults\[0\]\.{key}: must be"):
        FaultPlan.load(path)


def test_a_glitch_beyond_the_position_s_range_is_refused() -> None:
    with pytest.raises(FaultConfigError, match=r"faults\[0\]\.glitch_inc: must be != 0 and "
                                               r"within ±2147483647, got 4294967296"):
        FaultPlan.from_dict({"faults": [{"kind": "encoder_glitch", "glitch_inc": 2**32}]})
    plan = FaultPlan.from_dict({"faults": [{"kind": "encoder_glitch", "glitch_inc": -5}]})
    assert plan.faults[0].glitch_inc == -5


# ----------------------------------------------------------------- the loop period is bounded
@pytest.mark.parametrize("period", ["1e20", "100000000000000000000", "0", "nan"])
def test_the_sync_period_of_a_machine_description_is_bounded(period: str,
                                                             tmp_path: Path) -> None:
    path = tmp_path / "machine.toml"
    path.write_text(MACHINE_PATH.read_text(encoding="utf-8").replace(
        "sync_period_us = 1000", f"sync_period_us = {period}"), encoding="utf-8")
    with pytest.raises(DescriptionError, match=rf"^{path}: bus\.sync_period_us: "):
        load_machine(path)


def test_control_refuses_an_unbounded_period_before_it_opens_the_bus(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "machine.toml"
    path.write_text(MACHINE_PATH.read_text(encoding="utf-8").replace(
        "sync_period_us = 1000", "sync_period_us = 100000000000000000000"), encoding="utf-8")
    assert main(["control", "-i", "socketcan", "-c", "nosuch0", "--machine", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"broach control: error: {path}: bus.sync_period_us: must be 250..10000" in err


# ------------------------------------------------------------------------------- the files
Loader = Callable[[Path], object]
LOADERS: dict[str, tuple[Loader, type[Exception], str]] = {
    "config": (load_config, ConfigError, dump_config(FirmwareConfig())),
    "fault plan": (FaultPlan.load, FaultConfigError,
                   '[[faults]]\nkind = "drop"\nrate = 0.5\n'),
    "machine": (load_machine, DescriptionError, MACHINE_PATH.read_text(encoding="utf-8")),
}


@pytest.fixture(params=list(LOADERS))
def loader(request: pytest.FixtureRequest) -> tuple[Loader, type[Exception], str]:
    return LOADERS[request.param]


def _refused(loader: tuple[Loader, type[Exception], str], path: Path) -> str:
    """The message of the loader's own error for ``path``, its load run in a thread so that a
    load that blocks fails the test instead of hanging it."""
    load, error, _ = loader
    outcome: list[BaseException | None] = []

    def attempt() -> None:
        try:
            load(path)
        except BaseException as exc:
            outcome.append(exc)
        else:
            outcome.append(None)

    worker = threading.Thread(target=attempt, daemon=True)
    worker.start()
    worker.join(timeout=30.0)
    assert outcome, f"loading {path} blocked"
    exc = outcome[0]
    assert isinstance(exc, error), f"expected {error.__name__}, got {exc!r}"
    assert str(path) in str(exc)
    return str(exc)


@pytest.mark.parametrize(("text", "message"), [
    ("x = " + "[" * 100_000 + "]" * 100_000, "is longer than"),
    ("x = [\n" + "[\n" * 100_000 + "]\n" * 100_000 + "]\n", f"deeper than {MAX_DEPTH} levels"),
    ("x = " + "{a = " * 2000 + "1" + "}" * 2000, "is longer than"),
    ("x = " + "{a = " * 600 + "1" + "}" * 600, f"deeper than {MAX_DEPTH} levels"),
    (".".join(["x"] * (MAX_DEPTH + 1)) + " = 1", f"deeper than {MAX_DEPTH} levels"),
    ("[" + ".".join(["x"] * 100_000) + "]", f"line 1 is longer than {MAX_LINE_CHARS}"),
], ids=["array-line", "arrays", "inline-line", "inline-tables", "dotted-key", "long-header"])
def test_deep_nesting_is_refused_naming_the_file(
        loader: tuple[Loader, type[Exception], str], text: str, message: str,
        tmp_path: Path) -> None:
    path = tmp_path / "deep.toml"
    path.write_text(text, encoding="utf-8")
    assert message in _refused(loader, path)


def test_a_file_that_is_not_utf_8_is_refused_naming_the_file(
        loader: tuple[Loader, type[Exception], str], tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes("# Zahnstangenräumen\n".encode("latin-1") + loader[2].encode())
    assert "not UTF-8 text (byte 14: 0xE4)" in _refused(loader, path)


def test_a_utf_8_byte_order_mark_is_accepted(loader: tuple[Loader, type[Exception], str],
                                             tmp_path: Path) -> None:
    load, _, text = loader
    plain, marked = tmp_path / "plain.toml", tmp_path / "marked.toml"
    plain.write_text(text, encoding="utf-8")
    marked.write_text(text, encoding="utf-8-sig")
    assert marked.read_bytes().startswith(b"\xef\xbb\xbf")
    assert _without_source(load(marked)) == _without_source(load(plain))


def _without_source(loaded: object) -> object:
    """A machine description records the file it came from; the rest must be equal."""
    if isinstance(loaded, MachineDescription):
        return dataclasses.replace(loaded, source=None)
    return loaded


def test_a_fifo_is_refused_without_blocking(loader: tuple[Loader, type[Exception], str],
                                            tmp_path: Path) -> None:
    path = tmp_path / "settings.toml"
    os.mkfifo(path)
    assert "it is a FIFO, not a regular file" in _refused(loader, path)


@pytest.mark.parametrize(("target", "kind"), [("/dev/null", "a character device"),
                                              ("DIR", "a directory")])
def test_a_device_or_directory_is_refused(loader: tuple[Loader, type[Exception], str],
                                          target: str, kind: str, tmp_path: Path) -> None:
    path = tmp_path if target == "DIR" else Path(target)
    assert f"it is {kind}, not a regular file" in _refused(loader, path)


def test_a_huge_file_is_refused_unread(loader: tuple[Loader, type[Exception], str],
                                       tmp_path: Path) -> None:
    path = tmp_path / "huge.toml"
    path.write_bytes(b"#" * MAX_FILE_BYTES + b"\n")
    assert f"larger than {MAX_FILE_BYTES} bytes" in _refused(loader, path)


def test_a_missing_file_is_named(loader: tuple[Loader, type[Exception], str],
                                 tmp_path: Path) -> None:
    assert "No such file or directory" in _refused(loader, tmp_path / "missing.toml")


# ------------------------------------------------------------------------- the commands
@pytest.mark.parametrize(("argv", "option"), [
    (["control", "-i", "socketcan", "-c", "nosuch0", "--config"], "--config"),
    (["control", "-i", "socketcan", "-c", "nosuch0", "--machine"], "--machine"),
    (["emulate", "-i", "socketcan", "-c", "nosuch0", "--fault-plan"], "--fault-plan"),
])
def test_a_command_given_a_fifo_exits_2_naming_it(argv: list[str], option: str,
                                                  tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "settings.toml"
    os.mkfifo(path)
    assert main([*argv, str(path)]) == 2
    err = capsys.readouterr().err
    assert f"broach {argv[0]}: error: " in err and f"{path}: it is a FIFO" in err
    assert "Traceback" not in err
