"""The HIL rig on the pytest command line, failure reports, and the closing summary.

    pytest hil_tests                          # lockstep (default)
    pytest hil_tests --rig realtime           # processes on vcan0 or unixcan
    pytest hil_tests --rig external --rig-interface socketcan --rig-channel can0 \
        [--rig-machine machine.toml] [--rig-config firmware.toml]

``--rig-machine`` is the machine description every scenario runs (default: the paper's); the
per-node tests run once for each of its axes.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator
from pathlib import Path
from typing import Any

import pytest

from dbc import load_machine
from hil_tests.rig import TARGETS, Rig, RigSpec, RigUnsupported
from hil_tests.rigs import make_rig
from hil_tests.summary import HilSummary
from rig.lockstep import BenchOptions

NEEDS = {
    "injection": "fault injection",
    "physics": "access to the plant's physics",
    "firmware_access": "the firmware object in this process",
}
CAN_DO = {
    "lockstep": {"injection", "physics", "firmware_access"},
    "realtime": set(),
    "external": set(),
}


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hil", "hardware-in-the-loop rig")
    group.addoption("--rig", choices=TARGETS, default="lockstep",
                    help="rig target: lockstep (default), realtime or external")
    group.addoption("--rig-interface", default=None,
                    help="python-can interface of the external (or a chosen realtime) bus")
    group.addoption("--rig-channel", default=None, help="channel on that interface")
    group.addoption("--rig-machine", type=Path, default=None, metavar="FILE",
                    help="machine description of the rig (default: dbc/machine.toml)")
    group.addoption("--rig-config", type=Path, default=None, metavar="FILE",
                    help="firmware configuration of the rig (default: the built-in one)")


def pytest_configure(config: pytest.Config) -> None:
    config.pluginmanager.register(HilSummary(config.getoption("--rig")), "hil-summary")


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """``node``: every drive of the rig's machine description."""
    if "node" in metafunc.fixturenames:
        machine = load_machine(metafunc.config.getoption("--rig-machine"))
        metafunc.parametrize("node", [axis.node_id for axis in machine.axes])


def pytest_runtest_setup(item: pytest.Item) -> None:
    target = item.config.getoption("--rig")
    for marker, what in NEEDS.items():
        if item.get_closest_marker(marker) and marker not in CAN_DO[target]:
            pytest.skip(f"needs {what}, which the {target} rig does not have")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]
                              ) -> Generator[None, Any, None]:
    outcome = yield
    report = outcome.get_result()
    if report.when == "call" and report.failed:
        for rig in getattr(item, "hil_rigs", []):
            report.sections.append(("rig state at the failure", rig.describe()))


@pytest.fixture(scope="session")
def rig_spec(request: pytest.FixtureRequest) -> RigSpec:
    """Target and bus chosen on the command line."""
    config = request.config
    return RigSpec(config.getoption("--rig"), config.getoption("--rig-interface"),
                   config.getoption("--rig-channel"), machine=config.getoption("--rig-machine"),
                   config=config.getoption("--rig-config"))


@pytest.fixture
def open_rig(rig_spec: RigSpec, request: pytest.FixtureRequest) -> Iterator[Callable[..., Rig]]:
    """Open a rig running given bench options; closed after the test."""
    rigs: list[Rig] = []
    request.node.hil_rigs = rigs

    def opener(options: BenchOptions | None = None) -> Rig:
        try:
            rig = make_rig(rig_spec, options or BenchOptions(machine_cycle=True))
        except RigUnsupported as why:
            pytest.skip(str(why))
        rigs.append(rig)
        return rig

    yield opener
    for rig in rigs:
        rig.close()
    rigs.clear()  # the test item outlives the test: keep no machine alive with it


@pytest.fixture
def hil(request: pytest.FixtureRequest) -> HilSummary:
    """The run's summary: ``hil.figure(name, value, unit)``, ``hil.fault(...)``."""
    summary = request.config.pluginmanager.get_plugin("hil-summary")
    assert isinstance(summary, HilSummary)
    summary.current_test = request.node.nodeid
    return summary


