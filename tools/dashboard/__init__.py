"""``broach dashboard``: the terminal view of a live bus or a log.

- :mod:`tools.dashboard.command`: the command, its listener and log feeder, the screen loop;
- :mod:`tools.dashboard.view`: the drawing of a :class:`bus_observer.views.Snapshot` with rich.

What it draws (states, rates, missing and late frames) is decoded by :mod:`bus_observer`,
on which the HIL rig stands too.
"""
