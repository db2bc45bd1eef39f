"""Configuration files: TOML data validated at load, with errors that name file and key.

    schema.py       ``StrictModel``: the one base of every schema (closed, strict, frozen)
    loader.py       read a TOML file and validate it; ``ConfigError`` names file, key, reason
    physics.py      the schemas of config/vehicle.toml and config/roads.toml
    services.py     the sections both services' configs share: the bus, the telemetry
    toml_writer.py  write a configuration document back as TOML

The ECU's and the plant's own schemas live with them (ecu/config.py, ecu/service_config.py,
plant_sim/scenario.py, plant_sim/service_config.py).
"""

from antishuffle.config.loader import ConfigError, load_model, read_toml

__all__ = ["ConfigError", "load_model", "read_toml"]
