"""The applications: the commands and tools on top of both services (``ecu/``, ``plant_sim/``).

    cli.py           ``antishuffle``: the table of subcommands, each loaded only when chosen
    simulate.py      ``antishuffle simulate``: the paper's experiment offline
    demo.py          ``antishuffle demo``: both services over a CAN bus, every controller
    plant.py         ``antishuffle plant``: the plant process plus the metrics of its run
    telemetry.py     ``antishuffle telemetry``: print or record the Zenoh telemetry
    record.py        ``antishuffle record``: a stand-alone logger for a live bus
    replay.py        ``antishuffle replay``: a log into the ECU, process-replay regression
    timing.py        ``antishuffle timing``: frame timing of a log or a live bus
    calib.py         ``antishuffle calib``: a running ECU's calibration; calibration files
    a2l.py           ``antishuffle a2l``: the ECU's A2L file for XCP calibration tools
    convert.py       ``antishuffle convert``: bus logs between BLF, ASC, candump, TRC, CSV, MF4
    view.py          ``antishuffle view``: the telemetry live in a browser (rerun's web viewer)
    bench/           ``antishuffle bench`` and the benchmarks, each also runnable alone
    warmup.py        ``antishuffle warmup``: the kernels into numba's cache, at install time
    closed_loop.py   the offline loop: plant and ECU core in one process, no bus
    closed_loop_kernel.py  the same loop in compiled calls (no Python per period)
    bus_loop.py      the bus loop: both services in one process over a python-can bus
    crossprocess.py  ECU and plant as two OS processes on udp_multicast
    batch.py         ``antishuffle batch``: configurations x controllers x scenarios x seeds, compared
    tune.py          ``antishuffle tune``: the ECU's tuning searched on a suite (Optuna)
    tune_space.py    what the tuner searches: parameters, ranges, the configuration of a point
    tune_report.py   the tune's report and figures
    suites.py        ``antishuffle suite``: scenario suites drawn from stated distributions
    engine.py        closed-loop jobs on Dask distributed (local cluster or a scheduler)
    scoring.py       runs -> figures per road class, ratios, objectives, constraints, targets
    comparison.py    configurations compared on suites (batch, the tune report, the README)
    readme_tuning.py the README's tuning tables (generated blocks of readme_figures)
    metrics.py       the metrics of docs/metrics.md from a trace
    report.py        metrics as a table and as JSON
    plots.py         the figures of the paper (Figs. 3, 6, 7, 8)
    readme_figures.py  every README number from its source: render, check, compare re-runs
    readme_layout.py   the README's code-layout table from the tree's docstrings
    mutation_score.py  mutmut over the safety modules: the score per module (scripts/mutation-score)

``antishuffle ecu`` runs ``ecu/main.py`` directly.
"""
