"""The root of the tools' errors, and their tree.

Each error lives beside the code that raises it; all of them derive from :class:`ToolError`, so
a caller of any tool can catch every refusal the tools make on purpose in one clause. Those
that also derive from a built-in exception keep it, for callers that only know the standard
library::

    ToolError
     ├── CommandError               the command cannot run as asked; exit 2 (tools.args)
     │    └── UsageError            an option value refused, after the usage line (tools.args)
     ├── BusOpenError               the bus of the options cannot be opened (tools.bus.options)
     ├── PlotError                  figures cannot be drawn or written (tools.plot)
     ├── EngineError, RuntimeError  an evaluation engine failed (tools.tuning.engines)
     ├── TuningError, ValueError    tuning settings refused (tools.tuning.tuner)
     ├── SpaceError, ValueError     a parameter space refused (tools.tuning.space)
     ├── CacheError, ValueError     an evaluation cache unreadable (tools.tuning.cache)
     └── ResumeError, ValueError    a run folder that cannot be resumed (tools.tuning.session)

Not an error, and so outside the tree: ``BudgetExhaustedError`` (the tuner's budget is spent),
which carries control flow.

What the tools stand on raises its own: a run, a session, its logs, trace and summary raise
``rig.errors.RigError`` (its tree is drawn in ``rig/errors.py``); ``broach`` reports one that
reaches it as a :class:`~tools.args.CommandError` (exit 2, named).
"""

from __future__ import annotations

__all__ = ["ToolError"]


class ToolError(Exception):
    """Root of every error the tools raise on purpose; the message names the input."""
