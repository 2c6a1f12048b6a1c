"""What a lockstep loop does at the end of its cycles: take a stop request, report progress.

A loop that writes several logs per frame must not be interrupted between two of its writers:
within :func:`interrupts_at_cycle_ends` Ctrl-C and SIGTERM only set :attr:`StopRequest.requested`,
which the loop checks once per cycle. It calls its progress callback every
:data:`CHECK_EVERY_CYCLES` cycles.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Final

CHECK_EVERY_CYCLES: Final = 256
"""How often the loop calls the progress (a power of two: the loop tests a mask)."""


class StopRequest:
    """Set by SIGINT or SIGTERM inside :func:`interrupts_at_cycle_ends`."""

    def __init__(self) -> None:
        self.requested = False


@contextmanager
def interrupts_at_cycle_ends() -> Iterator[StopRequest]:
    """Within the block Ctrl-C and SIGTERM only ask the loop to stop at its next cycle end.

    A loop that writes several logs per frame would otherwise be interrupted between two of
    its writers; it checks :attr:`StopRequest.requested` once per cycle instead. Outside the
    main thread (where Python delivers no signals) the block changes nothing.
    """
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def request(signum: int, frame: FrameType | None) -> None:
        stop.requested = True

    previous = {sig: signal.signal(sig, request) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
