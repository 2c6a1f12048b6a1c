"""What every part of a drive reads of it: its object store, its plant, its inner loops and
its position scaling. Each part (homing, motion, supervision, live objects) declares the rest
of what it reads and calls in a protocol of its own built on :class:`AxisDrive`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from drive_emulator.loops import MotionLoops
    from drive_emulator.objects import ObjectStore
    from drive_emulator.plant import AxisModel


class AxisDrive(Protocol):
    """The object store, the axis plant, the inner loops and increments per motor radian."""

    @property
    def store(self) -> ObjectStore: ...
    @property
    def model(self) -> AxisModel: ...
    @property
    def loops(self) -> MotionLoops: ...
    @property
    def inc_per_rad(self) -> float: ...
