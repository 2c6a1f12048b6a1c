"""The root of the tools' errors, and their tree.

Each error lives beside the code that raises it; all of them derive from :class:`ToolError`, so
a caller of any tool can catch every refusal the tools make on purpose in one clause. Those
that also derive from a built-in exception keep it, for callers that only know the standard
library::

    ToolError
     ├── CommandError               the command cannot run as asked; exit 2 (tools.args)
     │    ├── UsageError            an option value refused, after the usage line (tools.args)
     │    └── OutputStopped         a run's output failed; what was written stays (tools.bench)
     ├── LogError                   a CAN log cannot be read (tools.log_io)
     ├── BusOpenError               the bus the options describe cannot be opened (tools.log_io)
     ├── OutputError                a run folder cannot be written (tools.log_io)
     ├── PlotError                  figures cannot be drawn or written (tools.plot)
     ├── SummaryError, ValueError   a summary.json that is not one (tools.summary)
     ├── TraceError, ValueError     a trace.npz that is not one (tools.trace)
     ├── RuntimeDirError, RuntimeError   the per-user runtime directory is unsafe (tools.host_state)
     ├── SessionError, RuntimeError      a real-time session failed (tools.realtime_bench)
     │    └── SessionOutputError    its run folder could not be written
     ├── EngineError, RuntimeError  an evaluation engine failed (tools.tuning.engines)
     ├── TuningError, ValueError    tuning settings refused (tools.tuning.tuner)
     ├── SpaceError, ValueError     a parameter space refused (tools.tuning.space)
     ├── CacheError, ValueError     an evaluation cache unreadable (tools.tuning.cache)
     └── ResumeError, ValueError    a run folder that cannot be resumed (tools.tuning.session)

Not errors, and so outside the tree: ``StopRequestedError`` (a signal ends a session's wait),
``BudgetExhaustedError`` (the tuner's budget is spent) and ``_WriteFailed`` (tools.bench: a log
writer's OSError carried to the end of the run), which carry control flow.
"""

from __future__ import annotations

__all__ = ["ToolError"]


class ToolError(Exception):
    """Root of every error the tools raise on purpose; the message names the input."""
