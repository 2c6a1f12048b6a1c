"""Emulated drives served in real time by background threads, for third-party masters in tests.

Each drive gets its own bus and thread: the thread blocks on the bus for at most a millisecond
(a frame wakes it at once), then services the drive against the wall clock. Errors raised in
a thread are re-raised by :meth:`DriveThreads.stop`.
"""

from __future__ import annotations

import threading
from collections import deque

import can

from drive_emulator.config import DriveConfig
from drive_emulator.drive import ServoDrive
from transports.clock import WallClock

WAIT_S = 0.001


class WaitingBus(can.BusABC):
    """A bus that can block until a frame arrives without taking it from the drive."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.channel_info = f"waiting {inner.channel_info}"
        self._stash: deque[can.Message] = deque()
        super().__init__(channel=self.channel_info)

    def wait(self, timeout_s: float) -> None:
        """Block until a frame is there or ``timeout_s`` passed."""
        if not self._stash:
            msg = self.inner.recv(timeout_s)
            if msg is not None:
                self._stash.append(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send on the inner bus."""
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._stash:
            return self._stash.popleft(), False
        return self.inner.recv(0.0 if timeout is None else timeout), False

    def shutdown(self) -> None:
        """Shut the inner bus down too."""
        super().shutdown()
        self.inner.shutdown()


class DriveThreads:
    """Drives on python-can buses, each serviced by its own thread in real time."""

    def __init__(self, configs: list[DriveConfig], interface: str, channel: str) -> None:
        self.clock = WallClock()
        self.buses = [WaitingBus(can.Bus(interface=interface, channel=channel))
                      for _ in configs]
        self.drives = [ServoDrive(bus, self.clock, config)
                       for bus, config in zip(self.buses, configs, strict=True)]
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._errors: list[BaseException] = []
        self._threads = [threading.Thread(target=self._serve, args=(drive, bus), daemon=True,
                                          name=f"drive-{drive.node_id}")
                         for drive, bus in zip(self.drives, self.buses, strict=True)]
        for thread in self._threads:
            thread.start()

    def _serve(self, drive: ServoDrive, bus: WaitingBus) -> None:
        try:
            while not self._stop.is_set():
                bus.wait(WAIT_S)
                with self.lock:
                    drive.service()
        except BaseException as exc:  # handed to the test by stop()
            self._errors.append(exc)

    def stop(self) -> None:
        """Stop the threads, close the buses, re-raise what a thread raised."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        for bus in self.buses:
            bus.shutdown()
        if self._errors:
            raise self._errors[0]
