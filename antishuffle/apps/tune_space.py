"""What ``antishuffle tune`` searches: the parameters, their ranges, and the ECU configuration
a point of the space stands for.

Per regime (weight set) of the base configuration: the diagonals of F and Q (eq. 6) and R,
on a log scale over eight and five decades; the road model the regime linearizes around
(any road of roads.toml); its threshold (Table I's min_slope).  For the whole ECU: the RLS
forgetting factor (eq. 18), the switch's hysteresis, dwell and secant-to-tangent model
(ecu/slope.py), the friction filter's time constant and the mass estimate's forgetting.  The mass estimate is
always on in a tuned set (without it, 70 kg off the model cost 0.1-0.35 m/s of speed tracking
on `paper`, and the suites draw the car's mass).

A threshold's range comes from the tyre curves, not from the base values: between the
regime above and the one below it lies the gap between the slopes their road models show
for mu <= 0.7 (wet asphalt reaches 17.0, dry asphalt starts at 25.9), widened by 10 % into
the band below and 30 % into the band above (road changes come at low torque, where each
road shows the top of its band: room there makes the switch faster, and a tuner may trade
a wrong set at the highest torques for it); the lowest threshold may go down to half the
lowest road's slope.  Where two road models' slopes overlap there
is no gap, and the range is the base threshold +- 25 %.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import tomli_w

from antishuffle.config.loader import ConfigError, read_toml
from antishuffle.config.physics import load_roads
from ecu.config import ecu_settings_from_data, load_ecu_settings

WEIGHT_RANGE = (1e-3, 1e5)
R_RANGE = (1e-5, 1.0)
MU_BAND_TOP = 0.7     # Table I's slope bands hold for mu up to this (plant-spec)
THRESHOLD_REACH = (0.9, 1.3)   # a threshold's range: the gap between two bands, widened by these


@dataclass(frozen=True)
class Param:
    name: str                       # the Optuna parameter name, e.g. "wet.Q1"
    kind: str                       # "log", "float", "choice"
    low: float = 0.0
    high: float = 0.0
    step: float | None = None
    choices: tuple[str, ...] = ()

    def suggest(self, trial):
        if self.kind == "choice":
            return trial.suggest_categorical(self.name, list(self.choices))
        if self.kind == "log":
            return trial.suggest_float(self.name, self.low, self.high, log=True)
        return trial.suggest_float(self.name, self.low, self.high, step=self.step)

    def contains(self, value) -> bool:
        if self.kind == "choice":
            return value in self.choices
        return self.low <= value <= self.high


def slope_band(tyre) -> tuple[float, float]:
    """(lowest, highest) tangent slope of a tyre curve for mu from 0 to ``MU_BAND_TOP`` (or 90 %
    of its peak, if lower)."""
    peak = tyre.friction(tyre.peak_slip())
    top = tyre.slip_at_friction(min(MU_BAND_TOP, 0.9 * peak))
    samples = [tyre.slope(top * k / 50.0) for k in range(51)]
    return min(samples), max(samples)


class SearchSpace:
    """The parameters for the base configuration ``base_path`` (its regimes and roads)."""

    def __init__(self, base_path: Path | str) -> None:
        self.base_path = Path(base_path)
        self.base_data = read_toml(self.base_path)
        self.base = ecu_settings_from_data(self.base_data, self.base_path)
        entries = self.base_data["regimes"]
        for index, entry in enumerate(entries):
            for key in ("F", "Q"):
                if len(entry[key]) != 3 or any(isinstance(v, list) for v in entry[key]):
                    raise ConfigError(self.base_path, f"regimes[{index}].{key}",
                                      "the tuner searches diagonal weights: give F and Q as [a, b, c]")
        roads = load_roads(self.base_path.parent / self.base_data["controller"].get("roads_file", "roads.toml"))
        self.road_ids = tuple(sorted(roads))
        params: list[Param] = []
        regimes = self.base.regimes          # sorted by falling min_slope
        bands = [slope_band(roads[r.road_model].tyre) for r in regimes]
        for k, regime in enumerate(regimes):
            n = regime.name
            for i in range(3):
                params.append(Param(f"{n}.F{i}", "log", *WEIGHT_RANGE))
                params.append(Param(f"{n}.Q{i}", "log", *WEIGHT_RANGE))
            params.append(Param(f"{n}.R", "log", *R_RANGE))
            params.append(Param(f"{n}.road_model", "choice", choices=self.road_ids))
            low_own = bands[k][0]
            high_below = bands[k + 1][1] if k + 1 < len(regimes) else 0.5 * low_own
            if high_below < low_own:
                # the gap, widened into both bands: road changes come at low torque, where each
                # road sits at the top of its band, so a threshold may leave room there
                lo, hi = THRESHOLD_REACH[0] * high_below, THRESHOLD_REACH[1] * low_own
            else:
                lo, hi = 0.75 * regime.min_slope, 1.25 * regime.min_slope
            lo, hi = min(lo, regime.min_slope), max(hi, regime.min_slope)
            params.append(Param(f"{n}.min_slope", "float", round(lo, 2), round(hi, 2)))
        params += [Param("rls.forgetting", "float", 0.5, 0.95),
                   Param("switch.hysteresis", "float", 0.0, 0.2),
                   Param("switch.dwell_s", "float", 0.0, 0.1, step=0.02),
                   Param("switch.tangent_model", "choice", choices=("active", "all_roads")),
                   Param("friction.filter_time_constant_s", "log", 0.01, 0.1),
                   Param("mass.forgetting", "float", 0.95, 0.998)]
        self.params = tuple(params)

    def suggest(self, trial) -> dict:
        return {p.name: p.suggest(trial) for p in self.params}

    def base_point(self) -> dict:
        """The base configuration as a point of the space (the Table I set for config/ecu.toml)."""
        point = {}
        for regime, entry in zip(self.base.regimes, sorted(self.base_data["regimes"], key=lambda e: -e["min_slope"])):
            n = regime.name
            for i in range(3):
                point[f"{n}.F{i}"] = float(entry["F"][i])
                point[f"{n}.Q{i}"] = float(entry["Q"][i])
            point[f"{n}.R"] = float(entry["R"])
            point[f"{n}.road_model"] = entry["road_model"]
            point[f"{n}.min_slope"] = float(entry["min_slope"])
        d = self.base_data
        point["rls.forgetting"] = float(d["rls"]["forgetting"])
        point["switch.hysteresis"] = float(d["switch"]["hysteresis"])
        point["switch.dwell_s"] = float(d["switch"]["dwell_s"])
        point["switch.tangent_model"] = d["switch"].get("tangent_model", "active")
        point["friction.filter_time_constant_s"] = float(d["friction_estimator"]["filter_time_constant_s"])
        point["mass.forgetting"] = float(d.get("mass_estimator", {}).get("forgetting", 0.99))
        return {name: value for name, value in point.items() if self.param(name).contains(value)}

    def param(self, name: str) -> Param:
        return next(p for p in self.params if p.name == name)

    def config_data(self, point: dict, out_dir: Path | None = None) -> dict:
        """The complete ECU configuration of ``point``: the base file with the point's values;
        its vehicle and roads files relative to ``out_dir`` (default: where the base lives)."""
        data = {section: (dict(value) if isinstance(value, dict) else value) for section, value in self.base_data.items()}
        regimes = []
        for entry in self.base_data["regimes"]:
            entry = dict(entry)
            n = entry["name"]
            entry["F"] = [float(point[f"{n}.F{i}"]) for i in range(3)]
            entry["Q"] = [float(point[f"{n}.Q{i}"]) for i in range(3)]
            entry["R"] = float(point[f"{n}.R"])
            entry["road_model"] = point[f"{n}.road_model"]
            entry["min_slope"] = float(point[f"{n}.min_slope"])
            regimes.append(entry)
        data["regimes"] = sorted(regimes, key=lambda e: -e["min_slope"])
        data["rls"] = {**data["rls"], "forgetting": float(point["rls.forgetting"])}
        data["switch"] = {**data["switch"], "hysteresis": float(point["switch.hysteresis"]),
                          "dwell_s": float(point["switch.dwell_s"]),
                          "tangent_model": point.get("switch.tangent_model", "active")}
        data["friction_estimator"] = {**data["friction_estimator"],
                                      "filter_time_constant_s": float(point["friction.filter_time_constant_s"])}
        data["mass_estimator"] = {**data.get("mass_estimator", {}), "enabled": True,
                                  "forgetting": float(point["mass.forgetting"])}
        if out_dir is not None:
            controller = dict(data["controller"])
            for key, default in (("vehicle_file", "vehicle.toml"), ("roads_file", "roads.toml")):
                target = (self.base_path.parent / controller.get(key, default)).resolve()
                relative = os.path.relpath(target, Path(out_dir).resolve())
                # relative where the two sit close together (config/tuned/ -> ../vehicle.toml)
                controller[key] = relative if relative.count("..") <= 2 else str(target)
            data["controller"] = controller
        return data

    def settings(self, point: dict):
        """The runtime settings of ``point`` (validated like any ecu.toml)."""
        return ecu_settings_from_data(self.config_data(point), self.base_path)

    def write(self, point: dict, path: Path, header: str) -> Path:
        """Write ``point`` as a complete ECU configuration file (validated after writing)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        text = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
        path.write_text(text + "\n" + tomli_w.dumps(self.config_data(point, path.parent)))
        load_ecu_settings(path)
        return path
