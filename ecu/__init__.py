"""The anti-shuffle ECU.

Pure numerics (no I/O, no globals), one job per module:
    linearize.py        Jacobian of eq. 1 (eq. 3) and zero-order-hold discretization (eq. 5)
    rhlqt.py            receding-horizon LQ tracking gains (eq. 9-11)
    kalman.py           state estimator (eq. 12-15)
    friction.py         tyre-force / friction estimate from bus signals (feeds the RLS)
    rls.py              recursive least squares of the road slope (eq. 17-19)
    slope.py            the RLS secant turned into the tangent slope (active road model or all roads)
    mass.py             online estimate of the vehicle mass (eq. 1's vehicle row; not in the paper)
    regimes.py          Table I weight sets and the adaptive switch with hysteresis and dwell
    weights.py          the LQ weights as matrices and their one check
    operating_point.py  rigid-driveline reference: the moving operating point (x0, u0)
    envelope.py         absolute and rate limits on the compensation torque
    controller.py       one 20 ms control step composed of the above; its state, carried
                        across a recalibration
    _kernels.py         the same numerics compiled with numba
    config.py           schema of config/ecu.toml and the settings built from it
    plausibility.py     plausibility checks of the input signals (what E2E cannot catch)

The service around them, thin I/O:
    bus_io.py           input frames -> inputs, outputs -> frames (through antishuffle.bus)
    service.py          the 50 Hz task over the bus
    service_config.py   schema of the service config (config/services/ecu-*.toml)
    realtime.py         optional SCHED_FIFO scheduling
    calibration/        online calibration: parameter table, checks, hand-over, Zenoh side
    xcp_layout.py       where the parameters and signals sit in XCP memory, as bytes
    xcp_binding.py      the XCP slave's memory over the calibration exchange; DAQ each cycle
    xcp_a2l.py          the A2L description of the ECU for calibration tools
    main.py             ``antishuffle ecu``: the process; ``__main__.py``: ``python -m ecu``
"""

DT_ECU_S = 0.02  # the ECU's task period (50 Hz), paper Ts
