"""The ``broach`` command line, grouped by what each part serves.

- :mod:`tools.cli`, :mod:`tools.args`, :mod:`tools.errors`: the command, its shared option
  types and exit codes, its error root;
- :mod:`tools.bench_cmd` and :mod:`tools.progress`: ``broach bench`` (the machine itself is
  :mod:`rig`'s), :mod:`tools.compare_cmd`, :mod:`tools.control_cmd` (``broach control``: the
  firmware as a real-time process), :mod:`tools.plot`, :mod:`tools.report_cmd` and
  :mod:`tools.ram_stress`, :mod:`tools.loop_analysis`;
- :mod:`tools.session`: the command line of real-time sessions (``broach emulate``,
  ``broach bench --realtime``);
- :mod:`tools.dashboard`: ``broach dashboard``, the terminal view of the bus model;
- :mod:`tools.bus`: the bus and its logs from the command line (bus options, ``broach
  decode``, ``broach replay``, ``broach busload``);
- :mod:`tools.tuning`: ``broach tune`` and ``broach study`` (with :mod:`tools.tune_cmd`,
  :mod:`tools.study_cmd`).

What a command runs (a lockstep bench, a real-time session, their logs, trace and summary)
is in :mod:`rig`; the tools only wire it to options and print it.
"""
