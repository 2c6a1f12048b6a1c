"""The firmware configuration as a TOML file: load it checked, dump it back identically.

The file mirrors :class:`~controller_fw.config.FirmwareConfig` field by field (the rules are
those of :mod:`dbc.toml_tables`: a nested dataclass is a table, ``[controller.pid]``, a tuple
of dataclasses an array of tables, ``"none"`` stands for None, integers in any TOML form).
Whatever is wrong is refused with a :class:`ConfigError` that names the full dotted key.
The machine itself (axes, bus, cycle) is not here: it is the machine description
(:mod:`dbc.machine`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from controller_fw.config import FirmwareConfig
from controller_fw.config_tables import HEX_KEYS, TABLES, build_dataclass
from controller_fw.errors import ConfigError
from dbc.toml_file import parse_toml, read_toml
from dbc.toml_tables import (
    NONE_TOKEN,
    Describe,
    dataclass_fields,
    toml_kind,
    type_hints,
)

__all__ = [
    "HEX_KEYS",
    "NONE_TOKEN",
    "TABLES",
    "build_dataclass",
    "dataclass_fields",
    "dump_config",
    "format_value",
    "load_config",
    "loads_config",
    "toml_kind",
    "type_hints",
]

MACHINE_KEYS = {
    "period_ns": "bus.sync_period_us", "heartbeat_period_ms": "bus.controller_heartbeat_ms",
    "device_type": "axes[].identity", "vendor_id": "axes[].identity", "main": "axes",
    "lift": "axes", "stroke": "axes[].moves and cycle.profiles", "cycle": "cycle",
}
"""Keys of earlier configuration files that are the machine description's now."""


def load_config(path: Path) -> FirmwareConfig:
    """Read and check a TOML configuration file (:func:`dbc.toml_file.read_toml`: a regular
    UTF-8 file, a byte order mark accepted).

    Raises:
        ConfigError: the file cannot be read, is not TOML, or a key is unknown, of the
            wrong type or out of range; the message names the file.
    """
    table = read_toml(path, ConfigError)
    try:
        return _from_table(table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def loads_config(text: str) -> FirmwareConfig:
    """Parse and check a configuration given as TOML text."""
    return _from_table(parse_toml(text, ConfigError))


def _from_table(table: Mapping[str, Any]) -> FirmwareConfig:
    for key, where in MACHINE_KEYS.items():
        if key in table:
            raise ConfigError(f"'{key}' is not a firmware setting: the machine description "
                              f"holds it ({where} in dbc/machine.toml or --machine FILE)")
    return build_dataclass(FirmwareConfig, table)


def dump_config(config: FirmwareConfig, describe: Describe | None = None) -> str:
    """The configuration as TOML text that :func:`loads_config` reads back equal."""
    return TABLES.dump(config, describe)


def format_value(value: Any, name: str = "") -> str:
    """One value in TOML syntax, as :func:`dump_config` writes it."""
    return TABLES.format_value(value, name)
