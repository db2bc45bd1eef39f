"""Property tests of the calibration write path: arbitrary bytes and arbitrary JSON to every
parameter key (and to keys that are not one) always get an answer, never leave an invalid or
loosened parameter set staged, and the 50 Hz task that applies them misses no deadline.

``decide`` is what the Zenoh service runs for every put (ecu/calibration/writes.py); the ECU
service runs on its own timer in a thread meanwhile and swaps every staged set in, as it does
on the bench.
"""

from __future__ import annotations

import gc
import json
import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from antishuffle.bus import open_bus
from antishuffle.config.loader import validate_model
from antishuffle.telemetry.sink import NullPublisher
from ecu.calibration.exchange import CalibrationExchange
from ecu.calibration.parameter_set import CalibrationSet
from ecu.calibration.table import BOUNDS, INTEGER, NUMBER, WEIGHT, value_at
from ecu.calibration.service import WRITE_SPACING_S
from ecu.calibration.writes import BATCH, REJECTED, STAGED, UNCHANGED, decide
from ecu.config import EcuConfig
from ecu.service import EcuService
from ecu.service_config import TaskSection
from ecu.weights import as_weight_matrix, weight_problem
from timing_verdicts import Baseline, check_timing

EXAMPLES = 3000   # README "Online calibration": the fuzz of the calibration API

# JSON values of every shape; floats include NaN and infinities (json.dumps writes them as the
# non-standard NaN/Infinity literals, which the ECU must refuse)
JSON_SCALARS = (st.none() | st.booleans() | st.integers() | st.integers(min_value=10 ** 300, max_value=10 ** 400)
                | st.floats(allow_nan=True, allow_infinity=True) | st.floats(-1e7, 1e7)
                | st.text(max_size=10) | st.sampled_from(["NaN", "nan", "inf", "-inf", "Infinity", "1e999", "0.4"]))
JSON_VALUES = st.recursive(JSON_SCALARS, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)


def _near_valid(param):
    """Values of the right shape around and beyond the calibration limits."""
    low, high = param.low, param.high
    number = st.one_of(st.floats(low, high), st.floats(-2 * abs(high) - 1, 2 * abs(high) + 1),
                       st.sampled_from([low, high, math.nextafter(high, math.inf), math.nextafter(low, -math.inf)]))
    if param.kind == NUMBER:
        return number
    if param.kind == INTEGER:
        return st.integers(int(low) - 5, int(high) + 5)
    if param.kind == BOUNDS:
        return st.lists(number, min_size=2, max_size=2)
    assert param.kind == WEIGHT
    entry = st.floats(-10.0, 1e6 + 1)
    return st.lists(entry, min_size=3, max_size=3) | st.lists(st.lists(entry, min_size=3, max_size=3), min_size=3,
                                                               max_size=3)


def _raw_payloads():
    """Bytes no JSON encoder writes: huge literals, deep nesting, bad UTF-8, non-standard constants."""
    depth = st.integers(1, 200_000)
    return st.one_of(
        st.binary(max_size=64),
        depth.map(lambda n: ("[" * n + "]" * n).encode()),
        depth.map(lambda n: ('{"a":' * n + "1" + "}" * n).encode()),
        st.integers(300, 5000).map(lambda n: ("1" + "0" * n).encode()),
        st.sampled_from([b"NaN", b"-Infinity", b"Infinity", b"1e999", b"", b" ", b"\xff\xfe", b"[1, 2, 3",
                         b'"0.4"', b"0.4 0.5", b"[NaN, 1, 1]", b"x" * 70_000]),
    )


@pytest.fixture(scope="module")
def start(settings) -> CalibrationSet:
    return CalibrationSet.from_settings(settings)


def _assert_sound(candidate: CalibrationSet, start: CalibrationSet) -> None:
    """A set the ECU may run on: the start-up schema holds, every value within its limits,
    the envelope never above the start-up file's, the thresholds in their roads' order."""
    validate_model(EcuConfig, candidate.document, start.settings.source)
    for key, param in start.parameters.items():
        value = value_at(candidate.document, param.path)
        entries = np.ravel(np.asarray(value, dtype=float)) if param.kind in (WEIGHT, BOUNDS) else [value]
        for v in entries:
            assert not isinstance(v, bool) and math.isfinite(v), (key, value)
            if param.kind == WEIGHT:
                assert abs(v) <= param.high, (key, value)
            else:
                assert param.low <= v <= param.high, (key, value)
        if param.kind == WEIGHT:
            assert weight_problem(as_weight_matrix(value, key)) is None, (key, value)
    env, env_start = candidate.settings.envelope, start.settings.envelope
    assert env.max_abs_nm <= env_start.max_abs_nm and env.max_rate_nm_s <= env_start.max_rate_nm_s
    thresholds = [r.min_slope for r in candidate.settings.regimes]
    assert thresholds == sorted(thresholds, reverse=True)
    stiffness = [candidate.settings.roads[r.road_model].tyre.slope(0.0) for r in candidate.settings.regimes]
    assert stiffness == sorted(stiffness, reverse=True)


@st.composite
def writes(draw, parameters):
    keys = sorted(parameters)
    key = draw(st.sampled_from(keys + [BATCH, "regimes/ice/R", "", "envelope", "regimes/wet/R/x"]))
    how = draw(st.sampled_from(["json", "near", "raw", "batch"]))
    if how == "raw":
        return key, draw(_raw_payloads())
    if how == "batch":
        chosen = draw(st.lists(st.sampled_from(keys), min_size=0, max_size=4, unique=True))
        changes = {k: draw(_near_valid(parameters[k]) | JSON_VALUES) for k in chosen}
        body = draw(st.sampled_from([{"changes": changes}, changes, {"changes": changes, "extra": 1}]))
        return BATCH, json.dumps(body).encode()
    param = parameters.get(key)
    value = draw(_near_valid(param)) if how == "near" and param is not None else draw(JSON_VALUES)
    return key, json.dumps(value).encode()


def test_every_write_is_answered_and_only_sound_sets_are_staged(start):
    exchange = CalibrationExchange(start, writes_enabled=True)
    parameters = dict(start.parameters)
    seen = {STAGED: 0, UNCHANGED: 0, REJECTED: 0}

    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                          HealthCheck.data_too_large])
    @given(write=writes(parameters), attachment=st.one_of(st.none(), st.binary(max_size=40),
                                                          JSON_VALUES.map(lambda v: json.dumps(v).encode())))
    def one_write(write, attachment):
        key, payload = write
        decision = decide(exchange, key, payload, attachment, writer="calib-writer")
        assert decision.status in seen
        seen[decision.status] += 1
        event(decision.status)
        if decision.status == REJECTED:
            assert decision.reason and len(decision.reason) < 400 and "\n" not in decision.reason
        else:
            assert decision.reason is None and decision.request is not None
            assert all(c.key in parameters for c in decision.request.changes)
        _assert_sound(exchange.latest, start)
        WRITES.append((key, payload, attachment))

    one_write()
    print(f"calibration fuzz: {sum(seen.values())} writes, {seen}")
    assert seen[STAGED] > 0 and seen[REJECTED] > 0 and seen[UNCHANGED] > 0   # every outcome was reached


WRITES: list[tuple[str, bytes, bytes | None]] = []   # what the property test sent, for the replay below


# A bare 20 ms task in a process of its own (no GIL shared with the ECU): how late this
# machine wakes a task up meanwhile; SIGTERM ends it and it prints its worst lateness in ms.
SLEEPER = """
import signal, sys, time
period, worst = 0.02, [0.0]
signal.signal(signal.SIGTERM, lambda *_: (print(worst[0] * 1e3, flush=True), sys.exit(0)))
deadline = time.monotonic() + period
while True:
    time.sleep(max(0.0, deadline - time.monotonic()))
    now = time.monotonic()
    worst[0] = max(worst[0], now - deadline)
    deadline = (now if now - deadline > period else deadline) + period
"""


def test_the_50_hz_task_misses_no_deadline_while_they_arrive(start, settings):
    """The writes of the property test again, now as the ECU process meets them: decided on
    the calibration worker's thread at its pace (one per WRITE_SPACING_S) while the ECU
    service runs its 20 ms task on its own timer and swaps every staged set in."""
    if not WRITES:
        pytest.skip("runs after the property test, on its writes")
    exchange = CalibrationExchange(start, writes_enabled=True)
    bus = open_bus({"interface": "virtual", "channel": "calibration-fuzz"})
    service = EcuService(settings=settings, task=TaskSection(trigger="timer", time_base="monotonic"), mode="alqt",
                         bus=bus, telemetry=NullPublisher(), calibration=exchange)
    gc.collect()
    gc.freeze()   # as ecu.main does after start-up: a full collection then costs ~0 instead of ~60 ms
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
    sleeper = subprocess.Popen([sys.executable, "-c", SLEEPER], stdout=subprocess.PIPE, text=True)
    thread.start()
    try:
        time.sleep(0.1)
        for key, payload, attachment in WRITES:
            decide(exchange, key, payload, attachment, writer="calib-writer")
            time.sleep(WRITE_SPACING_S)
        time.sleep(0.1)
    finally:
        stop.set()
        thread.join(timeout=5.0)
        bus.shutdown()
        gc.unfreeze()
        sleeper.terminate()
    sleeper_worst_ms = float(sleeper.communicate(timeout=10)[0])
    stats = service.stats.summary()
    period_ms = settings.period_s * 1e3
    print(f"{len(WRITES)} writes while the ECU ran {stats['cycles']} cycles, {exchange.change_count} changes applied; "
          f"compute {stats['compute_us']}, period {stats['period_ms']}; a bare sleeper's worst lateness "
          f"{sleeper_worst_ms:.1f} ms")
    assert exchange.change_count > 0
    # functional: the cycle itself, calibration swap included, always fits its period
    assert stats["overruns"] == 0 and stats["compute_us"]["max"] < period_ms * 1e3, stats
    # timing: no cycle starts a whole period late (the timer would drop one)
    check_timing(f"ECU timer period, longest, while {len(WRITES)} calibration writes arrive", stats["period_ms"]["max"],
                 unit="ms", requirement=2 * period_ms,
                 baseline=Baseline("a bare 20 ms sleeper's worst wake-up lateness (own process), same run",
                                   sleeper_worst_ms, "ms"),
                 derived=2 * period_ms + 2 * sleeper_worst_ms)
