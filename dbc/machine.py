"""The machine description: the one source of the axes, the bus and the machine cycle.

A :class:`MachineDescription` says what the machine is and how it is wired: each axis (name,
node-ID, the identity its drive must answer, operating mode, factor group, limits, homing,
I/O bits, its cyclic PDOs and the extra SDO writes or DCF its drive needs), the SYNC period
and heartbeat times, and the machine cycle (its steps, the moves each axis makes in them and
their motion profiles). The firmware configures and runs the machine from it; the emulator
emulates it (each axis's ``emulation`` table is read only there); the DBC's cyclic frames,
the decoder, the trace, the dashboard and the bench derive from it.

``dbc/machine.toml`` is the paper's machine; :func:`dbc.machine_file.load_machine` reads a
file and checks it. Positions are load positions in machine coordinates, m; times in the units
their names carry.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Final, Literal

from dbc.cia301 import (
    COB_ID_MASK,
    MAX_NODE_ID,
    TRANSMISSION_EVENT_DEVICE,
    TRANSMISSION_EVENT_MANUFACTURER,
    TRANSMISSION_SYNC_MAX,
    pdo_cob_id,
)
from dbc.cia402 import MODE_CSP, MODE_CST, MODE_CSV
from dbc.errors import DescriptionError
from dbc.objects import CanObject, object_by_name
from dbc.scaling import AxisScaling

__all__ = [
    "MODE_CODES",
    "RESERVED_STEP_CODES",
    "STEP_ESTOP",
    "STEP_FAULT",
    "STEP_HOMING",
    "STEP_IDLE",
    "STEP_PAUSED",
    "AxisSpec",
    "BusSpec",
    "CycleSpec",
    "EmulationSpec",
    "HomingSpec",
    "Identity",
    "IoBits",
    "MachineDescription",
    "Mode",
    "MoveSpec",
    "PdoSpec",
    "ProfileSpec",
    "SdoWrite",
    "StepSpec",
]

Mode = Literal["csp", "csv", "cst"]
MODE_CODES: dict[str, int] = {"csp": MODE_CSP, "csv": MODE_CSV, "cst": MODE_CST}
"""0x6060 value of each operating mode."""
MODE_TARGETS: dict[str, str] = {"csp": "target_position", "csv": "target_velocity",
                                "cst": "target_torque"}
"""The object that carries the cyclic command in each mode."""
FIRMWARE_RPDO_OBJECTS = frozenset({"controlword", "target_position", "target_velocity",
                                   "target_torque", "digital_outputs", "modes_of_operation"})
"""What the firmware can fill in an RPDO."""
STEP_IDLE: Final = 0
STEP_HOMING: Final = 1
STEP_FAULT: Final = 10
STEP_PAUSED: Final = 11
STEP_ESTOP: Final = 12
RESERVED_STEP_CODES: dict[int, str] = {STEP_IDLE: "idle", STEP_HOMING: "homing",
                                       STEP_FAULT: "fault", STEP_PAUSED: "paused",
                                       STEP_ESTOP: "estop"}
"""CTRL_STATUS CycleStep codes the firmware reports outside the cycle's own steps."""
PLACE_TOLERANCE_M = 1e-9


@dataclass(frozen=True)
class SdoWrite:
    """One object the master writes during configuration, DCF style.

    Attributes:
        index: object index.
        subindex: object sub-index.
        value: value written, in the object's own units (negative for signed objects).
        size: bytes of the expedited SDO download: 1, 2 or 4.
    """

    index: int
    subindex: int
    value: int
    size: int

    def __post_init__(self) -> None:
        if not 0 <= self.index <= 0xFFFF or not 0 <= self.subindex <= 0xFF:
            raise DescriptionError(
                f"SDO write object 0x{self.index:X}:{self.subindex} is not valid")
        if self.size not in (1, 2, 4):
            raise DescriptionError(f"SDO write size must be 1, 2 or 4 bytes, got {self.size}")
        low, high = -(1 << (8 * self.size - 1)), (1 << (8 * self.size)) - 1
        if not low <= self.value <= high:
            raise DescriptionError(f"value {self.value} does not fit {self.size} bytes")


@dataclass(frozen=True)
class BusSpec:
    """The bus and the NMT master: bit rate, SYNC, heartbeats.

    Attributes:
        bitrate_bit_s: bus bit rate.
        sync_period_us: SYNC and control period; every drive's 0x1006.
        compute_offset_us: the controller reads the drives' answers and computes this long
            after SYNC (earlier on the wall clock once every cyclic TPDO is in): a TPDO later
            than this misses its cycle. Capped at 60 % of the SYNC period (the rest is the
            cycle's compute and send time).
        controller_node_id: node-ID of the NMT master (its heartbeat, its own frames).
        controller_heartbeat_ms: the master's heartbeat period.
        drive_heartbeat_ms: each drive's heartbeat producer time, written to 0x1017.
        master_heartbeat_timeout_ms: each drive's consumer time for the master's heartbeat,
            written to 0x1016:1 (0: not monitored).
        drive_heartbeat_timeout_ms: the master stops the machine when a drive's heartbeat is
            missing this long.
    """

    sync_period_us: int = 1000
    compute_offset_us: int = 600
    bitrate_bit_s: int = 1_000_000
    controller_node_id: int = MAX_NODE_ID
    controller_heartbeat_ms: int = 100
    drive_heartbeat_ms: int = 100
    master_heartbeat_timeout_ms: int = 300
    drive_heartbeat_timeout_ms: int = 300

    def __post_init__(self) -> None:
        if not 250 <= self.sync_period_us <= 10_000:
            raise DescriptionError(
                f"sync_period_us must be 250..10000 µs, got {self.sync_period_us}")
        if not 0 <= self.compute_offset_us <= 10_000:
            raise DescriptionError(
                f"compute_offset_us must be 0..10000 µs, got {self.compute_offset_us}")
        if not 10_000 <= self.bitrate_bit_s <= 1_000_000:
            raise DescriptionError(
                f"bitrate_bit_s must be 10000..1000000, got {self.bitrate_bit_s}")
        if not 1 <= self.controller_node_id <= MAX_NODE_ID:
            raise DescriptionError(
                f"controller_node_id must be 1..127, got {self.controller_node_id}")
        for name in ("controller_heartbeat_ms", "drive_heartbeat_ms",
                     "drive_heartbeat_timeout_ms"):
            if not 1 <= getattr(self, name) <= 0xFFFF:
                raise DescriptionError(f"{name} must be 1..65535 ms, got {getattr(self, name)}")
        if not 0 <= self.master_heartbeat_timeout_ms <= 0xFFFF:
            raise DescriptionError("master_heartbeat_timeout_ms must be 0..65535 ms, got "
                                   f"{self.master_heartbeat_timeout_ms}")

    @property
    def period_ns(self) -> int:
        """The SYNC period, ns."""
        return self.sync_period_us * 1000

    @property
    def period_s(self) -> float:
        """The SYNC period, s."""
        return self.sync_period_us / 1e6

    @property
    def compute_offset_ns(self) -> int:
        """When after SYNC the controller computes, ns: ``compute_offset_us``, at most 60 %
        of the SYNC period."""
        return min(self.compute_offset_us * 1000, self.period_ns * 6 // 10)


@dataclass(frozen=True)
class Identity:
    """What the drive must answer in 0x1000 and 0x1018; None accepts any value.

    Attributes:
        device_type: 0x1000 (0x00020192: CiA 402 servo drive).
        vendor_id: 0x1018:1.
        product_code: 0x1018:2.
        revision: 0x1018:3.
    """

    device_type: int = 0x0002_0192
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None


@dataclass(frozen=True)
class PdoSpec:
    """One PDO the master configures: its objects and its communication parameters.

    Attributes:
        number: PDO number, 1-based (RPDO n: 0x1400+n-1 / 0x1600+n-1; TPDO: 0x1800 / 0x1A00).
        objects: the mapped objects in frame order, by name (:mod:`dbc.objects`) or as
            ``"0xIIII:SS/bits"``.
        transmission_type: 1..240 every n-th SYNC (RPDO: applied at the next SYNC), 0 on SYNC
            when changed, 254/255 event-driven.
        cob_id: COB-ID; None for the predefined connection set (PDOs 1-4).
        event_timer_ms: TPDO event timer; RPDO deadline monitoring (EMCY 0x8250); 0 = off.
        inhibit_time_100us: TPDO inhibit time, 100 µs.
    """

    number: int
    objects: tuple[str, ...]
    transmission_type: int = 1
    cob_id: int | None = None
    event_timer_ms: int = 0
    inhibit_time_100us: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.number <= 512:
            raise DescriptionError(f"number must be 1..512, got {self.number}")
        if not self.objects:
            raise DescriptionError("objects must map at least one object")
        bits = sum(obj.bits for obj in self.mapped)  # raises naming an unknown object
        if bits > 64:
            raise DescriptionError(f"objects are {bits} bits, more than a PDO's 64")
        kind = self.transmission_type
        if not (0 <= kind <= TRANSMISSION_SYNC_MAX
                or kind in (TRANSMISSION_EVENT_MANUFACTURER, TRANSMISSION_EVENT_DEVICE)):
            raise DescriptionError(f"transmission_type must be 0..240, 254 or 255, got {kind}")
        if self.cob_id is not None and not 1 <= self.cob_id <= COB_ID_MASK:
            raise DescriptionError(f"cob_id must be an 11-bit CAN-ID, got 0x{self.cob_id:X}")
        if self.cob_id is None and self.number > 4:
            raise DescriptionError(f"PDO {self.number} has no predefined COB-ID: give cob_id")
        for name in ("event_timer_ms", "inhibit_time_100us"):
            if not 0 <= getattr(self, name) <= 0xFFFF:
                raise DescriptionError(f"{name} must be 0..65535, got {getattr(self, name)}")

    @cached_property
    def mapped(self) -> tuple[CanObject, ...]:
        """The mapped objects."""
        try:
            return tuple(object_by_name(name) for name in self.objects)
        except DescriptionError:
            raise
        except Exception as exc:  # ContractError naming the object
            raise DescriptionError(f"objects: {exc}") from exc

    @property
    def synchronous(self) -> bool:
        """Transmitted (TPDO) or applied (RPDO) on SYNC."""
        return self.transmission_type <= TRANSMISSION_SYNC_MAX

    @property
    def length(self) -> int:
        """Data length in bytes."""
        return sum(obj.bits for obj in self.mapped) // 8

    def frame_cob_id(self, transmit: bool, node_id: int) -> int:
        """The COB-ID this PDO uses on node ``node_id``."""
        if self.cob_id is not None:
            return self.cob_id
        predefined = pdo_cob_id(transmit, self.number, node_id)
        assert predefined is not None  # checked: number <= 4
        return predefined

    def has(self, *names: str) -> bool:
        """Whether every object of ``names`` is mapped."""
        return set(names) <= set(obj.name for obj in self.mapped)


@dataclass(frozen=True)
class HomingSpec:
    """How the drive homes at start-up.

    Attributes:
        method: CiA 402 homing method 0x6098.
        offset_m: the home position in machine coordinates (0x607C through the factor group).
    """

    method: int
    offset_m: float = 0.0

    def __post_init__(self) -> None:
        if not -128 <= self.method <= 127:
            raise DescriptionError(f"method must be a homing method -128..127, got {self.method}")


@dataclass(frozen=True)
class IoBits:
    """The axis drive's digital I/O the machine cycle uses (bits of 0x60FE:1 / 0x60FD).

    Attributes:
        clamp_valve_bit: output bit that closes the workpiece clamp; None: not on this drive.
        clamp_sensor_bit: input bit of the clamp-closed sensor; None: not on this drive.
    """

    clamp_valve_bit: int | None = None
    clamp_sensor_bit: int | None = None

    def __post_init__(self) -> None:
        for name in ("clamp_valve_bit", "clamp_sensor_bit"):
            bit = getattr(self, name)
            if bit is not None and not 0 <= bit <= 31:
                raise DescriptionError(f"{name} must be 0..31, got {bit}")


@dataclass(frozen=True)
class MoveSpec:
    """One move of an axis in the machine cycle.

    Attributes:
        step: the cycle step it runs in (the step lasts until its last move is done).
        to_m: where the move ends; it starts where the axis's previous move ended.
        profile: the motion profile (velocity, acceleration and jerk limits) by name.
    """

    step: str
    to_m: float
    profile: str


@dataclass(frozen=True)
class EmulationSpec:
    """What the drive emulator needs to emulate the axis; the firmware never reads it.

    Attributes:
        plant: ``"main"`` / ``"lift"``: the paper's ram and lift (``drive_emulator.plant``);
            ``"generic"``: a screw axis from the numbers below.
        start_m: load position at power-on; None: the axis's park position.
        moving_mass_kg: generic plant: moving mass.
        peak_torque_nm: generic plant: motor peak torque (the rated torque is the factor
            group's).
        rotor_inertia_kgm2: generic plant: motor and screw inertia at the motor.
        max_speed_rpm: generic plant: motor speed limit.
        vertical: generic plant: gravity acts on the moving mass.
        travel_m: generic plant: stop blocks (low, high).
        home_switch_m: generic plant: edge of the home switch.
        home_switch_active_above: generic plant: the home switch is on above its edge.
    """

    plant: Literal["main", "lift", "generic"] = "generic"
    start_m: float | None = None
    moving_mass_kg: float = 50.0
    peak_torque_nm: float = 20.0
    rotor_inertia_kgm2: float = 0.002
    max_speed_rpm: float = 3000.0
    vertical: bool = False
    travel_m: tuple[float, float] = (-0.005, 0.105)
    home_switch_m: float = 0.0
    home_switch_active_above: bool = False


@dataclass(frozen=True)
class AxisSpec:
    """One axis and its drive.

    Attributes:
        name: axis name in messages, columns and the dashboard (``main``, ``lift``).
        node_id: the drive's CANopen node-ID.
        mode: operating mode after homing: ``cst`` (the firmware's position controller closes
            the loop and commands torque), ``csp`` or ``csv`` (the drive's own loops follow the
            firmware's setpoints).
        identity: what the drive must answer in 0x1000 / 0x1018.
        scaling: the factor group; the master refuses a drive whose own differs.
        park_m: where the axis rests between cycles; its cycle starts and ends there.
        soft_limits_m: measured and commanded positions must stay inside (low, high).
        max_speed_m_s: a measured speed above this stops the machine.
        following_error_limit_m: tracking error above this (for the configured cycles) stops
            the machine.
        quick_stop_deceleration_m_s2: written to 0x6085 (the drive's quick-stop ramp).
        homing: how the axis homes at start-up; None for an axis whose position is known.
        io: the clamp valve and sensor bits when they are on this drive.
        cutting: this axis pulls the broach: its torque gives the cutting-force estimate and
            its tracking error is the machine's (CTRL_STATUS).
        rpdos: the receive PDOs the master configures (every other RPDO 1-4 it disables).
        tpdos: the transmit PDOs the master configures (every other TPDO 1-4 it disables).
        moves: the axis's moves in the machine cycle, in cycle order; they return it to
            ``park_m``.
        writes: further SDO writes at configuration, after the DCF's and the standard ones.
        dcf: a CiA 306 DCF of this drive, relative to the description's file: its
            ParameterValue entries are written first.
        emulation: how the emulator emulates the axis.
    """

    name: str
    node_id: int
    mode: Mode
    scaling: AxisScaling
    rpdos: tuple[PdoSpec, ...]
    tpdos: tuple[PdoSpec, ...]
    soft_limits_m: tuple[float, float]
    identity: Identity = field(default_factory=Identity)
    park_m: float = 0.0
    max_speed_m_s: float = 0.25
    following_error_limit_m: float = 0.001
    quick_stop_deceleration_m_s2: float = 1.0
    homing: HomingSpec | None = None
    io: IoBits = field(default_factory=IoBits)
    cutting: bool = False
    moves: tuple[MoveSpec, ...] = ()
    writes: tuple[SdoWrite, ...] = ()
    dcf: str | None = None
    emulation: EmulationSpec = field(default_factory=EmulationSpec)

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise DescriptionError(f"name must be an identifier (letters, digits, _), got "
                                   f"{self.name!r}")
        if not 1 <= self.node_id <= MAX_NODE_ID:
            raise DescriptionError(f"node_id must be 1..127, got {self.node_id}")
        low, high = self.soft_limits_m
        if not low < high:
            raise DescriptionError(f"soft_limits_m must be (low, high), got {low, high}")
        if not low <= self.park_m <= high:
            raise DescriptionError(f"park_m {self.park_m} is outside soft_limits_m {low, high}")
        for name in ("max_speed_m_s", "following_error_limit_m", "quick_stop_deceleration_m_s2"):
            if not getattr(self, name) > 0:
                raise DescriptionError(f"{name} must be > 0, got {getattr(self, name)}")
        for kind, pdos in (("rpdos", self.rpdos), ("tpdos", self.tpdos)):
            numbers = [pdo.number for pdo in pdos]
            if len(set(numbers)) != len(numbers):
                raise DescriptionError(f"{kind}: PDO numbers repeat: {numbers}")
        self._check_cyclic_pdos()
        for move in self.moves:
            if not low <= move.to_m <= high:
                raise DescriptionError(f"moves: {move.step} to {move.to_m} m is outside "
                                       f"soft_limits_m {low, high}")
        if self.moves and abs(self.moves[-1].to_m - self.park_m) > PLACE_TOLERANCE_M:
            raise DescriptionError(f"moves: the last move ({self.moves[-1].step}) ends at "
                                   f"{self.moves[-1].to_m} m, not at park_m {self.park_m}")
        if self.cutting and self.mode != "cst":
            raise DescriptionError("cutting: the cutting axis must run in cst (its torque "
                                   "gives the force estimate)")

    def _check_cyclic_pdos(self) -> None:
        feedback = self.feedback_pdo
        if feedback is None:
            raise DescriptionError("tpdos: no TPDO maps statusword and position_actual on "
                                   "every SYNC (transmission_type 1)")
        if self.command_pdo is None:
            raise DescriptionError(f"rpdos: no synchronous RPDO maps controlword and "
                                   f"{MODE_TARGETS[self.mode]} (the {self.mode} command)")
        for pdo in self.rpdos:
            unknown = [obj.name for obj in pdo.mapped if obj.name not in FIRMWARE_RPDO_OBJECTS]
            if unknown:
                raise DescriptionError(f"rpdos: RPDO{pdo.number} maps {', '.join(unknown)}, "
                                       "which the firmware does not command")
        if self.io.clamp_valve_bit is not None and self.rpdo_with("digital_outputs") is None:
            raise DescriptionError("io.clamp_valve_bit: no RPDO maps digital_outputs")
        if self.io.clamp_sensor_bit is not None and self.tpdo_with("digital_inputs") is None:
            raise DescriptionError("io.clamp_sensor_bit: no TPDO maps digital_inputs")
        if self.cutting and self.tpdo_with("torque_actual") is None:
            raise DescriptionError("cutting: no TPDO maps torque_actual")

    @property
    def mode_code(self) -> int:
        """The operating mode as 0x6060 takes it."""
        return MODE_CODES[self.mode]

    @property
    def feedback_pdo(self) -> PdoSpec | None:
        """The TPDO sent on every SYNC with the statusword and the position."""
        return next((p for p in self.tpdos if p.transmission_type == 1
                     and p.has("statusword", "position_actual")), None)

    @property
    def command_pdo(self) -> PdoSpec | None:
        """The synchronous RPDO with the controlword and the mode's target."""
        return next((p for p in self.rpdos if p.synchronous
                     and p.has("controlword", MODE_TARGETS[self.mode])), None)

    def tpdo_with(self, name: str) -> PdoSpec | None:
        """The first TPDO that maps object ``name``."""
        return next((p for p in self.tpdos if p.has(name)), None)

    def rpdo_with(self, name: str) -> PdoSpec | None:
        """The first RPDO that maps object ``name``."""
        return next((p for p in self.rpdos if p.has(name)), None)


@dataclass(frozen=True)
class ProfileSpec:
    """Velocity, acceleration and jerk limits of the moves that name it.

    Attributes:
        name: how moves name it.
        velocity_m_s: velocity limit.
        acceleration_m_s2: acceleration limit.
        jerk_m_s3: jerk limit.
    """

    name: str
    velocity_m_s: float
    acceleration_m_s2: float
    jerk_m_s3: float

    def __post_init__(self) -> None:
        for name in ("velocity_m_s", "acceleration_m_s2", "jerk_m_s3"):
            if not getattr(self, name) > 0:
                raise DescriptionError(f"{name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class StepSpec:
    """One step of the machine cycle.

    Attributes:
        name: the step's name (moves name it).
        code: its CTRL_STATUS CycleStep code (not 0, 1, 10, 11, 12: the firmware's own).
        clamp: set the clamp valve (True closes, False opens) and, where the machine has the
            sensor, wait until it follows; None leaves the clamp alone.
        dwell_s: the step lasts at least this long.
    """

    name: str
    code: int
    clamp: bool | None = None
    dwell_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.code <= 255 or self.code in RESERVED_STEP_CODES:
            raise DescriptionError(f"code must be 0..255 and not the firmware's own "
                                   f"{sorted(RESERVED_STEP_CODES)}, got {self.code}")
        if not self.dwell_s >= 0:
            raise DescriptionError(f"dwell_s must be >= 0, got {self.dwell_s}")


@dataclass(frozen=True)
class CycleSpec:
    """The machine cycle: steps in order and the motion profiles of their moves.

    Attributes:
        steps: the steps of one cycle, in order.
        profiles: the motion profiles moves name.
        clamp_timeout_s: a clamp sensor that has not followed its valve this long after the
            step's dwell stops the machine.
    """

    steps: tuple[StepSpec, ...]
    profiles: tuple[ProfileSpec, ...]
    clamp_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        for kind, names in (("steps", [s.name for s in self.steps]),
                            ("step codes", [s.code for s in self.steps]),
                            ("profiles", [p.name for p in self.profiles])):
            if len(set(names)) != len(names):
                raise DescriptionError(f"{kind} repeat: {names}")
        if not self.steps:
            raise DescriptionError("steps: a cycle needs at least one step")
        if not self.clamp_timeout_s >= 0:
            raise DescriptionError(f"clamp_timeout_s must be >= 0, got {self.clamp_timeout_s}")

    def profile(self, name: str) -> ProfileSpec:
        """The profile called ``name``."""
        return next(p for p in self.profiles if p.name == name)

    def step(self, name: str) -> StepSpec:
        """The step called ``name``."""
        return next(s for s in self.steps if s.name == name)


@dataclass(frozen=True)
class MachineDescription:
    """The whole machine.

    Attributes:
        name: what the machine is.
        bus: bit rate, SYNC period, heartbeats.
        axes: every axis, each with its drive.
        cycle: the machine cycle.
        source: the file it was read from (DCF paths are relative to it); None when built
            in code.
    """

    name: str
    axes: tuple[AxisSpec, ...]
    cycle: CycleSpec
    bus: BusSpec = field(default_factory=BusSpec)
    source: Path | None = field(default=None, compare=False, metadata={"toml": False})

    def __post_init__(self) -> None:
        if not self.axes:
            raise DescriptionError("axes: a machine needs at least one axis")
        for kind, values in (("axis names", [a.name for a in self.axes]),
                             ("node-IDs", [a.node_id for a in self.axes])):
            if len(set(values)) != len(values):
                raise DescriptionError(f"axes: {kind} repeat: {values}")
        if self.bus.controller_node_id in [a.node_id for a in self.axes]:
            raise DescriptionError(f"axes: node-ID {self.bus.controller_node_id} is the "
                                   "controller's (bus.controller_node_id)")
        if sum(axis.cutting for axis in self.axes) > 1:
            raise DescriptionError("axes: more than one axis has cutting = true")
        steps = {step.name for step in self.cycle.steps}
        profiles = {profile.name for profile in self.cycle.profiles}
        for index, axis in enumerate(self.axes):
            for move in axis.moves:
                if move.step not in steps:
                    raise DescriptionError(f"axes[{index}].moves: step {move.step!r} is not "
                                           f"a cycle step ({', '.join(sorted(steps))})")
                if move.profile not in profiles:
                    raise DescriptionError(f"axes[{index}].moves: profile {move.profile!r} "
                                           f"is not a cycle profile ({', '.join(profiles)})")
            order = [self.cycle.steps.index(self.cycle.step(m.step)) for m in axis.moves]
            if order != sorted(set(order)):
                raise DescriptionError(f"axes[{index}].moves: one move per step, in cycle "
                                       f"order, got steps {[m.step for m in axis.moves]}")
        if any(step.clamp is not None for step in self.cycle.steps) and self.clamp_axis is None:
            raise DescriptionError("cycle.steps: a step sets the clamp, but no axis has "
                                   "io.clamp_valve_bit")
        self._check_cob_ids()

    def _check_cob_ids(self) -> None:
        seen: dict[int, str] = {}
        for axis in self.axes:
            for transmit, pdos in ((False, axis.rpdos), (True, axis.tpdos)):
                for pdo in pdos:
                    cob = pdo.frame_cob_id(transmit, axis.node_id)
                    what = f"{axis.name} {'T' if transmit else 'R'}PDO{pdo.number}"
                    if cob in seen:
                        raise DescriptionError(f"axes: {what} and {seen[cob]} share COB-ID "
                                               f"0x{cob:03X}")
                    seen[cob] = what

    def axis(self, name: str) -> AxisSpec:
        """The axis called ``name``.

        Raises:
            DescriptionError: no such axis.
        """
        for axis in self.axes:
            if axis.name == name:
                return axis
        raise DescriptionError(f"no axis {name!r} (axes: "
                               f"{', '.join(a.name for a in self.axes)})")

    def axis_of_node(self, node_id: int) -> AxisSpec | None:
        """The axis whose drive is ``node_id``, or None."""
        return next((a for a in self.axes if a.node_id == node_id), None)

    @property
    def cutting_axis(self) -> AxisSpec | None:
        """The axis that pulls the broach, if the machine has one."""
        return next((a for a in self.axes if a.cutting), None)

    @property
    def clamp_axis(self) -> AxisSpec | None:
        """The axis whose drive switches the clamp valve, if any."""
        return next((a for a in self.axes if a.io.clamp_valve_bit is not None), None)

    @property
    def clamp_sensor_axis(self) -> AxisSpec | None:
        """The axis whose drive reads the clamp sensor, if any."""
        return next((a for a in self.axes if a.io.clamp_sensor_bit is not None), None)

    def stroke_steps(self) -> tuple[int, int]:
        """CycleStep codes of the cutting axis's move away from park (the cut) and of its move
        back (the return); -1 for what the machine does not have."""
        axis = self.cutting_axis
        cut = ret = -1
        if axis is None:
            return cut, ret
        for move in axis.moves:
            code = self.cycle.step(move.step).code
            if abs(move.to_m - axis.park_m) > PLACE_TOLERANCE_M:
                cut = code if cut < 0 else cut
            else:
                ret = code
        return cut, ret

    def replace_axis(self, name: str, **changes: object) -> MachineDescription:
        """The description with axis ``name``'s fields replaced (checked again)."""
        axes = tuple(dataclasses.replace(a, **changes) if a.name == name else a  # type: ignore[arg-type]
                     for a in self.axes)
        self.axis(name)
        return dataclasses.replace(self, axes=axes)
