"""Pure algorithms on numpy arrays: no I/O, no clocks, no threads."""
