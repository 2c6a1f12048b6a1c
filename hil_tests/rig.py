"""The rig a HIL test runs on: a machine on a CAN bus, and a listener that decodes it.

Every target exposes the same things to a test: :meth:`Rig.run_until` (let the machine run
until a condition on what the bus shows holds), :meth:`Rig.snapshot` (the decoded state of
every drive, the machine and the bus, from the frames alone), the last frames for failure
reports, and the firmware's commands (:meth:`Rig.command`: pause, resume, finish, estop; on
the wall-clock targets they go over the bus as CTRL_COMMAND frames). Targets:

- ``lockstep``: firmware, emulated drives and plants in this process, one period at a time in
  virtual time; deterministic; fault injection and plant access available.
- ``realtime``: ``broach bench --realtime`` — emulator and firmware as separate processes at
  the SYNC rate on vcan0 or the cross-process ``unixcan`` bus; this process listens.
- ``external``: an existing bus with real or externally emulated drives; the firmware runs as
  its own real-time process against them; no fault injection, no plant access.
"""

from __future__ import annotations

import threading
import time
import warnings
from abc import abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import can

from bus_observer.model import BusModel
from bus_observer.views import DriveView, Snapshot
from controller_fw.config import FirmwareConfig
from controller_fw.firmware import Firmware
from controller_fw.status import Phase
from dbc import MachineDescription, contract_for, load_machine
from dbc.dbc_file import CONTROLLER_COMMANDS
from drive_emulator.drive import ServoDrive
from drive_emulator.faults import Fault, FaultInjector
from rig.lockstep import BenchOptions, LockstepBench
from rig.realtime_summary import host_starved
from transports.frames import data_frame

TARGETS = ("lockstep", "realtime", "external")
FRAMES_KEPT = 300
FIRST_FRAMES_KEPT = 600_000
"""At most this many frames kept from the rig's start until the machine cycle starts: a whole
bring-up, homing from anywhere in the stroke included (the firmware's timeouts, 92.5 s, at
about 6 frames per ms)."""
CHECK_EVERY_CYCLES = 10
LAST_FRAMES_S = 2.0
"""How long a listening rig still waits once the machine has ended: its recorder hands
frames over in batches, and a busy host delays them."""


def bring_up_s(config: FirmwareConfig | None = None,
               machine: MachineDescription | None = None) -> float:
    """The firmware's boot, enable and homing timeouts together, s (default: the default
    configuration on the paper's machine)."""
    config = config or FirmwareConfig()
    machine = machine or load_machine()
    cycles = (config.boot_timeout_cycles + config.enable_timeout_cycles
              + config.homing_timeout_cycles)
    return cycles * machine.bus.period_s


STARVED = "host starved: "
"""How a reason to skip begins when the session's own figures say the host held it up."""


def session_faults(session: dict[str, Any]) -> str:
    """What a wall-clock session reported when it ended: its faults and the longest stalls
    of its processes (from its ``close()`` summary)."""
    faults = "; ".join(session.get("faults") or []) or "no fault reported"
    stalls = session.get("host_stalls") or {}
    shown = ", ".join(f"{name} {ms:.1f}" for name, ms in stalls.items() if ms is not None)
    return f"{faults}; {shown}" if shown else faults


@dataclass(frozen=True)
class Unfinished:
    """A closed session that did not get where its test waited: why, and its last frames."""

    starved: bool
    """The session's own figures say the host held it up."""
    why: str
    """Its faults and longest stalls (:func:`session_faults`)."""
    report: str
    """The last frames and drive states (:meth:`Rig.describe`)."""

    @property
    def prefix(self) -> str:
        """:data:`STARVED` when the host starved it, else nothing."""
        return STARVED if self.starved else ""


def close_unfinished(rig: Rig, attempt: int, attempts: int) -> Unfinished | None:
    """Close ``rig``, whose session did not get where the test waited. None when the host
    starved it and an attempt is left (a warning says so: run it again); else what to report."""
    report = rig.describe()
    session = rig.close()
    starved = rig.target != "lockstep" and host_starved(session)
    why = session_faults(session)
    if starved and attempt < attempts:
        warnings.warn(f"attempt {attempt} of {attempts}: the host starved the real-time "
                      f"session ({why}); running it again", stacklevel=2)
        return None
    return Unfinished(starved, why, report)


class RigUnsupported(Exception):  # noqa: N818 - a reason to skip, not an error
    """The target cannot do what the test needs (the message says why)."""


@dataclass(frozen=True)
class RigSpec:
    """Which target, which bus (``external``, or a chosen ``realtime`` bus), which machine.

    Attributes:
        target: ``lockstep``, ``realtime`` or ``external``.
        interface: python-can interface of the bus.
        channel: its channel.
        out_dir: where a wall-clock session writes its run folder (default: temporary).
        machine: the machine description every scenario runs instead of the test's own
            (a real machine's, with its DCFs).
        config: the firmware configuration every scenario starts from.
    """

    target: str = "lockstep"
    interface: str | None = None
    channel: str | None = None
    out_dir: Path | None = None
    machine: Path | None = None
    config: Path | None = None

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise ValueError(f"rig target must be one of {', '.join(TARGETS)}, "
                             f"got {self.target!r}")
        if self.target == "external" and (self.interface is None or self.channel is None):
            raise ValueError("the external rig needs --rig-interface and --rig-channel")


class Rig(can.Listener):
    """What every target offers a test (and a python-can listener of its bus)."""

    target = "abstract"
    injection = False
    physics = False

    def __init__(self, options: BenchOptions) -> None:
        self.options = options
        self.machine = options.machine_description()
        self.contract = contract_for(self.machine)
        self.model = BusModel(self.contract)
        self.frames: deque[can.Message] = deque(maxlen=FRAMES_KEPT)
        self.listeners: list[can.Listener] = []
        self.first_frames: list[can.Message] = []
        self._keeping_first_frames = True
        self._cycle_steps = frozenset(step.code for step in self.machine.cycle.steps)

    def bring_up_s(self) -> float:
        """The longest the firmware may take from its start to the machine cycle: its own
        boot, enable and homing timeouts (homing from anywhere in the stroke), s."""
        return bring_up_s(self.options.firmware_config(), self.machine)

    def add_listener(self, listener: can.Listener) -> None:
        """Also give every frame from now on to ``listener`` (a meter, a logger)."""
        self.listeners.append(listener)

    # a python-can Listener, so the target can hand frames straight to the rig
    def on_message_received(self, msg: can.Message) -> None:
        """Take one frame into the decoded model and the last-frames buffer."""
        self.frames.append(msg)
        self.model.feed(msg)
        if self._keeping_first_frames:
            self.first_frames.append(msg)
            self._keeping_first_frames = (len(self.first_frames) < FIRST_FRAMES_KEPT
                                          and self.model.step not in self._cycle_steps)
        for listener in self.listeners:
            listener.on_message_received(msg)

    def snapshot(self) -> Snapshot:
        """The decoded state of drives, machine and bus, from the frames alone."""
        return self.model.snapshot()

    def drive(self, node_id: int) -> DriveView:
        """One drive as the bus shows it."""
        return self.snapshot().drive(node_id)

    def lost_frames(self) -> int | None:
        """Frames of the bus this process did not receive (its receive queue overflowed),
        where the bus counts them; None where it cannot tell or nothing can be lost."""
        return None

    @abstractmethod
    def run_until(self, predicate: Callable[[Rig], bool], timeout_s: float) -> bool:
        """Run until ``predicate(rig)`` holds (True) or ``timeout_s`` of machine time passes."""

    @abstractmethod
    def now_s(self) -> float:
        """The rig's clock (virtual in lockstep, wall otherwise), s."""

    def ram_position_mm(self) -> float:
        """The ram's position: the plant's truth where the rig has it, else the bus's."""
        axis = self.machine.cutting_axis
        if axis is None:
            return 0.0
        return self.drive(axis.node_id).position_mm or 0.0

    def drive_state(self, node_id: int) -> str | None:
        """A drive's CiA 402 state: the drive's own where the rig has it, else the bus's."""
        return self.drive(node_id).state

    @abstractmethod
    def command(self, what: str) -> None:
        """Give the firmware a command: ``pause``, ``resume``, ``finish`` or ``estop``."""

    @property
    def firmware(self) -> Firmware:
        """The firmware object, where it runs in this process."""
        raise RigUnsupported(f"the {self.target} rig runs the firmware in another process")

    @property
    def drives(self) -> list[ServoDrive]:
        """The emulated drives, for plant access."""
        raise RigUnsupported(f"the {self.target} rig has no access to the drives' physics")

    def inject(self, fault: Fault, node_id: int) -> None:
        """Inject ``fault`` into drive ``node_id`` now."""
        raise RigUnsupported(f"the {self.target} rig cannot inject faults")

    def injected(self) -> int:
        """How many times the injected faults acted (frames dropped, delayed, ...)."""
        raise RigUnsupported(f"the {self.target} rig cannot inject faults")

    def close(self) -> dict[str, Any]:
        """Stop the machine and release the bus; what the target reports."""
        return {}

    def describe(self, frames: int = 40) -> str:
        """The last frames decoded and the decoded state of every drive, for a failed test."""
        lines = [f"rig target: {self.target}", "last frames:"]
        for msg in list(self.frames)[-frames:]:
            codec = self.contract.codec_for_id(msg.arbitration_id)
            decoded = ""
            if codec is not None and len(msg.data) == codec.length:
                try:
                    decoded = " ".join(f"{k}={v}" for k, v in codec.decode_dict(msg.data).items())
                except ValueError:
                    decoded = "(undecodable)"
            name = codec.name if codec else "?"
            lines.append(f"  {msg.timestamp:10.4f} {msg.arbitration_id:03X} {name:14s} "
                         f"{bytes(msg.data).hex(' ')}  {decoded}")
        snap = self.snapshot()
        lines.append("drives:")
        for view in snap.drives:
            lines.append(
                f"  node {view.node_id} ({view.axis}): nmt {view.nmt} state {view.state} "
                f"mode {view.mode} pos {view.position_mm} mm vel {view.velocity_mm_s} mm/s "
                f"torque {view.torque_nm} N·m error 0x{view.error_code or 0:04X} "
                f"emcy {[f'0x{e.code:04X}' for e in view.emcy_history[:4]]}"
            )
        m = snap.machine
        lines.append(f"machine: step {m.step_name} cycles {m.cycle_count} "
                     f"tracking error {m.tracking_error_mm} mm force {m.force_kn} kN")
        lost = self.lost_frames()
        if lost:
            lines.append(f"frames this process lost (receive queue full): {lost}")
        return "\n".join(lines)


class LockstepRig(Rig):
    """Firmware, drives and plants in this process, stepped in virtual time."""

    target = "lockstep"
    injection = True
    physics = True

    def __init__(self, options: BenchOptions) -> None:
        super().__init__(options)
        self.world = LockstepBench(options)
        self.injectors: dict[int, FaultInjector] = {}

    @property
    def firmware(self) -> Firmware:
        """The firmware object (same code as on the controller)."""
        return self.world.firmware

    @property
    def drives(self) -> list[ServoDrive]:
        """The emulated drives, main first."""
        return self.world.drives

    def now_s(self) -> float:
        """Virtual time, s."""
        return self.world.clock.now_ns() / 1e9

    def ram_position_mm(self) -> float:
        """The plant's ram position (no sensor glitch, no stale frame)."""
        return self.world.drives[0].model.position_m * 1e3

    def drive_state(self, node_id: int) -> str | None:
        """The drive's own power state (seen even when it cannot transmit)."""
        drive = next((d for d in self.world.drives if d.node_id == node_id), None)
        return None if drive is None else drive.device.state.value

    def step(self) -> None:
        """One control period."""
        self.world.step([self])

    def command(self, what: str) -> None:
        """Call the firmware's command ``what`` (as a CTRL_COMMAND frame would)."""
        fw = self.world.firmware
        actions = {"pause": fw.pause, "resume": fw.resume, "finish": fw.stop_at_end_of_cycle,
                   "estop": fw.emergency_stop}
        if what not in actions:
            raise ValueError(f"unknown command {what!r}: expected {', '.join(actions)}")
        actions[what]()

    def run_until(self, predicate: Callable[[Rig], bool], timeout_s: float) -> bool:
        """Step until the predicate holds (checked every 10 ms) or the machine time is up."""
        end_ns = self.world.clock.now_ns() + round(timeout_s * 1e9)
        world = self.world
        while world.clock.now_ns() < end_ns:
            for _ in range(CHECK_EVERY_CYCLES):
                world.step([self])
            if predicate(self):
                return True
        return False

    def inject(self, fault: Fault, node_id: int) -> None:
        """Arm ``fault`` on drive ``node_id`` from now."""
        injector = self.injectors.get(node_id)
        if injector is None:
            drive = next(d for d in self.world.drives if d.node_id == node_id)
            injector = self.injectors[node_id] = FaultInjector(drive, seed=self.options.seed)
        injector.inject(fault)

    def injected(self) -> int:
        """How many times the injected faults acted, over every drive."""
        return sum(sum(i.counts.values()) for i in self.injectors.values())

    def close(self) -> dict[str, Any]:
        """Release the lockstep channel."""
        self.world.close()
        return {"cycles": self.world.cycles}


class ListeningRig(Rig):
    """A rig whose machine runs on a real clock; frames from the bus feed the model (from a
    thread of this process: :meth:`on_message_received`), and the test waits on them."""

    def __init__(self, options: BenchOptions) -> None:
        super().__init__(options)
        self._changed = threading.Condition()
        self._frames_seen = 0
        self._command_codec = self.contract.codec("CTRL_COMMAND")
        self._command_sequence = 0

    def on_message_received(self, msg: can.Message) -> None:
        """Take the frame and wake a waiting test every 10 frames."""
        with self._changed:
            super().on_message_received(msg)
            self._frames_seen += 1
            if self._frames_seen % CHECK_EVERY_CYCLES == 0:
                self._changed.notify_all()

    def snapshot(self) -> Snapshot:
        """The decoded state (taken under the listener's lock)."""
        with self._changed:
            return self.model.snapshot()

    @abstractmethod
    def send(self, msg: can.Message) -> None:
        """Put a frame on the rig's bus."""

    def command(self, what: str) -> None:
        """Send the firmware command ``what`` as a CTRL_COMMAND frame."""
        codes = {name: value for value, name in CONTROLLER_COMMANDS}
        if what not in codes or what == "none":
            raise ValueError(f"unknown command {what!r}: expected pause, resume, finish, estop")
        self._command_sequence = (self._command_sequence + 1) % 256
        data = self._command_codec.encode((codes[what], self._command_sequence))
        self.send(data_frame(self._command_codec.frame_id, data))

    def now_s(self) -> float:
        """Monotonic wall time, s."""
        return time.monotonic()

    def machine_ended(self) -> bool:
        """Whether the machine stopped for good (its firmware process ended): nothing a test
        waits for can come after that."""
        return False

    def run_until(self, predicate: Callable[[Rig], bool], timeout_s: float) -> bool:
        """Wait, woken by frames, until the predicate holds or the wall time is up; once the
        machine has ended, only as long as its last frames take to arrive."""
        deadline = time.monotonic() + timeout_s
        ended = False
        with self._changed:
            while True:
                if predicate(self):
                    return True
                now = time.monotonic()
                if not ended and self.machine_ended():
                    ended = True
                    deadline = min(deadline, now + LAST_FRAMES_S)
                remaining = deadline - now
                if remaining <= 0:
                    return False
                self._changed.wait(min(remaining, 0.1))


def phase_is(*phases: Phase) -> Callable[[Rig], bool]:
    """Predicate: the firmware (lockstep) is in one of ``phases``."""
    return lambda rig: rig.firmware.status.phase in phases


def with_options(options: BenchOptions, **changes: Any) -> BenchOptions:
    """``options`` with fields replaced (a shorthand for scenarios)."""
    return replace(options, **changes)
