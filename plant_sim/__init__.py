"""The plant simulator: the nonlinear driveline over a sequence of roads, acting as the
engine and brake/ESC modules.

    scenario.py   scenario files (TOML): initial speed, roads over time or distance, demand torque, noise
    plant.py      the nonlinear 3-DOF model integrated with fixed-step RK4
    sensors.py    engine and wheel-speed sensors with seeded noise
    reference.py  the rigid-driveline reference the results are measured against
"""
