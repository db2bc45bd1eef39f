"""Calibration over Zenoh with mutual TLS and access control, on 127.0.0.1 only: reads,
guarded writes, rejections, the change log, the effect in telemetry, a burst of writes
during a realtime run."""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time

import pytest
import zenoh
from calibration_helpers import (
    client_config,
    ecu_config,
    free_port,
    run_with_calibration,
    write_json5,
)

from antishuffle.bus import open_bus
from antishuffle.apps.calib import EcuLink, NoAnswer
from antishuffle.config.loader import ConfigError
from antishuffle.telemetry.publisher import TelemetryPublisher
from antishuffle.telemetry.sink import NullPublisher
from antishuffle.telemetry.session import TelemetryConnectError, open_session
from ecu.calibration.service import (
    BUSY_ANSWERS_WAITING,
    CHANGES_KEY,
    DOCUMENT_KEY,
    EVENT_QUEUE_SIZE,
    PARAMS_PREFIX,
    QUERY_BURST,
    QUERY_RATE_HZ,
    RESULTS_KEY,
    CalibrationConfigError,
    enter_calibration,
)
from ecu.service import EcuService
from ecu.service_config import CalibrationSection, TaskSection

WRITER = ("calib-writer",)


@pytest.fixture
def endpoint(tmp_path, certs):
    """Zenoh configs of one calibration endpoint on a free port: the ECU's and its clients'."""
    port = free_port()
    return {
        "dir": tmp_path,
        "ecu": write_json5(tmp_path / "ecu.json5", ecu_config(certs, port)),
        "writer": write_json5(tmp_path / "writer.json5", client_config(certs, port, "calib-writer")),
        "viewer": write_json5(tmp_path / "viewer.json5", client_config(certs, port, "calib-viewer")),
        "anonymous": write_json5(tmp_path / "anonymous.json5", client_config(certs, port, None, timeout_ms=500)),
        "plain": write_json5(tmp_path / "plain.json5", client_config(certs, port, None, tls=False, timeout_ms=500)),
    }


def section(path, *, writes: bool = True) -> CalibrationSection:
    return CalibrationSection(enabled=True, writes=writes, zenoh_config=str(path), writer_cert_common_names=WRITER)


@contextlib.contextmanager
def calibration_ecu(endpoint, settings, *, writes: bool = True, cycling: bool = True):
    """The ECU's calibration service; with ``cycling`` an ECU service runs its 50 Hz loop (on
    its own timer, no plant: safe cycles) so that writes get applied."""
    with contextlib.ExitStack() as stack:
        service = enter_calibration(stack, section(endpoint["ecu"], writes=writes), endpoint["dir"], settings)
        if cycling:
            bus = open_bus({"interface": "virtual", "channel": f"calib-{id(service)}"})
            stack.callback(bus.shutdown)
            ecu = EcuService(settings=settings, task=TaskSection(trigger="timer", time_base="monotonic"),
                             mode="alqt", bus=bus, telemetry=NullPublisher(), calibration=service.exchange)
            stop = threading.Event()
            thread = threading.Thread(target=ecu.run, args=(stop,), daemon=True)
            thread.start()
            stack.callback(thread.join, 5.0)
            stack.callback(stop.set)
        yield service


@contextlib.contextmanager
def link(endpoint, who: str, timeout_s: float = 2.0):
    client = EcuLink(endpoint[who], timeout_s)
    try:
        yield client
    finally:
        client.close()


def values(client: EcuLink, key: str = "**") -> dict:
    return {p["key"]: p for p in client.query(f"{PARAMS_PREFIX}/{key}")}


# -- reading ---------------------------------------------------------------------------------

def test_every_client_reads_the_live_values_with_units(endpoint, settings, initial):
    with calibration_ecu(endpoint, settings, cycling=False), link(endpoint, "viewer") as viewer:
        params = values(viewer)
        assert set(params) == set(initial.parameters)
        wet_r = params["regimes/wet/R"]
        assert (wet_r["value"], wet_r["unit"], wet_r["writes_enabled"]) == (0.04, "1/(N m)^2", True)
        assert params["regimes/wet/Q"]["value"] == [10.0, 100.0, 200.0]
        assert params["controller/horizon_steps"]["value"] == 25
        assert set(values(viewer, "regimes/wet/*")) == {f"regimes/wet/{n}" for n in ("F", "Q", "R", "min_slope")}
        [document] = viewer.query(DOCUMENT_KEY)
        assert document["document"]["regimes"][1]["R"] == 0.04 and document["change_count"] == 0
        with pytest.raises(NoAnswer, match="no calibratable parameter"):
            viewer.query(f"{PARAMS_PREFIX}/regimes/ice/R")


def test_a_client_without_a_certificate_cannot_even_connect(endpoint, settings):
    with calibration_ecu(endpoint, settings, cycling=False):
        for who in ("anonymous", "plain"):
            with pytest.raises(TelemetryConnectError):
                EcuLink(endpoint[who], 1.0)


# -- writing ---------------------------------------------------------------------------------

def test_a_valid_write_is_applied_logged_and_counted(endpoint, settings):
    changes: queue.SimpleQueue = queue.SimpleQueue()
    with calibration_ecu(endpoint, settings) as ecu, link(endpoint, "viewer") as viewer, \
            link(endpoint, "writer") as writer:
        log_sub = viewer.session.zenoh.declare_subscriber(CHANGES_KEY, lambda s: changes.put(json.loads(s.payload.to_bytes())))
        time.sleep(0.2)  # the subscription reaches the ECU
        result = writer.write({"regimes/wet/R": 0.4}, source="tester@bench")
        assert result["status"] == "applied" and result["reason"] is None
        assert result["changes"] == [{"key": "regimes/wet/R", "old": 0.04, "new": 0.4, "unit": "1/(N m)^2"}]
        assert result["cycle"] >= 0 and result["change_count"] == 1
        record = changes.get(timeout=2.0)
        assert {k: record[k] for k in ("key", "old", "new", "source", "cycle", "change_count")} == {
            "key": "regimes/wet/R", "old": 0.04, "new": 0.4, "source": "tester@bench",
            "cycle": result["cycle"], "change_count": 1}
        assert abs(record["unix_time_s"] - time.time()) < 10.0 and record["t_s"] >= 0.0
        assert values(viewer, "regimes/wet/R")["regimes/wet/R"]["value"] == 0.4
        assert ecu.exchange.running.settings.regime("wet").input_weight[0, 0] == 0.4
        batch = writer.write({"regimes/wet/R": 0.4, "switch/dwell_s": 0.1, "regimes/dry/Q": [20, 200, 50]}, "t")
        assert batch["status"] == "applied" and [c["key"] for c in batch["changes"]] == [
            "switch/dwell_s", "regimes/dry/Q"]
        assert batch["change_count"] == 3
        assert writer.write({"regimes/wet/R": 0.4}, "t")["status"] == "unchanged"
        log_sub.undeclare()


def test_a_write_with_calibration_writes_disabled_is_refused(endpoint, settings):
    with calibration_ecu(endpoint, settings, writes=False) as ecu, link(endpoint, "writer") as writer:
        assert "read-only" in ecu.banner
        result = writer.write({"regimes/wet/R": 0.4}, "t")
        assert result["status"] == "rejected" and "writes are disabled" in result["reason"]
        assert values(writer, "regimes/wet/R")["regimes/wet/R"]["value"] == 0.04
        assert ecu.exchange.change_count == 0


@pytest.mark.parametrize("value, reason", [
    (-1.0, "outside the calibration limits"),
    ("0.4", "must be a number"),
    ([[1, 2, 0], [2, 1, 0], [0, 0, 1]], "must be a number"),
])
def test_an_invalid_value_is_rejected_and_the_running_values_stay(endpoint, settings, value, reason):
    with calibration_ecu(endpoint, settings) as ecu, link(endpoint, "writer") as writer:
        result = writer.write({"regimes/wet/R": value}, "t")
        assert result["status"] == "rejected" and reason in result["reason"]
        assert values(writer, "regimes/wet/R")["regimes/wet/R"]["value"] == 0.04
        assert ecu.exchange.change_count == 0 and ecu.exchange.latest is ecu.exchange.running


def test_malformed_payloads_are_rejected(endpoint, settings):
    with calibration_ecu(endpoint, settings) as ecu, link(endpoint, "writer") as writer:
        results: queue.SimpleQueue = queue.SimpleQueue()
        sub = writer.session.zenoh.declare_subscriber(RESULTS_KEY, lambda s: results.put(json.loads(s.payload.to_bytes())))
        time.sleep(0.2)
        for key, payload in [("regimes/wet/R", b"not json"), ("regimes/wet/R", b"NaN"),
                             ("regimes/wet/Q", b"[[1, 2, 0], [2, 1, 0], [0, 0, 1]]"),
                             ("batch", b'{"regimes/wet/R": 0.4}'), ("controller/period_s", b"0.01")]:
            writer.session.zenoh.put(f"{PARAMS_PREFIX}/{key}", payload)
            result = results.get(timeout=2.0)
            assert result["status"] == "rejected", (key, payload, result)
        sub.undeclare()
        assert ecu.exchange.change_count == 0


def test_odd_payloads_get_a_rejected_answer_with_the_reason(endpoint, settings):
    """Issue 12: a 401-digit integer raised OverflowError, deep nesting RecursionError, and no
    result was published (the client was told the access control had dropped its write)."""
    cases = [("regimes/wet/R", ("1" + "0" * 400).encode(), "must be finite"),
             ("regimes/wet/F", ("[" * 20000 + "]" * 20000).encode(), "nested too deeply"),
             ("regimes/wet/R", b'{"a":' * 5000 + b"1" + b"}" * 5000, "nested too deeply"),
             ("regimes/wet/R", b"Infinity", "not JSON"),
             ("regimes/wet/R", b"\xff\xfe", "not JSON"),
             ("regimes/wet/R", b"1" * 70_000, "more than"),
             ("envelope/max_abs_nm", json.dumps(settings.envelope.max_abs_nm + 1).encode(), "calibration limits")]
    with calibration_ecu(endpoint, settings) as ecu, link(endpoint, "writer") as writer:
        results: queue.SimpleQueue = queue.SimpleQueue()
        sub = writer.session.zenoh.declare_subscriber(RESULTS_KEY, lambda s: results.put(json.loads(s.payload.to_bytes())))
        time.sleep(0.2)
        for n, (key, payload, reason) in enumerate(cases):
            writer.session.zenoh.put(f"{PARAMS_PREFIX}/{key}", payload, attachment=json.dumps({"request_id": str(n)}))
            result = results.get(timeout=2.0)
            assert result["request_id"] == str(n) and result["status"] == "rejected", (key, result)
            assert reason in result["reason"], (key, result["reason"])
        sub.undeclare()
        assert ecu.exchange.change_count == 0 and ecu.exchange.latest is ecu.exchange.running


def test_the_change_log_names_the_writers_certificate(endpoint, settings):
    """The audit log's ``writer`` is the CN of the client certificate; ``source`` is only the
    label the client chose (issue 12: the label was all there was)."""
    changes: queue.SimpleQueue = queue.SimpleQueue()
    with calibration_ecu(endpoint, settings), link(endpoint, "viewer") as viewer, link(endpoint, "writer") as writer:
        sub = viewer.session.zenoh.declare_subscriber(CHANGES_KEY, lambda s: changes.put(json.loads(s.payload.to_bytes())))
        time.sleep(0.2)
        result = writer.write({"regimes/wet/R": 0.4}, source="the-boss@anywhere")
        assert result["status"] == "applied" and result["writer"] == "calib-writer"
        record = changes.get(timeout=2.0)
        assert (record["writer"], record["source"]) == ("calib-writer", "the-boss@anywhere")
        # a put without a source id (any Zenoh client): the only writer connected
        writer.session.zenoh.put(f"{PARAMS_PREFIX}/regimes/wet/R", b"0.5")
        assert changes.get(timeout=2.0)["writer"] == "calib-writer"
        sub.undeclare()


def test_a_flood_of_queries_is_rate_limited(endpoint, settings):
    """2000 queries at once: the ECU answers at most its rate, drops the rest (no reply), and
    keeps answering afterwards (issue 12: an unbounded queue of 2000 events, 10 s of work)."""
    with calibration_ecu(endpoint, settings) as ecu, link(endpoint, "viewer") as viewer:
        replies = []
        t0 = time.monotonic()
        for _ in range(2000):
            viewer.session.zenoh.get(f"{PARAMS_PREFIX}/regimes/wet/R", lambda reply: replies.append(reply.ok is not None))
        time.sleep(1.5)
        elapsed_s = time.monotonic() - t0
        assert ecu.queries_dropped > 0
        assert sum(replies) <= QUERY_BURST + QUERY_RATE_HZ * elapsed_s + 1, (sum(replies), elapsed_s)
        time.sleep(2.5)  # the bucket fills again
        assert values(viewer, "regimes/wet/R")["regimes/wet/R"]["value"] == 0.04


def test_a_client_without_write_rights_is_denied_by_zenoh_access_control(endpoint, settings):
    with calibration_ecu(endpoint, settings) as ecu, link(endpoint, "viewer", timeout_s=1.0) as viewer:
        with pytest.raises(NoAnswer, match="access control"):
            viewer.write({"regimes/wet/R": 0.4}, "intruder")
        for key in ("batch", "changes", "results"):    # nor anything else under the prefix
            viewer.session.zenoh.put(f"{PARAMS_PREFIX}/{key}", b'{"changes": {"regimes/wet/R": 0.4}}')
        time.sleep(0.3)
        assert ecu.results_published == 0               # the ECU never saw the puts
        assert values(viewer, "regimes/wet/R")["regimes/wet/R"]["value"] == 0.04
        with link(endpoint, "writer") as writer:         # while the writer may
            assert writer.write({"regimes/wet/R": 0.4}, "t")["status"] == "applied"


def test_writes_need_mutual_tls(tmp_path, certs, settings):
    port = free_port()
    for name, config, reason in [
        ("tcp", ecu_config(certs, port, tls=False), "TLS on every endpoint"),
        ("tls", ecu_config(certs, port, mtls=False), "mutual TLS"),
    ]:
        path = write_json5(tmp_path / f"{name}.json5", config)
        with contextlib.ExitStack() as stack, pytest.raises(CalibrationConfigError, match=reason):
            enter_calibration(stack, section(path), tmp_path, settings)
    acl = ecu_config(certs, port)
    acl["access_control"] = {"enabled": True}
    with contextlib.ExitStack() as stack, pytest.raises(ConfigError, match="built from"):
        enter_calibration(stack, section(write_json5(tmp_path / "acl.json5", acl)), tmp_path, settings)
    with contextlib.ExitStack() as stack:  # read-only may go without TLS
        service = enter_calibration(stack, section(tmp_path / "tcp.json5", writes=False), tmp_path, settings)
        assert "read-only" in service.banner
    with pytest.raises(ValueError, match="writer_cert_common_names"):
        CalibrationSection(enabled=True, writes=True)


# -- in the closed loop ----------------------------------------------------------------------

def _telemetry_pair(tmp_path):
    port = free_port()
    common = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    listen = write_json5(tmp_path / "telemetry-listen.json5", {
        "mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "connect": {"endpoints": []}, **common})
    client = write_json5(tmp_path / "telemetry-client.json5", {
        "mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "listen": {"endpoints": []}, **common})
    return listen, client


def test_a_change_takes_effect_on_the_next_cycle_and_shows_in_telemetry(monkeypatch, endpoint, settings,
                                                                         wet_scenario, reference):
    listen, client = _telemetry_pair(endpoint["dir"])
    received: dict[str, dict[int, dict]] = {"antishuffle/ecu/telemetry": {}, "antishuffle/ecu/status": {}}

    def on_sample(sample: zenoh.Sample) -> None:
        data = json.loads(sample.payload.to_bytes())
        received[str(sample.key_expr)][data["seq"]] = data

    outcome: dict = {}
    services: list[EcuService] = []

    def writer_thread() -> None:
        with link(endpoint, "writer") as writer:
            while not services or services[0].stats.cycles < 60:
                time.sleep(0.001)
            outcome["result"] = writer.write({"regimes/wet/R": 0.4}, "calibration engineer")

    with open_session(listen) as tsession, TelemetryPublisher(tsession) as publisher, \
            open_session(client) as monitor, calibration_ecu(endpoint, settings, cycling=False) as ecu:
        subs = [monitor.zenoh.declare_subscriber(key, on_sample) for key in received]
        deadline = time.monotonic() + 10
        while not publisher.has_subscribers("ecu/telemetry") and time.monotonic() < deadline:
            time.sleep(0.02)
        thread = threading.Thread(target=writer_thread)
        thread.start()
        run, _ = run_with_calibration(monkeypatch, ecu.exchange, wet_scenario, settings, "alqt",
                                      {"interface": "virtual", "channel": "calib-zenoh"}, seed=5,
                                      ecu_telemetry=publisher, on_service=services.append)
        thread.join(timeout=10)
        time.sleep(0.5)  # the last samples arrive
        for sub in subs:
            sub.undeclare()
    result = outcome["result"]
    assert result["status"] == "applied" and run.ecu.cycles == 150
    k = result["cycle"]
    assert 60 <= k < 100
    telemetry = received["antishuffle/ecu/telemetry"]
    assert len(telemetry) >= 140                         # loopback: DROP loses little, if anything
    ref = [s["compensation_nm"] for s in reference["ecu/telemetry"]]
    before = [seq for seq in telemetry if seq < k]
    after = [seq for seq in telemetry if k <= seq < k + 25]
    assert before and after
    assert all(telemetry[seq]["compensation_nm"] == ref[seq] for seq in before)
    assert max(abs(telemetry[seq]["compensation_nm"]) for seq in after) < 0.6 * max(abs(ref[seq]) for seq in after)
    status = received["antishuffle/ecu/status"].values()
    assert {s["calibration_changes"] for s in status if s["cycles"] <= k} == {0}
    assert {s["calibration_changes"] for s in status if s["cycles"] > k} == {1}


def test_a_burst_of_writes_during_a_realtime_run_misses_no_deadline(monkeypatch, endpoint, settings, wet_scenario):
    """100 writes back to back (10 of them invalid) during a 3 s realtime run: every cycle of
    the ECU still ends within its 20 ms period, every write is answered.  The ECU queues at
    most EVENT_QUEUE_SIZE requests: the others are answered "busy", and every write it took
    is decided on its value.

    The plant, a thread of the same process, is not held to zero late answers: it misses
    some without any calibration when the machine is loaded (measured: 6 late, 2 unanswered
    of 150 cycles with one other busy process on 2 cores)."""
    sent: list[tuple[str, bool]] = []
    results: queue.SimpleQueue = queue.SimpleQueue()
    services: list[EcuService] = []

    def burst() -> None:
        with link(endpoint, "writer") as writer:
            z = writer.session.zenoh
            sub = z.declare_subscriber(RESULTS_KEY, lambda s: results.put(json.loads(s.payload.to_bytes())))
            while not services or services[0].stats.cycles < 40:
                time.sleep(0.005)
            for n in range(100):  # back to back, as fast as the client can put
                valid = n % 10 != 9
                key = "regimes/wet/R" if n % 2 else "regimes/wet/Q"
                value = (0.04 + 0.01 * (n % 7) if key.endswith("R") else [10.0, 100.0 + n, 200.0]) if valid else -1.0
                request_id = f"burst-{n}"
                z.put(f"{PARAMS_PREFIX}/{key}", json.dumps(value), attachment=json.dumps({"request_id": request_id}))
                sent.append((request_id, valid))
            time.sleep(1.0)
            sub.undeclare()

    with calibration_ecu(endpoint, settings, cycling=False) as ecu:
        thread = threading.Thread(target=burst)
        thread.start()
        run, _ = run_with_calibration(monkeypatch, ecu.exchange, wet_scenario, settings, "alqt",
                                      {"interface": "virtual", "channel": "calib-burst"}, pacing="realtime",
                                      seed=5, on_service=services.append)
        thread.join(timeout=15)
        change_count = ecu.exchange.change_count
    answers = {}
    while not results.empty():
        r = results.get()
        answers[r["request_id"]] = r
    assert len(sent) == 100 and set(answers) == {rid for rid, _ in sent}, "every write is answered"
    busy = {rid for rid, a in answers.items() if "the ECU is busy" in (a["reason"] or "")}
    assert len(busy) <= 100 - EVENT_QUEUE_SIZE, len(busy)     # never more refused than the bound needs
    for request_id, valid in sent:
        if request_id not in busy:
            assert (answers[request_id]["status"] != "rejected") == valid, answers[request_id]
    assert all(a["writer"] == "calib-writer" for a in answers.values())
    applied = [a for a in answers.values() if a["status"] == "applied"]
    assert applied and change_count == sum(len(a["changes"]) for a in applied)
    assert len({a["cycle"] for a in applied}) < len(applied)     # a burst folds into few cycles
    ecu_stats, plant = run.ecu.summary(), run.plant.summary()
    period_us = settings.period_s * 1e6
    assert run.ecu.overruns == 0, ecu_stats
    assert ecu_stats["compute_us"]["max"] < period_us and ecu_stats["rx_tx_latency_us"]["max"] < period_us, ecu_stats
    assert run.ecu.cycles >= 148 and plant["answered"] >= 140, plant


BURST_WRITES = 1000


@pytest.mark.parametrize("busy_room", [BUSY_ANSWERS_WAITING, 4], ids=["shipped", "full-at-once"])
def test_every_write_of_a_long_burst_is_answered(monkeypatch, endpoint, settings, busy_room):
    """Far more writes than EVENT_QUEUE_SIZE, back to back, with congestion control BLOCK on
    the client so that every one reaches the ECU: each gets an answer (before: the busy
    answers waited in a list of EVENT_QUEUE_SIZE that dropped the oldest; 851 of 1000 got
    none). Every write is invalid (-1), so each is decided on its value unless refused as
    busy, and none waits for an ECU cycle. With room for only 4 busy answers the callback
    waits for room nearly every time: the writer is held back, nothing is lost."""
    monkeypatch.setattr("ecu.calibration.service.BUSY_ANSWERS_WAITING", busy_room)
    results: queue.SimpleQueue = queue.SimpleQueue()
    with calibration_ecu(endpoint, settings, cycling=False) as ecu, link(endpoint, "writer") as writer:
        z = writer.session.zenoh
        sub = z.declare_subscriber(RESULTS_KEY, lambda s: results.put(json.loads(s.payload.to_bytes())))
        put = z.declare_publisher(f"{PARAMS_PREFIX}/regimes/wet/R", congestion_control=zenoh.CongestionControl.BLOCK)
        for n in range(BURST_WRITES):
            put.put(b"-1", attachment=json.dumps({"request_id": f"burst-{n}"}).encode())
        answers: dict[str, dict] = {}
        deadline = time.monotonic() + 30.0
        while len(answers) < BURST_WRITES and time.monotonic() < deadline:
            with contextlib.suppress(queue.Empty):
                answer = results.get(timeout=0.1)
                answers[answer["request_id"]] = answer
        put.undeclare()
        sub.undeclare()
        refused_busy = ecu.writes_refused_busy
    assert set(answers) == {f"burst-{n}" for n in range(BURST_WRITES)}, f"{BURST_WRITES - len(answers)} unanswered"
    busy = {rid for rid, a in answers.items() if "the ECU is busy" in a["reason"]}
    assert len(busy) == refused_busy and len(busy) <= BURST_WRITES - EVENT_QUEUE_SIZE
    assert all(a["status"] == "rejected" for a in answers.values())
    decided = [a for rid, a in answers.items() if rid not in busy]
    assert decided and all("outside the calibration limits" in a["reason"] for a in decided), decided[:1]
