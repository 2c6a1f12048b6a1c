"""The rig: a machine built from its description, in lockstep or as real-time processes.

It stands above the two sides of the bus (``drive_emulator``, ``controller_fw``) and what they
share (``dbc``, ``transports``, ``bus_observer``), and below the command line (``tools``), the
HIL suite (``hil_tests``) and the benchmarks, which all get their machine here; it imports
nothing from ``tools``.

- :mod:`rig.lockstep`: firmware, emulated drives and plants in one thread on a lockstep bus,
  driven by the firmware's cycle runner with the virtual wait policy (``broach bench``);
- :mod:`rig.session`: emulator and firmware as separate processes against the wall clock
  (``broach bench --realtime``), with :mod:`rig.realtime_log` (the recorder),
  :mod:`rig.realtime_summary` (the session's figures), :mod:`rig.procs` (the process group)
  and :mod:`rig.host_state` (what a session changes on the host, and its lock);
- what a run leaves: :mod:`rig.trace`, :mod:`rig.summary`, :mod:`rig.log_io`;
- :mod:`rig.cycle_ends`: stop requests taken at the end of a cycle; :mod:`rig.errors`: the tree.
"""
