"""Hardware-in-the-loop suite: talks only CAN, runs against emulated or real drives."""
