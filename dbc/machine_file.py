"""The machine description as a TOML file, and the variants the tools run.

``load_machine(path)`` reads and checks a description (``load_machine()``: the paper's
machine, ``dbc/machine.toml``, read once). Anything wrong is a
:class:`~dbc.errors.DescriptionError` naming the file and the dotted key
(``axes[1].tpdos[0].objects: unknown object 'positon_actual' ...``).

The variants are descriptions derived from another, checked like a file: the main stroke
alone (:func:`only_axes`), another stroke or speed of the cutting axis, another SYNC period,
another RPDO deadline.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from pathlib import Path
from typing import Any

from dbc.errors import DescriptionError
from dbc.machine import (
    PLACE_TOLERANCE_M,
    AxisSpec,
    BusSpec,
    MachineDescription,
    ProfileSpec,
    StepSpec,
)
from dbc.toml_file import parse_toml, read_toml
from dbc.toml_tables import TomlTables

__all__ = [
    "MACHINE_PATH",
    "dump_machine",
    "load_machine",
    "loads_machine",
    "only_axes",
    "variant",
    "with_cut_speed",
    "with_return_speed",
    "with_rpdo_deadline",
    "with_stroke",
    "with_sync_period",
]

MACHINE_PATH = Path(__file__).with_name("machine.toml")
HEX_KEYS = frozenset({"index", "device_type", "vendor_id", "product_code", "revision",
                      "cob_id"})
TABLES = TomlTables(DescriptionError, (DescriptionError, ValueError), HEX_KEYS)


def load_machine(path: Path | None = None) -> MachineDescription:
    """Read and check a machine description; None (or ``MACHINE_PATH``) is read once.

    Raises:
        DescriptionError: the file cannot be read, is not TOML, or a key is missing,
            unknown, of the wrong type or inconsistent; the message names the file and key.
    """
    if path is None or Path(path).resolve() == MACHINE_PATH.resolve():
        return _default_machine()
    return _load(Path(path))


@lru_cache(maxsize=1)
def _default_machine() -> MachineDescription:
    return _load(MACHINE_PATH)


def _load(path: Path) -> MachineDescription:
    table = read_toml(path, DescriptionError, "the machine description")
    try:
        return _from_table(table, source=path.resolve())
    except DescriptionError as exc:
        raise DescriptionError(f"{path}: {exc}") from exc


def loads_machine(text: str, source: Path | None = None) -> MachineDescription:
    """Parse and check a machine description given as TOML text."""
    return _from_table(parse_toml(text, DescriptionError), source)


def _from_table(table: dict[str, Any], source: Path | None) -> MachineDescription:
    machine = TABLES.build(MachineDescription, table)
    return dataclasses.replace(machine, source=source)


def dump_machine(machine: MachineDescription) -> str:
    """The description as TOML text that :func:`loads_machine` reads back equal (DCF paths
    made absolute, so the text reads the same DCFs from anywhere)."""
    if machine.source is not None:
        base = machine.source.parent
        axes = tuple(dataclasses.replace(axis, dcf=str((base / axis.dcf).resolve()))
                     if axis.dcf is not None else axis for axis in machine.axes)
        machine = dataclasses.replace(machine, axes=axes)
    return TABLES.dump(machine)


def variant(machine: MachineDescription, *, stroke_only: bool = False,
            stroke_m: float | None = None, cut_speed_m_s: float | None = None,
            return_speed_m_s: float | None = None) -> MachineDescription:
    """The machine as a bench run or a session varies it: the cutting axis alone
    (``stroke_only``: no other axis, no clamp), another stroke, cutting or return speed.

    Raises:
        DescriptionError: the variant is not possible on this machine (named).
    """
    if stroke_only:
        machine = only_axes(machine, (_cutting(machine).name,))
    if stroke_m is not None:
        machine = with_stroke(machine, stroke_m)
    if cut_speed_m_s is not None:
        machine = with_cut_speed(machine, cut_speed_m_s)
    if return_speed_m_s is not None:
        machine = with_return_speed(machine, return_speed_m_s)
    return machine


def _rebuilt(machine: MachineDescription, **changes: Any) -> MachineDescription:
    try:
        return dataclasses.replace(machine, **changes)
    except ValueError as exc:  # DescriptionError included: a variant must stay consistent
        raise DescriptionError(f"{machine.name}: {exc}") from exc


def only_axes(machine: MachineDescription, names: tuple[str, ...],
              clamp: bool = False) -> MachineDescription:
    """The machine with only the axes ``names``: the main stroke alone is ``("main",)``.

    Steps in which none of them moves and that have no dwell are left out; the steps keep
    their clamp only with ``clamp`` (and the clamp axis among ``names``).
    """
    for name in names:
        machine.axis(name)
    axes = tuple(axis for axis in machine.axes if axis.name in names)
    clamp_kept = clamp and machine.clamp_axis is not None and machine.clamp_axis.name in names
    moving = {move.step for axis in axes for move in axis.moves}
    steps: list[StepSpec] = []
    for step in machine.cycle.steps:
        if not clamp_kept:
            step = dataclasses.replace(step, clamp=None)
        if step.name in moving or step.dwell_s > 0 or step.clamp is not None:
            steps.append(step)
    return _rebuilt(machine, axes=axes,
                    cycle=dataclasses.replace(machine.cycle, steps=tuple(steps)))


def _cutting(machine: MachineDescription) -> AxisSpec:
    axis = machine.cutting_axis
    if axis is None:
        raise DescriptionError(f"{machine.name}: no axis has cutting = true")
    return axis


def with_stroke(machine: MachineDescription, stroke_m: float) -> MachineDescription:
    """The cutting axis's moves away from its park position end ``stroke_m`` above it."""
    axis = _cutting(machine)
    if not stroke_m > 0:
        raise DescriptionError(f"stroke must be > 0 m, got {stroke_m}")
    moves = tuple(dataclasses.replace(move, to_m=axis.park_m + stroke_m)
                  if abs(move.to_m - axis.park_m) > PLACE_TOLERANCE_M else move
                  for move in axis.moves)
    try:
        return machine.replace_axis(axis.name, moves=moves)
    except DescriptionError as exc:
        raise DescriptionError(f"a {stroke_m * 1e3:g} mm stroke: axis {axis.name}: "
                               f"{exc}") from exc


def _with_profile_speed(machine: MachineDescription, away: bool,
                        velocity_m_s: float) -> MachineDescription:
    axis = _cutting(machine)
    names = {move.profile for move in axis.moves
             if (abs(move.to_m - axis.park_m) > PLACE_TOLERANCE_M) == away}
    profiles = tuple(dataclasses.replace(p, velocity_m_s=velocity_m_s) if p.name in names
                     else p for p in machine.cycle.profiles)
    used_elsewhere = {move.profile for other in machine.axes if other is not axis
                      for move in other.moves} & names
    if used_elsewhere:
        raise DescriptionError(f"profile {sorted(used_elsewhere)[0]!r} is also used by another "
                               "axis: give the cutting axis its own profile")
    return _rebuilt(machine, cycle=dataclasses.replace(machine.cycle, profiles=profiles))


def with_cut_speed(machine: MachineDescription, velocity_m_s: float) -> MachineDescription:
    """The cutting axis's move away from park (the cut) at ``velocity_m_s``."""
    return _with_profile_speed(machine, True, velocity_m_s)


def with_return_speed(machine: MachineDescription, velocity_m_s: float) -> MachineDescription:
    """The cutting axis's move back to park (the return) at ``velocity_m_s``."""
    return _with_profile_speed(machine, False, velocity_m_s)


def with_sync_period(machine: MachineDescription, period_us: int) -> MachineDescription:
    """The machine at another SYNC period."""
    try:
        bus: BusSpec = dataclasses.replace(machine.bus, sync_period_us=period_us)
    except ValueError as exc:
        raise DescriptionError(f"bus.{exc}") from exc
    return _rebuilt(machine, bus=bus)


def with_rpdo_deadline(machine: MachineDescription, deadline_ms: int) -> MachineDescription:
    """Every RPDO that has deadline monitoring (event timer > 0) at ``deadline_ms``; RPDOs
    without it stay so."""
    if not 1 <= deadline_ms <= 0xFFFF:
        raise DescriptionError(f"RPDO deadline must be 1..65535 ms, got {deadline_ms}")
    axes = tuple(dataclasses.replace(axis, rpdos=tuple(
        dataclasses.replace(pdo, event_timer_ms=deadline_ms) if pdo.event_timer_ms else pdo
        for pdo in axis.rpdos)) for axis in machine.axes)
    return _rebuilt(machine, axes=axes)


def profile_of(machine: MachineDescription, name: str) -> ProfileSpec:
    """The cycle profile ``name``.

    Raises:
        DescriptionError: no such profile.
    """
    for profile in machine.cycle.profiles:
        if profile.name == name:
            return profile
    raise DescriptionError(f"no profile {name!r}")
