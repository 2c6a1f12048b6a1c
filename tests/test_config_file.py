"""The TOML configuration: round trips, the example, checked input and the generated docs."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller_fw.config import FirmwareConfig
from controller_fw.config_docs import (
    NOTES,
    RANGES,
    UNITS,
    example_toml,
    field_docs,
    render_docs,
)
from controller_fw.config_file import (
    build_dataclass,
    dataclass_fields,
    dump_config,
    load_config,
    loads_config,
    type_hints,
)
from controller_fw.control import AsmpidParams, CascadeParams, ControllerConfig, PidParams
from controller_fw.control.base import GAIN_MAX
from controller_fw.errors import ConfigError
from controller_fw.trajectory import MotionLimits

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "firmware.toml"
DOCS = ROOT / "docs" / "configuration.md"


def _tuned() -> FirmwareConfig:
    """A configuration that differs from the defaults in every kind of value."""
    base = FirmwareConfig()
    return replace(
        base,
        boot_timeout_cycles=3000,
        telemetry=False,
        force_filter_s=0.0125,
        supervision=replace(base.supervision, torque_saturation_s=0.45),
        controller=ControllerConfig(
            type="cascade",
            asmpid=AsmpidParams.paper(eta_permille=1e-7),
            pid=PidParams(kp_permille_per_mm=1 / 3, derivative_on="measurement",
                          derivative_filter_hz=250.0),
            cascade=CascadeParams(kv_1_s=12.5, velocity_filter_hz=900.0,
                                  static_load_permille=-80.0, anti_windup=False),
        ),
    )


# ------------------------------------------------------------------------- round trips
def test_defaults_round_trip() -> None:
    assert loads_config(dump_config(FirmwareConfig())) == FirmwareConfig()


def test_a_tuned_configuration_round_trips_exactly() -> None:
    tuned = _tuned()
    text = dump_config(tuned)
    assert loads_config(text) == tuned
    assert "telemetry = false" in text
    assert "kp_bounds = [-inf, inf]" in text  # the paper's unbounded gains


@settings(deadline=None)  # wall time per example depends on the host's load
@given(st.lists(st.floats(min_value=0.0, max_value=GAIN_MAX, allow_nan=False), min_size=3,
                max_size=3))
def test_any_gains_round_trip_bit_for_bit(gains: list[float]) -> None:
    kp, ki, kd = gains
    config = replace(FirmwareConfig(), controller=ControllerConfig(
        pid=PidParams(kp_permille_per_mm=kp, ki_permille_per_mm_per_s=ki, kd_permille_s_per_mm=kd)))
    assert loads_config(dump_config(config)).controller.pid == config.controller.pid


def test_load_config_reads_a_file(tmp_path: Path) -> None:
    path = tmp_path / "firmware.toml"
    path.write_text(dump_config(_tuned()), encoding="utf-8")
    assert load_config(path) == _tuned()


# ---------------------------------------------------------------------------- the example
def test_the_example_loads_and_equals_the_defaults() -> None:
    assert load_config(EXAMPLE) == FirmwareConfig()


def test_the_example_is_complete_and_generated() -> None:
    example = tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))
    assert example == tomllib.loads(dump_config(FirmwareConfig()))  # every key present
    assert EXAMPLE.read_text(encoding="utf-8") == example_toml(), (
        "examples/firmware.toml is stale: run python -m controller_fw.config_docs")


# ----------------------------------------------------------------------------- mapping
def test_a_table_overrides_only_the_keys_it_names() -> None:
    config = loads_config("[supervision]\nfeedback_loss_cycles = 5\n"
                          "[controller.pid]\nkd_permille_s_per_mm = 90\n")
    defaults = FirmwareConfig()
    assert config.supervision == replace(defaults.supervision, feedback_loss_cycles=5)
    assert config.controller.pid == replace(defaults.controller.pid, kd_permille_s_per_mm=90.0)
    assert config.controller.asmpid == defaults.controller.asmpid


def test_integers_are_read_as_floats_and_arrays_as_tuples() -> None:
    config = loads_config("[controller.asmpid]\nkp0 = 100\nkp_bounds = [0, 500]\n")
    assert isinstance(config.asmpid.kp0, float)
    assert config.asmpid.kp_bounds == (0.0, 500.0)
    assert isinstance(config.asmpid.kp_bounds, tuple)


def test_none_stands_for_none() -> None:
    config = loads_config('[controller.asmpid]\nboundary_layer_mm_s = "none"\n')
    assert config.asmpid.boundary_layer_mm_s is None


def test_the_machine_is_not_in_the_firmware_configuration() -> None:
    with pytest.raises(ConfigError, match=r"^'period_ns' is not a firmware setting: the machine "
                       r"description holds it \(bus.sync_period_us in dbc/machine.toml"):
        loads_config("period_ns = 2000000\n")
    with pytest.raises(ConfigError, match=r"^'main' is not a firmware setting"):
        loads_config("[main]\nnode_id = 3\n")


def test_the_controller_table_selects_the_controller() -> None:
    config = loads_config('[controller]\ntype = "pid"\n')
    assert config.controller.make().name == "pid"


# ------------------------------------------------------------------------------ refusals
BAD = [
    ("controler = 1", r"^unknown key 'controler' \(did you mean 'controller'\?\)$"),
    ("[controller.pidd]", r"^unknown key 'controller.pidd' \(did you mean 'controller.pid'\?\)"),
    ("[controller.asmpid]\ngama_p = 1",
     r"^unknown key 'controller.asmpid.gama_p' \(did you mean 'controller.asmpid.gamma_p'"),
    ("zzz = 1", r"^unknown key 'zzz'$"),
    ("[controller.asmpid]\ngamma_p = -1", r"^controller.asmpid.gamma_p: must be >= 0, got -1"),
    ("[controller.asmpid]\nkp_bounds = [100, 200]", r"^controller.asmpid.kp_bounds: "),
    ("[controller.pid]\nkp_permille_per_mm = 'high'",
     r'^controller.pid.kp_permille_per_mm: expected a number, got the string "high"$'),
    ("[controller.pid]\nderivative_filter_hz = true",
     r'^controller.pid.derivative_filter_hz: expected a number or "none", got the boolean'),
    ("[controller.cascade]\nstatic_load_permille = 5000",
     r"^controller.cascade.static_load_permille: must be within"),
    ('[controller]\ntype = "lqr"',
     r"^controller.type: must be one of asmpid, pid, cascade, asmpid-paper, got 'lqr'$"),
    ("boot_timeout_cycles = 1.5",
     r"^boot_timeout_cycles: expected an integer, got the number 1.5$"),
    ("boot_timeout_cycles = true",
     r"^boot_timeout_cycles: expected an integer, got the boolean true$"),
    ("boot_timeout_cycles = 0", r"^boot_timeout_cycles: must be > 0, got 0$"),
    ("telemetry = 1", r"^telemetry: expected a boolean, got the integer 1$"),
    ("supervision = 3", r"^supervision: expected a table, got the integer 3$"),
    ("[supervision]\noverspeed_cycles = 0", r"^supervision.overspeed_cycles: must be > 0"),
    ("[controller.asmpid]\nkp_bounds = [0.0]",
     r"^controller.asmpid.kp_bounds: expected an array of 2 numbers"),
    ("[controller.asmpid]\nkp_bounds = [0.0, 'a']",
     r"^controller.asmpid.kp_bounds\[1\]: expected a number"),
    ("cycles = -1", r"^cycles: must be >= 0, got -1$"),
    ("force_filter_s = 0", r"^force_filter_s: must be > 0, got 0"),
    ("cycles = ", r"^not valid TOML: "),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_input_names_the_dotted_key(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        loads_config(text)


def test_a_file_error_carries_the_path(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[controller.asmpid]\ngamma_p = -1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad.toml: controller.asmpid.gamma_p: must be"):
        load_config(path)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_a_required_key_must_be_given_without_a_base() -> None:
    with pytest.raises(ConfigError, match=r"^p.velocity_m_s: missing"):
        build_dataclass(MotionLimits, {"acceleration_m_s2": 1.0, "jerk_m_s3": 1.0}, "p")


# ---------------------------------------------------------------------------------- docs
def _tables(cls: type[Any]) -> list[type[Any]]:
    """Every dataclass reachable from ``cls``, ``cls`` first."""
    found = [cls]
    for hint in type_hints(cls).values():
        for candidate in (hint, *getattr(hint, "__args__", ())):
            if dataclasses.is_dataclass(candidate) and isinstance(candidate, type) \
                    and candidate not in found:
                found.extend(t for t in _tables(candidate) if t not in found)
    return found


def test_the_reference_is_up_to_date() -> None:
    text = DOCS.read_text(encoding="utf-8")
    assert render_docs(text) == text, (
        "docs/configuration.md is stale: run python -m controller_fw.config_docs")


def test_every_key_has_a_description() -> None:
    missing = [f"{cls.__name__}.{name}" for cls in _tables(FirmwareConfig)
               for name in dataclass_fields(cls) if not field_docs(cls).get(name)]
    assert missing == []


def test_notes_ranges_and_units_name_existing_fields() -> None:
    classes = {cls.__name__: cls for cls in _tables(FirmwareConfig)}
    for table in (NOTES, RANGES, UNITS):
        for class_name, entries in table.items():
            assert class_name in classes, class_name
            assert set(entries) <= set(dataclass_fields(classes[class_name])), class_name


def test_dump_writes_special_floats_toml_reads() -> None:
    config = replace(FirmwareConfig(), controller=ControllerConfig(
        asmpid=AsmpidParams(kp_bounds=(-math.inf, math.inf), kp0=1e-300)))
    assert loads_config(dump_config(config)) == config
