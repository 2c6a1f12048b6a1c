"""The command line of real-time sessions: ``broach emulate`` and ``broach bench --realtime``.

- :mod:`tools.session.emulate_cmd`: ``broach emulate``, the machine's emulated drives as a
  process on a bus (the drives are ``drive_emulator``'s);
- :mod:`tools.session.realtime_cmd`: the ``--realtime`` options of ``broach bench`` and the
  session's table (the session itself is :mod:`rig.session`).

``broach control``, the firmware's process, is :mod:`tools.control_cmd`.
"""
