"""The estimator works from the torque the engine reports it applied (EMS_EngineData:
ActualTorque - DriverDemandTorque), not from the ECU's own command: a shadow ECU beside a live
one, and a replay of the live one's log, estimate what the live one does; the estimates stay
right while the plant is on its demand-only fallback (issue 12: all three fed the estimator a
torque that was never applied)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antishuffle.apps.bus_loop import run_over_bus
from antishuffle.apps.replay import replay
from antishuffle.faults import parse_fault
from antishuffle.telemetry.sink import RecordingSink
from antishuffle.timing import load_log

ESTIMATES = ("est_engine_speed_rad_s", "est_wheel_speed_rad_s", "est_shaft_twist_rad", "est_vehicle_speed_m_s",
             "slope_estimate")
# The same inputs give the same estimates whatever the controller commands: only the order of
# the floating-point operations differs (the prior is predicted with the own command and then
# corrected to the applied one).
SAME_ESTIMATE_REL = 1e-9


def _max_relative_difference(a: list[dict], b: list[dict]) -> dict[str, float]:
    assert len(a) == len(b) and len(a) > 100
    out = {}
    for key in ESTIMATES:
        pairs = [(x[key], y[key]) for x, y in zip(a, b) if math.isfinite(x[key]) or math.isfinite(y[key])]
        assert pairs and all(math.isfinite(x) and math.isfinite(y) for x, y in pairs), key   # both or neither
        out[key] = max(abs(x - y) / max(1.0, abs(x)) for x, y in pairs)
    return out


@pytest.mark.parametrize("live", ["none"])
def test_a_shadow_ecu_beside_a_live_one_estimates_what_the_live_one_does(settings, paper, live):
    """Shadow ALQT (listen-only) beside a live ECU that commands nothing (its estimator and
    switch run all the same): the same estimates, cycle by cycle.  Before: every shadow cycle was
    rejected (the live ECU's frames counted as a foreign sender), and with that check off its
    slope estimate strayed by up to 17 and its shaft twist by 0.05 rad."""
    live_sink, shadow_sink = RecordingSink(), RecordingSink()
    run = run_over_bus(paper, settings, live, {"interface": "virtual", "channel": f"shadow-{live}"},
                       ecu_telemetry=live_sink, shadow="alqt", shadow_telemetry=shadow_sink)
    assert run.plant.unanswered == 0 and run.shadow.cycles == run.ecu.cycles == 500
    shadow = shadow_sink.telemetry
    # no input rejected (an OVERRUN is the timing flag of a thread starved by the host's load)
    unexpected = {(s["t_s"], f) for s in shadow for f in s["faults"] if f != "OVERRUN"}
    assert all(s["mode"] == "PASSIVE" for s in shadow) and not unexpected, sorted(unexpected)[:5]
    assert sum(s["torque_measured"] for s in shadow) >= 499        # every cycle but the first
    assert max(abs(s["compensation_nm"]) for s in shadow) > 10.0   # it does command something else
    assert max(_max_relative_difference(live_sink.telemetry, shadow).values()) <= SAME_ESTIMATE_REL


def test_a_replay_of_a_live_log_estimates_what_the_live_ecu_did(settings, paper, tmp_path):
    """A log of a live ECU without compensation replayed into ALQT: ALQT's own commands go
    nowhere, its estimates are the live ECU's."""
    live = RecordingSink()
    log = tmp_path / "none.blf"
    run_over_bus(paper, settings, "none", {"interface": "virtual", "channel": "replay-live"}, log_path=log,
                 ecu_telemetry=live)
    result = replay(load_log(log), controller="alqt")
    assert result.cycles == 500
    assert max(abs(s["compensation_nm"]) for s in result.telemetry) > 10.0
    assert max(_max_relative_difference(live.telemetry, result.telemetry).values()) <= SAME_ESTIMATE_REL


def _twist_error_rms(ecu: list[dict], truth: list[dict], window_s: tuple[float, float]) -> float:
    """ECU telemetry sample i (its cycle i + 1) estimates the state its frames were read at,
    which the plant published as truth sample i - 1."""
    errors = [x["est_shaft_twist_rad"] - truth[i - 1]["shaft_twist_rad"] for i, x in enumerate(ecu)
              if i and window_s[0] <= x["t_s"] <= window_s[1]]
    assert len(errors) > 20 and all(math.isfinite(e) for e in errors)
    return float(np.sqrt(np.mean(np.square(errors))))


def test_the_estimates_stay_right_while_the_plant_applies_the_demand_alone(settings, paper):
    """The ECU's frames lost on their way from 0.4 s to 1.2 s (during the dry tip-in): the plant
    falls back to the demand torque, the ECU does not know and keeps commanding.  Its shaft
    twist estimate keeps the accuracy of a run without the fault (before: 8 times worse)."""
    window = (0.45, 1.2)
    errors = {}
    for name, faults in (("healthy", []), ("fallback", ["drop:ASC_TorqueComp@0.4-1.2"])):
        ecu, plant = RecordingSink(), RecordingSink()
        run = run_over_bus(paper, settings, "alqt", {"interface": "virtual", "channel": f"fallback-{name}"},
                           ecu_telemetry=ecu, plant_telemetry=plant, faults=[parse_fault(f) for f in faults],
                           answer_timeout_s=0.2)
        in_window = [s for s in ecu.telemetry if window[0] <= s["t_s"] <= window[1]]
        assert all(s["mode"] == "ACTIVE" and s["torque_measured"] for s in in_window)
        if faults:
            assert run.plant.fallback_cycles >= 35
            assert all(s["applied_compensation_nm"] == 0.0 for s in in_window[3:])   # the engine says so
            assert max(abs(s["compensation_nm"]) for s in in_window) > 10.0             # what it asked for
        errors[name] = _twist_error_rms(ecu.telemetry, plant.truth, window)
    assert errors["fallback"] <= 1.5 * errors["healthy"], errors
