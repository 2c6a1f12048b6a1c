"""CAN transports and timebases shared by the emulator, the firmware and the tools.

The buses are python-can interface plugins (``lockstep``, ``unixcan``), so every program opens
them with ``can.Bus(interface=..., channel=...)`` like any other bus.
"""

from transports.clock import Clock, VirtualClock, WallClock

__all__ = ["Clock", "VirtualClock", "WallClock"]
