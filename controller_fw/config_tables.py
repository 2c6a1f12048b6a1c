"""How the firmware's configuration dataclasses are read from and written to TOML tables
(:class:`dbc.toml_tables.TomlTables` with the firmware's error and its hexadecimal keys).

A leaf of the configuration: the controller registry builds its parameter sets with it, and
the configuration file reads and writes the whole configuration with it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

from controller_fw.errors import ConfigError
from dbc.toml_tables import TomlTables

__all__ = ["HEX_KEYS", "TABLES", "build_dataclass"]

T = TypeVar("T")

HEX_KEYS = frozenset({"index"})
"""Integer keys written in hexadecimal by the configuration's dump (any form is read)."""

TABLES = TomlTables(ConfigError, (ConfigError, ValueError), HEX_KEYS)


def build_dataclass(cls: type[T], table: Mapping[str, Any], path: str = "",
                    base: T | None = None) -> T:
    """Build dataclass ``cls`` of the configuration from a table, over ``base`` or the
    defaults (:meth:`dbc.toml_tables.TomlTables.build`)."""
    return TABLES.build(cls, table, path, base)
