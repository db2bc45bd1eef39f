"""Benchmarks of the ECU step, the simulation and the bus (issue 7).

``antishuffle bench [--quick] [--json FILE]`` runs them all and prints every figure with the
machine it was measured on; each module also runs alone (``python -m antishuffle.apps.bench.control_step``,
``.sim_speed``, ``.bus_timing``; ``.soak`` and ``.gain_convergence`` run only alone).  Figures are medians and percentiles, every
comparison is a ratio measured in the same run, and nothing here asserts a time: on a
shared machine a timing is a measurement, not a pass/fail criterion.
"""
