"""The plant simulator: the nonlinear driveline over a sequence of roads, acting as the
engine and brake/ESC modules.  It knows the bus contract only (antishuffle.bus), never the ECU.

    scenario.py        scenario files (TOML): initial speed, roads over time or distance, demand torque, noise
    plant.py           the nonlinear 3-DOF model and its rigid twin, integrated with fixed-step RK4
    sensors.py         engine and wheel-speed sensors with seeded noise
    trace.py           a closed-loop run as arrays (the offline loop and the plant service fill it)
    bus_io.py          the plant's side of the bus contract: sensor frames out, the ECU's frames in
    service.py         the plant process's loop on the bus: lockstep or realtime
    service_config.py  schema of the service config (config/services/plant-*.toml)
    main.py            ``python -m plant_sim`` (``__main__.py``): the process
"""
