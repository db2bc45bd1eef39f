"""The benchmarks and studies: the ECU step, the simulation, the bus, the command line's
start-up, the horizon and the output envelope.

    suite.py             ``antishuffle bench [--quick] [--json FILE]``: all of the below but
                         the horizon and envelope studies, each figure next to its target
    control_step.py      the 20 ms control step at N = 10 ... 100, against DARE and dlqr
    sim_speed.py         plant, closed loop and batch speed; peak memory of the batch
    bus_timing.py        RX->TX latency and period jitter cross-process, loaded or not
    cli_start.py         ``antishuffle --help`` and ``simulate --help`` against ``python -c pass``
    startup.py           the ECU's start to "ready" after the install-time warm-up, and without it
    floor.py             the machine's floor: wake-up latency, polling, a step with cold caches
    soak.py              ECU and plant for a long time: memory growth, losses, deadlines
    soak_outliers.py     the bench's soak section: 10 minutes, cycles and steps beyond 2 ms
    stall_probe.py       the soak's per-CPU probe: the machine's stalls, told from the services' work
    gain_convergence.py  the horizon study behind ``horizon_steps``
    command_envelope.py  the envelope study behind ``[envelope]``: the commands of a healthy
                         ALQT with the envelope lifted, the limits against them (``--check``)
    common.py            the machine, percentiles, the command line of one benchmark

Each runs alone too: ``python -m antishuffle.apps.bench.<name> [--quick] [--json FILE]``.
Figures are medians and percentiles, every comparison is a ratio measured in the same run,
and nothing here asserts a time (``command_envelope --check`` checks torques of
deterministic runs): on a shared machine a timing is a measurement, not a
pass/fail criterion.
"""
