"""Every configuration file shipped in config/ is validated at load, and a broken one
(syntax, type, unknown key, impossible value) fails with an error naming file, key and reason."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from antishuffle.apps.suites import load_suite
from antishuffle.config.loader import ConfigError
from antishuffle.config.physics import load_roads, load_vehicle
from antishuffle.resources import data_dir
from ecu.config import load_ecu_settings
from ecu.service_config import load_ecu_service_config
from plant_sim.scenario import load_scenario
from plant_sim.service_config import load_plant_service_config

CONFIG = data_dir("config")


def _loader(path: Path):
    rel = path.relative_to(CONFIG).as_posix()
    if rel == "vehicle.toml":
        return load_vehicle
    if rel == "roads.toml":
        return load_roads
    if rel in ("ecu.toml", "tuned/ecu.toml"):
        return load_ecu_settings
    if rel.startswith("suites/") and rel.count("/") == 1:
        return load_suite                      # a suite's description
    if rel.startswith("suites/"):
        return load_scenario                   # a generated scenario of a suite
    if rel.startswith("scenarios/"):
        return load_scenario
    if rel.startswith(("services/ecu-", "xcp/ecu-")):
        return load_ecu_service_config
    if rel.startswith("services/plant-"):
        return load_plant_service_config
    return None


SHIPPED_TOML = sorted(p for p in CONFIG.rglob("*.toml") if _loader(p) is not None)


def test_every_shipped_toml_has_a_schema():
    unknown = [p.relative_to(CONFIG).as_posix() for p in CONFIG.rglob("*.toml")
               if _loader(p) is None and "calibration" not in p.parts]
    assert not unknown, f"config files no loader validates: {unknown}"


@pytest.mark.parametrize("path", SHIPPED_TOML, ids=lambda p: p.relative_to(CONFIG).as_posix())
def test_shipped_toml_loads(path):
    _loader(path)(path)


@pytest.mark.parametrize("path", sorted(CONFIG.glob("zenoh/*.json5")), ids=lambda p: p.name)
def test_shipped_zenoh_config_loads(path):
    from antishuffle.telemetry.session import load_config
    load_config(path)


def _broken_copy(tmp_path: Path, rel: str, edit) -> Path:
    """Copy the whole config tree (files refer to each other) and break one file."""
    tree = tmp_path / "config"
    shutil.copytree(CONFIG, tree)
    target = tree / rel
    target.write_text(edit(target.read_text()))
    return target


BROKEN = [
    # (file, edit, expected key in the message, expected words of the reason)
    ("ecu.toml", lambda t: t.replace("horizon_steps = 25", "horizon_steps = [25"), "", "TOML syntax error"),
    ("ecu.toml", lambda t: t.replace("horizon_steps = 25", 'horizon_steps = "25"'), "controller.horizon_steps", "integer"),
    ("ecu.toml", lambda t: t.replace("[controller]", "[controller]\nhorizn_steps = 3"), "controller.horizn_steps", "unknown key"),
    ("ecu.toml", lambda t: t.replace("R = 0.04", "R = -0.04"), "regimes[1].R", "positive definite"),
    ("vehicle.toml", lambda t: t.replace("mass_kg = 1420.0", "mass_kg = -1420.0"), "mass_kg", "greater than 0"),
    ("roads.toml", lambda t: t.replace("d = 0.85", 'd = "wet"'), "roads.wet.d", "number"),
    ("scenarios/paper.toml", lambda t: t.replace("duration_s = 10.0", "duration_s = 0.0"), "duration_s", "greater than 0"),
    ("scenarios/paper.toml", lambda t: t.replace('road = "wet"', 'road = "snow"'), "road_sequence[1].road", "unknown road"),
    ("services/ecu-virtual.toml", lambda t: t.replace('trigger = "frame"', 'trigger = "sometimes"'), "task.trigger", "frame"),
    ("services/plant-virtual.toml", lambda t: t.replace('mode = "lockstep"', "mode = 3"), "pacing.mode", "realtime"),
    # strict like every schema (one StrictModel): a quoted number or a true is no number
    ("services/ecu-virtual.toml", lambda t: t.replace("input_timeout_cycles = 3", 'input_timeout_cycles = "3"'),
     "task.input_timeout_cycles", "number"),
    ("services/plant-virtual.toml", lambda t: t.replace("answer_timeout_s = 1.0", "answer_timeout_s = true"),
     "pacing.answer_timeout_s", "number"),
    ("services/ecu-virtual.toml", lambda t: t.replace("enabled = false", 'enabled = "no"'), "telemetry.enabled",
     "boolean"),
    # a file named by another: resolved against the naming file, a missing one reported at its key
    ("services/ecu-virtual.toml", lambda t: t.replace('ecu_config = "../ecu.toml"', 'ecu_config = "ecu.toml"'),
     "ecu_config", "config/services/ecu.toml, which does not exist"),
    ("services/ecu-virtual.toml", lambda t: t.replace("enabled = false\nzenoh_config = \"../zenoh/peer-listen.json5\"",
                                                      "enabled = true\nzenoh_config = \"peer-listen.json5\""),
     "telemetry.zenoh_config", "config/services/peer-listen.json5, which does not exist"),
    ("services/plant-virtual.toml", lambda t: t.replace('scenario = "paper"', 'scenario = "paper.toml"'),
     "scenario", "config/services/paper.toml, which does not exist"),
    # a udp_multicast channel that is no IPv4 group: at load, not as python-can's traceback at open
    ("services/ecu-udp.toml", lambda t: t.replace('channel = "239.74.163.2"', 'channel = "10.0.0.1"'),
     "bus.channel", "'10.0.0.1' is a unicast address, not a multicast group: use an IPv4 multicast group"),
    ("services/plant-udp.toml", lambda t: t.replace('channel = "239.74.163.2"', 'channel = "notanip"'),
     "bus.channel", "'notanip' is not an IP address"),
]


@pytest.mark.parametrize("rel, edit, key, reason", BROKEN, ids=[f"{b[0]}:{b[2] or 'syntax'}" for b in BROKEN])
def test_broken_config_names_file_key_and_reason(tmp_path, rel, edit, key, reason):
    target = _broken_copy(tmp_path, rel, edit)
    with pytest.raises(ConfigError) as info:
        _loader(CONFIG / rel)(target)
    message = str(info.value)
    assert str(target) in message
    assert (f"key '{key}'" in message) if key else ("key" not in message.split(":")[1])
    assert reason in message, message


def test_every_schema_is_a_strict_model():
    """One base for every configuration schema: closed, strict, frozen, every number finite."""
    import inspect

    from pydantic import BaseModel

    import antishuffle.config.physics
    import antishuffle.config.services
    import ecu.config
    import ecu.service_config
    import plant_sim.scenario
    import plant_sim.service_config
    from antishuffle.config.schema import StrictModel

    modules = (antishuffle.config.physics, antishuffle.config.services, ecu.config, ecu.service_config,
               plant_sim.scenario, plant_sim.service_config)
    schemas = {cls for module in modules for _, cls in inspect.getmembers(module, inspect.isclass)
               if issubclass(cls, BaseModel) and cls is not StrictModel}
    assert len(schemas) >= 20
    assert all(issubclass(cls, StrictModel) for cls in schemas), sorted(c.__name__ for c in schemas)
    assert StrictModel.model_config == {"extra": "forbid", "frozen": True, "strict": True, "allow_inf_nan": False}


def test_a_plant_config_names_its_scenario_relative_to_itself(tmp_path):
    from plant_sim.service_config import scenario_source

    service = _broken_copy(tmp_path, "services/plant-virtual.toml",
                           lambda t: t.replace('scenario = "paper"', 'scenario = "../scenarios/soak.toml"'))
    source = scenario_source(service, load_plant_service_config(service))
    assert source == (tmp_path / "config" / "scenarios" / "soak.toml").resolve()
    assert load_scenario(source).name == "soak"
