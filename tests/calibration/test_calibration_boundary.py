"""A validated change is applied at the next cycle boundary, never in the middle of a cycle
(the ECU service on a virtual bus, lockstep with the plant: deterministic)."""

from __future__ import annotations

from calibration_helpers import run_with_calibration

from antishuffle.telemetry.sink import RecordingSink
from ecu.calibration.exchange import CalibrationExchange

WRITE_DURING_CYCLE = 60   # 0-based; the tip-in is at 1.0 s = cycle 50


def test_a_write_arriving_mid_cycle_takes_effect_at_the_next_cycle(monkeypatch, wet_scenario, initial, reference):
    applied = []
    exchange = CalibrationExchange(initial, writes_enabled=True, on_applied=applied.append)
    sink = RecordingSink()

    def write_inside_the_step(service):
        controller_step = type(service.controller).step
        calls = {"n": 0}

        def step(controller, *args, **kwargs):
            # The write is validated and staged while the cycle computes.
            if calls["n"] == WRITE_DURING_CYCLE:
                exchange.submit({"regimes/wet/R": 0.4}, source="test", request_id="mid")
            calls["n"] += 1
            return controller_step(controller, *args, **kwargs)

        monkeypatch.setattr(type(service.controller), "step", step)

    run, service = run_with_calibration(monkeypatch, exchange, wet_scenario, initial.settings, "alqt",
                                        {"interface": "virtual", "channel": "calib-mid"}, seed=5,
                                        ecu_telemetry=sink, on_service=write_inside_the_step)
    assert run.ecu.cycles == len(reference["ecu/telemetry"]) == 150
    [record] = applied
    assert record.request.request_id == "mid" and record.cycle == WRITE_DURING_CYCLE + 1
    assert service.settings.regime("wet").input_weight[0, 0] == 0.4
    assert exchange.change_count == 1

    ref = [s["compensation_nm"] for s in reference["ecu/telemetry"]]
    got = [s["compensation_nm"] for s in sink.samples["ecu/telemetry"]]
    k = record.cycle
    assert got[:k] == ref[:k]                       # the cycle the write arrived in ran on the old R
    assert all(s["regime"] == "wet" for s in sink.samples["ecu/telemetry"][k:k + 20])
    assert got[k] != ref[k]                         # the next one on the new R
    assert max(abs(a) for a in got[k:k + 25]) < 0.6 * max(abs(b) for b in ref[k:k + 25])  # 10x R: less torque

    status = sink.samples["ecu/status"]
    assert all("calibration_changes" in s for s in status)
    counts = [(s["cycles"], s["calibration_changes"]) for s in status]   # cycles: run so far
    assert all(n == (0 if cycles <= k else 1) for cycles, n in counts), counts


def test_without_calibration_the_status_counts_no_change(reference):
    assert reference["ecu/status"] and all(s["calibration_changes"] == 0 for s in reference["ecu/status"])
