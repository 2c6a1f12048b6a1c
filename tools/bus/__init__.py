"""The bus and its logs from the command line.

- :mod:`tools.bus.options`: opening a bus from python-can's own options, ``--start-time``,
  ``--out`` (reading and writing logs and run folders is :mod:`rig.log_io`'s);
- :mod:`tools.bus.decode`: ``broach decode``, a CAN log as the contract's signals;
- :mod:`tools.bus.replay`: ``broach replay``, a log onto a bus at its pace;
- :mod:`tools.bus.busload_cmd`: ``broach busload``, what a schedule costs of the bus.
"""
