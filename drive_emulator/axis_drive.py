"""What every part of a drive reads of it: its object store, its plant, its inner loops and
the values of its control cycle. Each part (homing, motion, supervision, live objects) declares
the rest of what it reads and calls in a protocol of its own built on :class:`AxisDrive`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from drive_emulator.loops import MotionLoops
    from drive_emulator.objects import ObjectStore
    from drive_emulator.plant import AxisModel


class CycleValues:
    """What the drive's parts read of it every control cycle: plain attributes the drive sets.

    The drive is one (``ServoDrive`` derives from this class) and gives itself as
    :attr:`AxisDrive.cycle_values`, which each part keeps. A class, not a protocol, so that the
    compiled build reads them natively: it looks up a protocol's attributes by name.
    """

    inc_per_rad: float
    """Increments per motor radian (the position factor, 0x608F)."""
    permille_per_nm: float
    """Per mille of the rated torque per N·m (0x6076)."""
    standstill_rad_s: float
    """Below this motor speed the axis stands still (0x606F), rad/s."""
    control_cycle_ns: int
    """The drive's own control cycle, ns."""
    controlword: int
    """The last controlword applied."""
    brake_engaged: bool
    """The holding brake holds the axis (the motion functions set it)."""
    error_passive: bool
    """The CAN controller is error passive (the statusword's warning bit)."""
    service_ns: int
    """The time of the present service of the bus, ns."""
    cycle_ns: int
    """The time of the last control cycle (a SYNC's, or the free-running cycle's), ns."""
    cycle_sample_ns: int
    """The plant's time at that cycle's samples, ns."""
    sync_period_s: float
    """The communication cycle period 0x1006 (0: SYNC not monitored), s."""
    cycle_position_inc: float
    """Position actual sampled at that cycle, increments (not rounded)."""
    cycle_speed_rad_s: float
    """Motor speed sampled at that cycle, rad/s."""
    cycle_load_m: float
    """Load position sampled at that cycle, m."""


class AxisDrive(Protocol):
    """The object store, the axis plant, the inner loops and the cycle's values."""

    @property
    def store(self) -> ObjectStore: ...
    @property
    def model(self) -> AxisModel: ...
    @property
    def loops(self) -> MotionLoops: ...
    @property
    def cycle_values(self) -> CycleValues: ...
