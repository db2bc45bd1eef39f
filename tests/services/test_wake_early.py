"""Waking early and the prewarm twin (ecu/service.py), the plant's early wake, the deferred
frame log: lean-loop features that must not change what goes on the bus."""

from __future__ import annotations

import contextlib
import threading

import can
import pytest

from antishuffle.config.loader import ConfigError
from antishuffle.service_support import DeferredFrameLog, enter_bus
from antishuffle.telemetry.sink import NullPublisher, RecordingSink
from ecu.calibration.exchange import CalibrationExchange
from ecu.calibration.parameter_set import CalibrationSet
from ecu.service import EcuService
from ecu.service_config import TaskSection
from plant_sim.service import PlantService
from plant_sim.service_config import ActuatorSection, PacingSection


def _realtime_run(settings, scenario, task: TaskSection, plant_early_us: int, channel: str, calibration=None,
                  during=None):
    sink = RecordingSink()
    stop_ecu, stop_plant = threading.Event(), threading.Event()
    with contextlib.ExitStack() as stack:
        cfg = {"interface": "virtual", "channel": channel}
        ecu = EcuService(settings=settings, task=task, mode="alqt", bus=enter_bus(stack, cfg), telemetry=sink,
                         calibration=calibration)
        if during is not None:
            timer = threading.Timer(0.6, during)
            timer.start()
            stack.callback(timer.cancel)
        plant = PlantService(scenario=scenario, pacing=PacingSection(mode="realtime", wake_early_us=plant_early_us),
                             actuator=ActuatorSection(), bus=enter_bus(stack, cfg), telemetry=NullPublisher())
        thread = threading.Thread(target=ecu.run, args=(stop_ecu,), daemon=True)
        thread.start()
        try:
            plant.run(stop_plant)
        finally:
            stop_ecu.set()
            thread.join(timeout=5.0)
    return ecu, plant, sink


@pytest.mark.parametrize("recalibrated", [False, True], ids=["as-configured", "recalibrated-mid-run"])
def test_the_prewarm_twin_repeats_each_cycle_bit_for_bit(settings, paper, recalibrated):
    """The twin runs the cycle again on the last cycle's frames: the same code path on the
    same data, so it must reach the same estimate and command (else it warms the wrong code),
    across a recalibration too (it takes the new values at the same cycle boundary)."""
    short = paper.__class__(**{**paper.__dict__, "duration_s": 1.2})
    task = TaskSection(trigger="frame", time_base="monotonic", wake_early_us=500, prewarm=True)
    exchange = CalibrationExchange(CalibrationSet.from_settings(settings), writes_enabled=True)
    ecu, plant, sink = _realtime_run(
        settings, short, task, plant_early_us=300, channel=f"t-prewarm-{recalibrated}",
        calibration=exchange if recalibrated else None,
        during=(lambda: exchange.submit({"regimes/dry/R": 0.05}, source="test", request_id="r")) if recalibrated
        else None)
    # (both services share one interpreter here: on a busy machine an answer may come late;
    # what is checked is that the twin repeats whatever the ECU did)
    assert plant.stats.cycles == 60 and ecu.stats.cycles >= 60
    if recalibrated:
        assert exchange.change_count == 1 and ecu.settings.regime("dry").input_weight[0, 0] == 0.05
    twin = ecu._twin
    # every cycle since it was built, in lockstep (a twin that took too long is dropped and a
    # new one built: on a very busy machine), the last one too if the loop woke once more
    assert twin is not None and twin.stats.cycles >= 20 and twin.settings is ecu.settings
    last = ecu._twin_since + twin.stats.cycles - 1          # the real cycle it repeated last
    assert last in (ecu.stats.cycles - 1, ecu.stats.cycles)
    out = twin._last_output[0]
    previous = sink.telemetry[last - 1]
    assert out.compensation_nm == previous["compensation_nm"]
    assert out.estimated_state == (previous["est_engine_speed_rad_s"], previous["est_wheel_speed_rad_s"],
                                   previous["est_shaft_twist_rad"], previous["est_vehicle_speed_m_s"])


def test_prewarm_needs_an_early_wake():
    with pytest.raises(ValueError, match="wake_early_us"):
        TaskSection(trigger="frame", prewarm=True)


def test_a_broken_prewarm_setting_names_the_file_and_the_section(tmp_path):
    from antishuffle.resources import config_file
    from ecu.service_config import load_ecu_service_config

    text = config_file("services", "ecu-udp.toml").read_text().replace("wake_early_us = 300", "wake_early_us = 0")
    path = tmp_path / "ecu.toml"
    path.write_text(text.replace('ecu_config = "../ecu.toml"', f'ecu_config = "{config_file("ecu.toml")}"'))
    with pytest.raises(ConfigError) as info:
        load_ecu_service_config(path)
    assert str(path) in str(info.value) and "task" in str(info.value) and "wake_early_us" in str(info.value)


class ListWriter(can.Listener):
    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self.stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)

    def stop(self) -> None:
        self.stopped = True


def test_the_deferred_log_writes_in_order_on_flush_and_on_stop():
    writer = ListWriter()
    log = DeferredFrameLog(writer, max_pending=3)
    frames = [can.Message(arbitration_id=i, data=bytes([i])) for i in range(5)]
    log.on_message_received(frames[0])
    log.on_message_received(frames[1])
    assert writer.frames == []                       # nothing written inside the cycle
    log.flush()
    assert writer.frames == frames[:2]
    for f in frames[2:5]:
        log.on_message_received(f)                   # the third pending one reaches the bound
    assert writer.frames == frames[:5]
    log.on_message_received(frames[0])
    log.stop()
    assert writer.frames == frames + [frames[0]] and writer.stopped


def test_a_twin_too_slow_for_the_period_is_dropped_and_tried_again_later(settings):
    """On a machine where the twin costs more than a tenth of the period (an emulated guest)
    the ECU stops running it, and tries a new one once its mean cost has been forgotten."""
    with contextlib.ExitStack() as stack:
        task = TaskSection(trigger="frame", time_base="monotonic", wake_early_us=300, prewarm=True)
        ecu = EcuService(settings=settings, task=task, mode="alqt",
                         bus=enter_bus(stack, {"interface": "virtual", "channel": "t-slow-twin"}),
                         telemetry=NullPublisher())
        ecu._catch_up_twin(0, None)                       # first cycle's end: a twin is built
        assert ecu._twin is not None and ecu._twin_pending is not None
        ecu._prewarm_mean_ns = 5 * ecu._period_ns // 10   # as if it took 10 ms per run
        ecu._prewarm()
        assert ecu._twin is None and ecu.stats.prewarm_skips == 1
        cycles = 0
        while ecu._twin is None:
            ecu._catch_up_twin(0, None)
            cycles += 1
        assert 50 < cycles < 500                          # ~ln(5)*50 cycles of forgetting


def test_cpu_affinity_is_applied_or_reported():
    import os

    from antishuffle.runtime import apply_cpu_affinity

    before = os.sched_getaffinity(0)
    try:
        cpu = min(before)
        assert apply_cpu_affinity((cpu,)) == f"cpu affinity: CPU {cpu}" and os.sched_getaffinity(0) == {cpu}
        line = apply_cpu_affinity((4096,))           # no such CPU: the thread stays where it was
        assert "not applied" in line and os.sched_getaffinity(0) == {cpu}
        assert apply_cpu_affinity(()) == "cpu affinity: any CPU"
    finally:
        os.sched_setaffinity(0, before)
