"""The rig a run of the suite asks for: lockstep in this process, or a live session."""

from __future__ import annotations

from dataclasses import replace

from controller_fw.config_file import load_config
from dbc import load_machine
from hil_tests.rig import LockstepRig, Rig, RigSpec
from hil_tests.rig_live import ExternalRig, RealtimeRig
from rig.lockstep import BenchOptions


def make_rig(spec: RigSpec, options: BenchOptions) -> Rig:
    """The rig of ``spec.target`` running ``options`` (on the spec's machine and
    configuration, when it names them)."""
    if spec.machine is not None:
        options = replace(options, machine=load_machine(spec.machine))
    if spec.config is not None:
        options = replace(options, firmware=load_config(spec.config))
    if spec.target == "lockstep":
        return LockstepRig(options)
    if spec.target == "realtime":
        return RealtimeRig(options, spec)
    return ExternalRig(options, spec)
