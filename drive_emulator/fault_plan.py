"""What to inject, as data: :class:`Fault`, :class:`FaultPlan` and their dict / TOML form.

A plan is what a real-time run (``broach emulate``) reads from a file; tests build the same
dataclasses directly. Every value is checked when the dataclass is built, and parsing names
the offending entry and key, e.g. ``faults[2].duration_s: must be > 0, got -1``.

TOML form::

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
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from enum import StrEnum
from pathlib import Path

from dbc.toml_file import read_toml
from drive_emulator.errors import FaultConfigError


class FaultKind(StrEnum):
    """Every fault the injector can produce."""

    DROP = "drop"
    DELAY = "delay"
    DUPLICATE = "duplicate"
    CORRUPT = "corrupt"
    SYNC_LOSS = "sync_loss"
    HEARTBEAT_LOSS = "heartbeat_loss"
    ENCODER_NOISE = "encoder_noise"
    ENCODER_GLITCH = "encoder_glitch"
    OVERHEAT = "overheat"
    TOOL_JAM = "tool_jam"
    ERROR_PASSIVE = "error_passive"
    BUS_OFF = "bus_off"


FRAME_KINDS = frozenset({FaultKind.DROP, FaultKind.DELAY, FaultKind.DUPLICATE,
                         FaultKind.CORRUPT})
DIRECTIONS = ("rx", "tx", "both")
CORRUPTIONS = ("random", "bitflip", "truncate", "extend")

MAX_TIME_S = 1e6
"""Longest ``start_s`` and ``duration_s`` (11.6 days: longer than any run)."""
MAX_POSITION_MM = 1e5
"""Largest ``|at_position_mm|`` (100 m: beyond any axis's travel)."""
MAX_MAGNITUDES = {"delay_ms": 60_000.0, "noise_inc": 2.0**31, "i2t_load": 100.0,
                  "extra_force_n": 1e8}
"""Upper bound of each magnitude: a minute's delay, the INT32 position's span, 100 times the
rated I²t load, 100 MN."""
MAX_GLITCH_INC = 2**31 - 1
"""Largest ``|glitch_inc|`` (the position 0x6064 is an INT32)."""
REQUIRED_MAGNITUDES = {FaultKind.DELAY: "delay_ms", FaultKind.ENCODER_NOISE: "noise_inc",
                       FaultKind.ENCODER_GLITCH: "glitch_inc", FaultKind.OVERHEAT: "i2t_load",
                       FaultKind.TOOL_JAM: "extra_force_n"}
"""The magnitude each kind needs (> 0; != 0 for ``glitch_inc``)."""


@dataclass(frozen=True)
class Fault:
    """One fault: what, when, for how long, on which frames or with what magnitude.

    Attributes:
        kind: what happens.
        start_s: becomes active this long after the injector is armed.
        at_position_mm: instead (after ``start_s``), when the load passes this position.
        duration_s: active this long; None until cleared (one-shot kinds ignore it).
        node_id: only the drive with this node-ID (None: every drive a plan is given to).
        cob_ids: frame kinds: the COB-IDs affected; empty for every frame.
        direction: frame kinds: ``rx`` (to the drive), ``tx`` (from it) or ``both``.
        rate: frame kinds: probability per frame, drawn from the injector's seeded generator.
        delay_ms: ``delay``: how late the frames arrive.
        corruption: ``corrupt``: ``bitflip``, ``truncate`` (shorter DLC), ``extend`` (longer
            DLC, random bytes) or ``random`` (one of them per frame).
        noise_inc: ``encoder_noise``: standard deviation added to the position, increments.
        glitch_inc: ``encoder_glitch``: step added to the position while active, increments.
        i2t_load: ``overheat``: the motor's I²t load is set to this (1.0 = rated, hot).
        extra_force_n: ``tool_jam``: resistance of the jammed tool to upward motion, N.

    Every number is finite and bounded (:data:`MAX_TIME_S`, :data:`MAX_POSITION_MM`,
    :data:`MAX_MAGNITUDES`, :data:`MAX_GLITCH_INC`); the magnitude a kind needs
    (:data:`REQUIRED_MAGNITUDES`) is > 0, the others >= 0.
    """

    kind: FaultKind
    start_s: float = 0.0
    at_position_mm: float | None = None
    duration_s: float | None = None
    node_id: int | None = None
    cob_ids: tuple[int, ...] = ()
    direction: str = "rx"
    rate: float = 1.0
    delay_ms: float = 0.0
    corruption: str = "random"
    noise_inc: float = 0.0
    glitch_inc: int = 0
    i2t_load: float = 0.0
    extra_force_n: float = 0.0

    def __post_init__(self) -> None:
        try:
            kind = FaultKind(self.kind)
        except ValueError:
            raise FaultConfigError(
                f"kind: {self.kind!r} is not one of {', '.join(k.value for k in FaultKind)}"
            ) from None
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "cob_ids", tuple(self.cob_ids))
        _number("start_s", self.start_s, minimum=0.0, maximum=MAX_TIME_S)
        if self.at_position_mm is not None:
            _number("at_position_mm", self.at_position_mm, minimum=-MAX_POSITION_MM,
                    maximum=MAX_POSITION_MM)
        if self.duration_s is not None:
            _number("duration_s", self.duration_s, minimum=0.0, open_minimum=True,
                    maximum=MAX_TIME_S)
        if self.node_id is not None and not (isinstance(self.node_id, int)
                                             and 1 <= self.node_id <= 127):
            raise FaultConfigError(f"node_id: must be 1..127, got {self.node_id!r}")
        for cob_id in self.cob_ids:
            if isinstance(cob_id, bool) or not isinstance(cob_id, int) or not 0 <= cob_id <= 0x7FF:
                raise FaultConfigError(f"cob_ids: {cob_id!r} is not an 11-bit CAN-ID")
        if self.direction not in DIRECTIONS:
            raise FaultConfigError(f"direction: must be one of {DIRECTIONS}, got "
                                   f"{self.direction!r}")
        _number("rate", self.rate, minimum=0.0, open_minimum=True, maximum=1.0)
        if self.corruption not in CORRUPTIONS:
            raise FaultConfigError(f"corruption: must be one of {CORRUPTIONS}, got "
                                   f"{self.corruption!r}")
        required = REQUIRED_MAGNITUDES.get(kind)
        for name, maximum in MAX_MAGNITUDES.items():
            _number(name, getattr(self, name), minimum=0.0, open_minimum=name == required,
                    maximum=maximum)
        glitch = self.glitch_inc
        if isinstance(glitch, bool) or not isinstance(glitch, int):
            raise FaultConfigError(f"glitch_inc: must be a whole number of increments, "
                                   f"got {glitch!r}")
        need = "!= 0 and " if required == "glitch_inc" else ""
        if abs(glitch) > MAX_GLITCH_INC or (need and glitch == 0):
            raise FaultConfigError(f"glitch_inc: must be {need}within ±{MAX_GLITCH_INC}, "
                                   f"got {glitch!r}")

    @property
    def is_frame_fault(self) -> bool:
        """The fault acts on frames (drop, delay, duplicate, corrupt)."""
        return self.kind in FRAME_KINDS

    def to_dict(self) -> dict[str, object]:
        """The dict / TOML form, without the fields left at their defaults."""
        out: dict[str, object] = {"kind": self.kind.value}
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name != "kind" and value != item.default:
                out[item.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, object], where: str = "fault") -> Fault:
        """Build a fault from its dict form; errors name ``where`` and the key."""
        if not isinstance(data, Mapping):
            raise FaultConfigError(f"{where}: must be a table of keys, got {data!r}")
        names = [item.name for item in fields(cls)]
        for key in data:
            if key not in names:
                raise FaultConfigError(
                    f"{where}.{key}: unknown key; expected one of {', '.join(names)}")
        if "kind" not in data:
            raise FaultConfigError(f"{where}.kind: missing")
        values = dict(data)
        if "cob_ids" in values:
            cob_ids = values["cob_ids"]
            if isinstance(cob_ids, int):
                cob_ids = [cob_ids]
            if not isinstance(cob_ids, list | tuple):
                raise FaultConfigError(f"{where}.cob_ids: must be a list of CAN-IDs")
            values["cob_ids"] = tuple(cob_ids)
        try:
            return cls(**values)  # type: ignore[arg-type]
        except FaultConfigError as exc:
            raise FaultConfigError(f"{where}.{exc}") from None


@dataclass(frozen=True)
class FaultPlan:
    """Faults for one run and the seed that makes their random parts repeatable."""

    seed: int = 0
    faults: tuple[Fault, ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise FaultConfigError(f"seed: must be an int >= 0, got {self.seed!r}")
        object.__setattr__(self, "faults", tuple(self.faults))

    def for_node(self, node_id: int) -> tuple[Fault, ...]:
        """The faults that apply to the drive with ``node_id``."""
        return tuple(f for f in self.faults if f.node_id in (None, node_id))

    def to_dict(self) -> dict[str, object]:
        """The dict / TOML form."""
        return {"seed": self.seed, "faults": [fault.to_dict() for fault in self.faults]}

    @classmethod
    def from_dict(cls, data: Mapping[str, object], where: str = "") -> FaultPlan:
        """Build a plan from ``{"seed": ..., "faults": [...]}``; errors name the entry and key.

        Args:
            data: the plan's dict form.
            where: prefixed to error messages (the file the plan came from).
        """
        try:
            return cls._from_dict(data)
        except FaultConfigError as exc:
            raise FaultConfigError(f"{where}: {exc}" if where else str(exc)) from None

    @classmethod
    def _from_dict(cls, data: Mapping[str, object]) -> FaultPlan:
        if not isinstance(data, Mapping):
            raise FaultConfigError(f"a fault plan must be a table, got {data!r}")
        for key in data:
            if key not in ("seed", "faults"):
                raise FaultConfigError(f"{key}: unknown key; expected seed, faults")
        entries = data.get("faults", [])
        if not isinstance(entries, list | tuple):
            raise FaultConfigError("faults: must be a list of tables")
        faults = tuple(Fault.from_dict(entry, f"faults[{number}]")
                       for number, entry in enumerate(entries))
        return cls(seed=data.get("seed", 0), faults=faults)  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: Path | str) -> FaultPlan:
        """Read a plan from a TOML file; errors name the file."""
        data = read_toml(path, FaultConfigError, "fault plan")
        return cls.from_dict(data, where=str(path))


def _number(name: str, value: object, minimum: float | None = None,
            open_minimum: bool = False, maximum: float | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise FaultConfigError(f"{name}: must be a finite number, got {value!r}")
    if minimum is not None and (value < minimum or (open_minimum and value == minimum)):
        raise FaultConfigError(f"{name}: must be {'>' if open_minimum else '>='} {minimum:g}, "
                               f"got {value!r}")
    if maximum is not None and value > maximum:
        raise FaultConfigError(f"{name}: must be <= {maximum:g}, got {value!r}")
