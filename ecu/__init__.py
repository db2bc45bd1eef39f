"""The anti-shuffle ECU.

Pure numerics (no I/O, no globals), one job per module:
    linearize.py        Jacobian of eq. 1 (eq. 3) and zero-order-hold discretization (eq. 5)
    rhlqt.py            receding-horizon LQ tracking gains (eq. 9-11)
    kalman.py           state estimator (eq. 12-15)
    friction.py         tyre-force / friction estimate from bus signals (feeds the RLS)
    rls.py              recursive least squares of the road slope (eq. 17-19)
    regimes.py          Table I weight sets and the adaptive switch with hysteresis and dwell
    operating_point.py  rigid-driveline reference: the moving operating point (x0, u0)
    envelope.py         absolute and rate limits on the compensation torque
    controller.py       one 20 ms control step composed of the above
    config.py           schema of config/ecu.toml
"""

DT_ECU_S = 0.02  # the ECU's task period (50 Hz), paper Ts
