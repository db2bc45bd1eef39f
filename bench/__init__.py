"""Benchmarks of the ECU step, the simulation and the bus (issue 7).

``antishuffle bench [--quick] [--json FILE]`` runs them all and prints every figure with the
machine it was measured on; each module also runs alone (``python -m bench.control_step``,
``bench.sim_speed``, ``bench.bus_timing``).  Figures are medians and percentiles, every
comparison is a ratio measured in the same run, and nothing here asserts a time: on a
shared machine a timing is a measurement, not a pass/fail criterion.
"""
