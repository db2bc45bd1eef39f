"""``CalibrationSet``: a configuration document, the settings built from it, a validated change.

``CalibrationSet.with_changes`` runs steps 1-4 of ecu/calibration/checks.py.  A set is never
mutated: a change makes a new one.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from antishuffle.config.loader import ConfigError, read_toml, validate_model
from ecu.calibration.checks import CalibrationError, check_value
from ecu.calibration.table import Change, Parameter, parameter_table, same_value, set_value_at, value_at
from ecu.config import EcuConfig, EcuSettings, settings_from_config


@dataclass(frozen=True)
class CalibrationSet:
    """A configuration document and the settings built from it; never mutated."""

    document: Mapping[str, Any]
    settings: EcuSettings
    parameters: Mapping[str, Parameter]

    @classmethod
    def from_settings(cls, settings: EcuSettings) -> CalibrationSet:
        """The set the ECU started with: ``settings`` and the file it was loaded from."""
        document = read_toml(settings.source)
        validate_model(EcuConfig, document, settings.source)
        return cls(document=document, settings=settings, parameters=parameter_table(document))

    def value(self, key: str) -> Any:
        return value_at(self.document, self.parameters[key].path)

    def values(self) -> dict[str, Any]:
        return {key: value_at(self.document, p.path) for key, p in self.parameters.items()}

    def with_changes(self, changes: Mapping[str, Any]) -> tuple[CalibrationSet, tuple[Change, ...]]:
        """A new set with ``changes`` (key -> JSON value) applied, and the changes that differ
        from this set's values; raises ``CalibrationError`` and leaves this set as it is when
        any of them is invalid."""
        if not isinstance(changes, Mapping) or not changes:
            raise CalibrationError("", "a write needs at least one parameter")
        document = copy.deepcopy(dict(self.document))
        applied: list[Change] = []
        for key, value in changes.items():
            param = self.parameters.get(key)
            if param is None:
                raise CalibrationError(key, "not a calibratable parameter (antishuffle calib get lists them)")
            new = check_value(param, value)
            old = value_at(document, param.path)
            set_value_at(document, param.path, new)
            if not same_value(old, new):
                applied.append(Change(key, old, new, param.unit))
        if not applied:
            return self, ()
        try:
            cfg = validate_model(EcuConfig, document, self.settings.source)
            settings = settings_from_config(cfg, self.settings)   # also checks the threshold order
        except ConfigError as exc:
            keys = ", ".join(c.key for c in applied)
            reasons = "; ".join(f"{p.key}: {p.reason}" if p.key else p.reason for p in exc.problems)
            raise CalibrationError(keys if len(applied) == 1 else "",
                                   f"the configuration would be invalid: {reasons}") from None
        return CalibrationSet(document=document, settings=settings, parameters=self.parameters), tuple(applied)
