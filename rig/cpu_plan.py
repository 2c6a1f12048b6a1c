"""Which CPUs the parts of a real-time session run on.

Without a plan every process of a session may run on every CPU the session may use. With one
(:func:`cpu_plan` given the firmware's CPU) the firmware has its CPU to itself, as the control
task of a real-time controller has an isolated core: it is pinned there, and the emulated
drives, the session's recorder threads and the dashboard run on the other CPUs, so that
nothing else runs on the firmware's CPU between its cycles and it finds its code and data in
that CPU's caches. Idle polling (:mod:`rig.idle_poll`) then keeps only the firmware's CPU
from halting; the others halt when idle as usual.

Measured on a 2-vCPU virtual machine, 60 s each (``benchmarks/realtime_loop.py --seconds 60
--poll-idle-cpus``, with and without ``--pin``): with every CPU shared and polled,
``firmware cycle()`` p99 92-131 µs and 0.026-0.039 % of the deadlines missed; with the
firmware alone on its polled CPU, p99 84-88 µs and none missed.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any

from rig.errors import RigError


class CpuPlanError(RigError, ValueError):
    """A CPU plan that cannot be made on this machine; the message says why."""


@dataclass(frozen=True)
class CpuPlan:
    """The CPUs of each part of a session.

    Attributes:
        firmware: the firmware's CPUs (None: not pinned).
        others: the CPUs of the emulator, the recorder and the dashboard (None: not pinned).
        polled: the CPUs kept from halting when idle (empty: none).
    """

    firmware: tuple[int, ...] | None
    others: tuple[int, ...] | None
    polled: tuple[int, ...]

    @staticmethod
    def cpu_args(cpus: tuple[int, ...] | None) -> list[str]:
        """``--cpu N`` for each of ``cpus``: the option ``broach control`` and ``broach
        emulate`` take (nothing when not pinned)."""
        return [arg for cpu in cpus or () for arg in ("--cpu", str(cpu))]

    def as_dict(self) -> dict[str, Any]:
        """The plan as plain values, for a summary."""
        return {"firmware": list(self.firmware) if self.firmware is not None else None,
                "others": list(self.others) if self.others is not None else None,
                "polled": list(self.polled)}


def cpu_plan(firmware_cpu: int | None, poll_idle: bool, available: Collection[int]) -> CpuPlan:
    """The plan for a session that may use the CPUs ``available``: the firmware alone on
    ``firmware_cpu`` and the rest on the other CPUs (None: no pinning), with its CPU (or
    every CPU, without a firmware CPU) kept from halting when ``poll_idle``.

    Raises:
        CpuPlanError: ``firmware_cpu`` is not one of ``available``, or it is the only one
            (nothing would be left for the drives).
    """
    cpus = tuple(sorted(available))
    if firmware_cpu is None:
        return CpuPlan(None, None, cpus if poll_idle else ())
    if firmware_cpu not in cpus:
        raise CpuPlanError(f"firmware CPU {firmware_cpu} is not one this session may run on "
                           f"({', '.join(map(str, cpus))})")
    others = tuple(cpu for cpu in cpus if cpu != firmware_cpu)
    if not others:
        raise CpuPlanError(f"a CPU of its own for the firmware needs two CPUs at least; this "
                           f"session may run on CPU {firmware_cpu} only")
    return CpuPlan((firmware_cpu,), others, (firmware_cpu,) if poll_idle else ())


def describe_plan(plan: Mapping[str, Any] | None) -> str:
    """One line for a summary's ``cpu_plan`` (:meth:`CpuPlan.as_dict`; None: a session that
    did not say, which had none)."""
    if not plan or plan.get("firmware") is None:
        return "shared: every process may run on every CPU"
    firmware = ", ".join(map(str, plan["firmware"]))
    others = ", ".join(map(str, plan["others"]))
    return (f"the firmware alone on CPU {firmware}; the emulator, the recorder and the "
            f"dashboard on CPU {others}")
