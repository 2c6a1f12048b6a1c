"""Tuning and the controller study: parameter spaces, scenario sets, the objective,
engines (local processes, Dask), the checkpointed tuner, the study and the virtual-prototype
report."""
