"""The transports' error root, and its tree, under python-can's own (``can.CanError``)::

    can.CanError
     └── TransportError                       root of every error the transports raise
          ├── UnixCanError                    the `unixcan` transport's errors
          │    ├── UnixCanFrameError          a message cannot be put on the bus
          │    │                              (also can.CanOperationError, ValueError)
          │    ├── UnixCanChannelError        the channel name cannot be used
          │    │                              (also can.CanInitializationError, ValueError)
          │    └── UnixCanDirectoryError      a channel directory is not safe to use
          │                                   (also can.CanInitializationError)
          └── LockstepError                   the lockstep bus is misused
                                              (also can.CanOperationError)

Deriving from python-can's classes lets a caller that knows only python-can catch them as it
catches any interface's errors.
"""

from __future__ import annotations

import can

__all__ = ["LockstepError", "TransportError", "UnixCanChannelError", "UnixCanDirectoryError",
           "UnixCanError", "UnixCanFrameError"]


class TransportError(can.CanError):
    """Root of every error the transports raise."""


class UnixCanError(TransportError):
    """Root of every error raised by the `unixcan` transport."""


class UnixCanFrameError(UnixCanError, can.CanOperationError, ValueError):
    """A message cannot be put on the bus; the text names the offending field."""


class UnixCanChannelError(UnixCanError, can.CanInitializationError, ValueError):
    """The channel name cannot be used; the text names it."""


class UnixCanDirectoryError(UnixCanError, can.CanInitializationError):
    """A channel directory is not safe to use (owner, mode, kind) or a sharing setting is bad;
    the text names the path or setting and what to do."""


class LockstepError(TransportError, can.CanOperationError):
    """A lockstep bus was used in a way that cannot work in one thread."""
