"""The root of the rig's errors, and their tree.

Each error lives beside the code that raises it; all of them derive from :class:`RigError`, so
a caller that builds or runs a machine (a command, a HIL test, a benchmark) can catch every
refusal the rig makes on purpose in one clause. Those that also derive from a built-in
exception keep it, for callers that only know the standard library::

    RigError
     ├── OutputStopped              a run's output failed; what was written stays (rig.lockstep)
     ├── LogError                   a CAN log cannot be read (rig.log_io)
     ├── OutputError                a run folder cannot be written (rig.log_io)
     ├── SummaryError, ValueError   a summary.json that is not one (rig.summary)
     ├── TraceError, ValueError     a trace.npz that is not one (rig.trace)
     ├── RuntimeDirError, RuntimeError   the per-user runtime directory is unsafe (rig.host_state)
     ├── CpuPlanError, ValueError   a session's CPUs cannot be planned so (rig.cpu_plan)
     └── SessionError, RuntimeError      a real-time session failed (rig.session)
          └── SessionOutputError    its run folder could not be written

Not errors, and so outside the tree: ``StopRequestedError`` (rig.session: a signal ends a
session's wait) and ``_WriteFailed`` (rig.lockstep: a log writer's OSError carried to the end
of the run), which carry control flow.

The command line (``tools``) has its own root, ``ToolError``; ``broach`` reports a RigError
that reaches it as it reports a ``CommandError`` (exit 2, the message naming the input).
"""

from __future__ import annotations

__all__ = ["RigError"]


class RigError(Exception):
    """Root of every error the rig raises on purpose; the message names the input."""
