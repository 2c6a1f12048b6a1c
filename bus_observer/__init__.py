"""The bus observer: a CAN bus read against the contract's schedule, from the bus alone.

:class:`~bus_observer.model.BusModel` takes every frame (a python-can listener) and keeps what
the bus says of the machine: each drive's NMT and CiA 402 state, mode, positions, EMCYs; the
SYNC period and its jitter; frame counts and rates against the DBC schedule, with missing,
late, duplicate and malformed frames (:mod:`bus_observer.schedule`). Snapshots of it
(:mod:`bus_observer.views`) are plain values. The dashboard draws them; the HIL rig judges
the machine by them, on any rig, real drives included.
"""
