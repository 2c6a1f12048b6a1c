"""The two rig targets that run on the wall clock: ``realtime`` and ``external``."""

from __future__ import annotations

import tempfile
import threading
from pathlib import Path
from typing import Any

import can

from controller_fw.firmware import Firmware
from controller_fw.realtime import RealtimeOptions, RealtimeReport, RealtimeRunner
from hil_tests.rig import ListeningRig, RigSpec
from tools.bench import BenchOptions
from tools.realtime_bench import RealtimeSession, SessionOptions, choose_bus


class RealtimeRig(ListeningRig):
    """``broach bench --realtime``: emulator and firmware processes; this process listens."""

    target = "realtime"

    def __init__(self, options: BenchOptions, spec: RigSpec) -> None:
        super().__init__(options)
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        out_dir = spec.out_dir
        if out_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="hil-realtime-")
            out_dir = Path(self._tmp.name)
        interface, channel = choose_bus(spec.interface, spec.channel)
        fw = options.firmware_config()
        self.session = RealtimeSession(SessionOptions(
            out_dir=out_dir, interface=interface, channel=channel, cycles=options.cycles,
            stroke_mm=options.stroke_mm, cut_speed_mm_s=options.cut_speed_mm_s,
            return_speed_mm_s=options.return_speed_mm_s, seed=options.seed,
            material_factor=options.material_factor, no_lift=fw.lift is None,
        ))
        self._listen(can.Bus(interface=interface, channel=channel))
        self.session.start()

    def close(self) -> dict[str, Any]:
        """Tear the session down; its summary."""
        try:
            summary = self.session.stop()
        finally:
            self._stop_listening()
            if self._tmp is not None:
                self._tmp.cleanup()
        return summary


class ExternalRig(ListeningRig):
    """An existing bus with real or externally emulated drives; the firmware runs here."""

    target = "external"

    def __init__(self, options: BenchOptions, spec: RigSpec) -> None:
        super().__init__(options)
        assert spec.interface is not None and spec.channel is not None
        self._bus = can.Bus(interface=spec.interface, channel=spec.channel)
        self.runner = RealtimeRunner(self._bus, options.firmware_config(), RealtimeOptions())
        self.report: RealtimeReport | None = None
        self._listen(can.Bus(interface=spec.interface, channel=spec.channel))
        self._thread = threading.Thread(target=self._run, name="hil-firmware", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        self.report = self.runner.run()

    @property
    def firmware(self) -> Firmware:
        """The firmware running in this process against the external drives."""
        return self.runner.firmware

    def close(self) -> dict[str, Any]:
        """Quick-stop, let the loop end, release the buses."""
        self.runner.request("estop")
        self._thread.join(timeout=5.0)
        self._stop_listening()
        self._bus.shutdown()
        return self.report.as_dict() if self.report is not None else {}
