"""The applications: commands and tools on top of both services (``ecu/``, ``plant_sim/``)."""
