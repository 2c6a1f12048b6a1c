"""Property tests: the CiA 402 state machines (device and master) and the motion plans."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller_fw.master import enable_command
from controller_fw.sequencer import Sequencer
from dbc import load_machine
from dbc.cia402 import STATE_BITS, PowerState, state_from_statusword
from dbc.machine_file import variant
from drive_emulator.cia402 import Cia402Device

CONTROLWORDS = st.sampled_from([0x00, 0x02, 0x06, 0x07, 0x0F, 0x80, 0x86, 0x1F, 0x0B, 0x04])
EVENTS = st.lists(st.one_of(CONTROLWORDS, st.just("fault"), st.just("done")), max_size=40)


@settings(max_examples=300, deadline=None)
@given(events=EVENTS)
def test_device_state_machine_keeps_its_invariants(events: list[int | str]) -> None:
    device = Cia402Device()
    device.initialise()
    previous_reset_bit = False
    for event in events:
        before = device.state
        if event == "fault":
            device.fault()
            if before not in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
                assert device.state is PowerState.FAULT_REACTION_ACTIVE
            continue
        if event == "done":
            device.reaction_complete()
            continue
        assert isinstance(event, int)
        after = device.apply_controlword(event)
        rising = bool(event & 0x80) and not previous_reset_bit
        previous_reset_bit = bool(event & 0x80)
        # The statusword always decodes back to the state it reports.
        assert state_from_statusword(STATE_BITS[after] | 0x200) is after
        # A fault is left only through a rising edge of the fault-reset bit.
        if before is PowerState.FAULT and after is not PowerState.FAULT:
            assert rising and after is PowerState.SWITCH_ON_DISABLED
        # Fault reaction is never left by a controlword.
        if before is PowerState.FAULT_REACTION_ACTIVE:
            assert after is PowerState.FAULT_REACTION_ACTIVE
        # Operation is only enabled from the states CiA 402 allows.
        if after is PowerState.OPERATION_ENABLED and before is not after:
            assert before in (PowerState.READY_TO_SWITCH_ON, PowerState.SWITCHED_ON,
                              PowerState.QUICK_STOP_ACTIVE)


@settings(max_examples=300, deadline=None)
@given(events=EVENTS)
def test_master_enables_a_drive_from_any_reachable_state(events: list[int | str]) -> None:
    device = Cia402Device()
    device.initialise()
    for event in events:  # wander into some state first
        if event == "fault":
            device.fault()
        elif event == "done":
            device.reaction_complete()
        else:
            assert isinstance(event, int)
            device.apply_controlword(event)
    if device.state is PowerState.FAULT_REACTION_ACTIVE:
        device.reaction_complete()  # the drive finishes stopping on its own
    if device.state is PowerState.QUICK_STOP_ACTIVE:
        device.reaction_complete()
    for cycle in range(8):
        statusword = STATE_BITS[device.state] | 0x200
        device.apply_controlword(enable_command(state_from_statusword(statusword),
                                                cycle % 2 == 1))
        if device.state is PowerState.OPERATION_ENABLED:
            break
    assert device.state is PowerState.OPERATION_ENABLED


@settings(max_examples=25, deadline=None)
@given(
    stroke_m=st.floats(0.05, 1.235),
    cut_m_s=st.floats(0.02, 0.2),
    return_m_s=st.floats(0.05, 0.3),
    lift_m_s=st.floats(0.1, 0.8),
    pause_at=st.floats(0.0, 1.0),
)
def test_machine_cycle_references_respect_every_limit(
    stroke_m: float, cut_m_s: float, return_m_s: float, lift_m_s: float, pause_at: float
) -> None:
    """Sampled at 1 kHz, with a feed hold and resume somewhere in the cycle."""
    machine = variant(load_machine(), stroke_m=stroke_m, cut_speed_m_s=cut_m_s,
                      return_speed_m_s=return_m_s)
    profiles = tuple(replace(p, velocity_m_s=lift_m_s) if p.name == "lift" else p
                     for p in machine.cycle.profiles)
    machine = replace(machine, cycle=replace(machine.cycle, profiles=profiles))
    seq = Sequencer(machine, 1, 1e-3)
    seq.start_at({axis.name: axis.park_m for axis in machine.axes})
    dt = 1e-3
    pause_cycle = int(pause_at * seq.planned_cycle_s / dt)
    main, lift_ref = [], []
    for k in range(int(seq.planned_cycle_s / dt) + 3000):
        if k == pause_cycle:
            seq.pause()
        if k == pause_cycle + 500:
            seq.resume()
        seq.tick(None)
        main.append((seq.reference("main").position_m, seq.reference("main").velocity_m_s))
        lift_ref.append((seq.reference("lift").position_m, seq.reference("lift").velocity_m_s))
        if seq.finished:
            break
    assert seq.finished
    for samples, v_max, low, high in (
        (np.array(main), max(cut_m_s, return_m_s), 0.0, stroke_m),
        (np.array(lift_ref), lift_m_s, 0.0, 0.7),
    ):
        assert np.all(np.abs(samples[:, 1]) <= v_max * (1 + 1e-9))
        assert np.all(np.abs(np.diff(samples[:, 0])) <= v_max * dt * (1 + 1e-6) + 1e-12)
        assert samples[:, 0].min() >= low - 1e-9 and samples[:, 0].max() <= high + 1e-9
