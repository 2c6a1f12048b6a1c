"""The two rig targets that run on the wall clock: ``realtime`` and ``external``.

Both are a real-time bench session (:class:`~rig.session.RealtimeSession`): the
firmware runs as its own process (``broach control``, with its scheduling and overrun
policy) with the test's machine description and configuration, and this process listens on
the bus and commands the firmware over it (CTRL_COMMAND). ``realtime`` starts the emulated
drives as a process too; ``external`` finds its drives on the bus already (real ones, or
``broach emulate`` started elsewhere). Every scenario starts a new firmware process, whose
bring-up takes the drives back from whatever the previous one left: NMT reset node (faults of
a cause that is gone reset, parameters as stored), re-configuration of every PDO.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import can

from hil_tests.rig import ListeningRig, RigSpec
from rig.lockstep import BenchOptions
from rig.session import RealtimeSession, SessionOptions, choose_bus


class SessionRig(ListeningRig):
    """A real-time session on a bus; this process listens and sends commands."""

    external_drives = False

    def __init__(self, options: BenchOptions, spec: RigSpec) -> None:
        super().__init__(options)
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._summary: dict[str, Any] | None = None
        out_dir = spec.out_dir
        if out_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix=f"hil-{self.target}-")
            out_dir = Path(self._tmp.name)
        interface, channel = choose_bus(spec.interface, spec.channel)
        self.session = RealtimeSession(SessionOptions(  # its recorder feeds this rig's model
            out_dir=out_dir, interface=interface, channel=channel, machine=self.machine,
            firmware=options.firmware_config(), external_drives=self.external_drives,
            seed=options.seed, material_factor=options.material_factor,
        ), listeners=(self,))
        self.session.start()

    def send(self, msg: can.Message) -> None:
        """Send on the session's bus."""
        self.session.send(msg)

    def machine_ended(self) -> bool:
        """The session's firmware process has ended (done, faulted, or killed)."""
        return self.session.group.exit_codes().get("firmware") is not None

    def lost_frames(self) -> int | None:
        """Frames the session's recorder (this rig's source) did not receive, where the bus
        counts them (``unixcan``); None where it cannot tell."""
        return self.session.lost_frames()

    def close(self) -> dict[str, Any]:
        """Tear the session down; its summary (the same one when called again)."""
        if self._summary is not None:
            return self._summary
        try:
            self._summary = self.session.stop()
        finally:
            if self._tmp is not None:
                self._tmp.cleanup()
        return self._summary


class RealtimeRig(SessionRig):
    """``broach bench --realtime``: emulator and firmware processes; this process listens."""

    target = "realtime"


class ExternalRig(SessionRig):
    """Real drives (or an emulator started elsewhere) on the given bus; the firmware runs as
    its own real-time process against them."""

    target = "external"
    external_drives = True
