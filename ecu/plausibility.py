"""Plausibility of the input signals: what E2E cannot catch.

A frame with a valid CRC and counter can still carry a wrong value (a faulty sensor, a
corrupting gateway).  Two kinds of checks, pure functions of the values and their times:

* per frame: a signal may not change faster than physics allows (engine and wheel
  accelerations), and a noisy sensor never repeats exactly the same value for long
  (stuck detection; ``stuck_frames`` = 0 disables it, e.g. for noise-free simulation);
* per cycle, across messages: engine speed / i and the driven-wheel speed differ only by
  the twist rate of the shaft; the two driven wheels agree; the slip between driven and
  non-driven wheels stays within what a tyre can do.

Limits come from config (``[plausibility]`` of the ECU service); the defaults are about
four times what the paper scenario produces (twist rate 1.4 rad/s, engine 400 rad/s^2,
wheel 33 rad/s^2, slip 0.08).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from antishuffle.bus import FaultFlag
from antishuffle.bus.contract import ENGINE_MESSAGE, FRONT_WHEELS_MESSAGE, RAD_S_PER_RPM, REAR_WHEELS_MESSAGE

# Signals with physical dynamics, and their unit conversion to rad/s.
_RATE_SIGNALS = {ENGINE_MESSAGE: {"EngineSpeed": RAD_S_PER_RPM},
                 FRONT_WHEELS_MESSAGE: {"WheelSpeedFL": 1.0, "WheelSpeedFR": 1.0},
                 REAR_WHEELS_MESSAGE: {"WheelSpeedRL": 1.0, "WheelSpeedRR": 1.0}}


@dataclass(frozen=True, slots=True)
class PlausibilityLimits:
    max_twist_rate_rad_s: float = 5.0        # |engine speed / i - driven-wheel speed|
    max_wheel_spread_rad_s: float = 1.0      # |FL - FR| (plus the relative part below)
    max_wheel_spread_fraction: float = 0.1
    max_slip: float = 0.5                    # |driven - non-driven| / driven, above 1 m/s
    max_engine_accel_rad_s2: float = 3000.0
    max_wheel_accel_rad_s2: float = 300.0
    stuck_frames: int = 10                   # 0: no stuck detection


@dataclass
class _SignalHistory:
    value: float
    repeats: int = 0


@dataclass
class PlausibilityMonitor:
    limits: PlausibilityLimits
    gear_ratio: float
    wheel_radius_m: float
    _history: dict[str, _SignalHistory] = field(default_factory=dict)

    def on_frame(self, message_name: str, values: dict, elapsed_s: float | None) -> FaultFlag:
        """An accepted frame: rate-of-change and stuck checks against the previous one.
        ``elapsed_s`` is the sender's time since that frame (None: no previous frame)."""
        faults = FaultFlag(0)
        limits = self.limits
        for signal, to_rad_s in _RATE_SIGNALS.get(message_name, {}).items():
            value = values[signal] * to_rad_s
            previous = self._history.get(signal)
            if previous is None or elapsed_s is None:
                self._history[signal] = _SignalHistory(value)
                continue
            dt_s = elapsed_s
            max_accel = (limits.max_engine_accel_rad_s2 if signal == "EngineSpeed"
                         else limits.max_wheel_accel_rad_s2)
            if dt_s > 0.0 and abs(value - previous.value) > max_accel * dt_s:
                faults |= FaultFlag.IMPLAUSIBLE_INPUT
            repeats = previous.repeats + 1 if value == previous.value else 0
            if limits.stuck_frames and repeats >= limits.stuck_frames:
                faults |= FaultFlag.STUCK_INPUT
            self._history[signal] = _SignalHistory(value, repeats)
        return faults

    def check_cycle(self, engine_speed_rad_s: float, fl: float, fr: float, rl: float, rr: float) -> FaultFlag:
        """Cross-message consistency of one cycle's inputs (rad/s)."""
        limits = self.limits
        driven = 0.5 * (fl + fr)
        spread = limits.max_wheel_spread_rad_s + limits.max_wheel_spread_fraction * driven
        rolling = max(driven, 0.5 * (rl + rr))
        implausible = (
            abs(engine_speed_rad_s / self.gear_ratio - driven) > limits.max_twist_rate_rad_s
            or abs(fl - fr) > spread
            or abs(rl - rr) > spread
            or (rolling * self.wheel_radius_m > 1.0
                and abs(driven - 0.5 * (rl + rr)) > limits.max_slip * rolling)
        )
        return FaultFlag.IMPLAUSIBLE_INPUT if implausible else FaultFlag(0)

    def forget(self) -> None:
        """After a timeout the history is stale: the next frame starts it anew."""
        self._history.clear()
