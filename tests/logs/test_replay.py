"""Replay of a logger's file into the ECU: the golden log reproduces bit for bit, any change
of the ECU's behaviour is reported as the first divergence, and shadow mode sends nothing."""

from __future__ import annotations

import json
import threading

import can
import pytest
from logs_helpers import GOLDEN_LOG, run_cli, write_log

from antishuffle.bus import FaultFlag, e2e, load_database, open_bus
from antishuffle.apps.cli import main as cli_main
from antishuffle.apps.replay import compare, replay
from antishuffle.timing import load_log

ECU_IDS = {0x120, 0x300}
INPUT_IDS = {0x100, 0x110, 0x111}


@pytest.fixture(scope="module")
def golden():
    return load_log(GOLDEN_LOG)


@pytest.fixture(scope="module")
def golden_replay(golden):
    return replay(golden)


def test_the_golden_log_replays_to_a_match_through_the_command(tmp_path):
    out = tmp_path / "replay.json"
    proc = run_cli(["replay", str(GOLDEN_LOG), "--json", str(out)])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "process replay: MATCH" in proc.stdout
    data = json.loads(out.read_text())
    comparison = data["comparison"]
    assert comparison["compared"] and comparison["match"] and comparison["first_divergence"] is None
    assert comparison["messages"]["ASC_TorqueComp"]["compared"] == 150
    assert comparison["messages"]["ASC_Status"]["compared"] == 29   # the 30th was not logged yet
    assert data["triggers"] == data["cycles"] == 150
    assert len(data["cycles_detail"]) == 150 and data["cycles_detail"][0]["mode"] == "ACTIVE"


def _sent_without_timing(result) -> list[tuple]:
    """The frames a replay sent, with what depends on how long a cycle took masked out: the
    OVERRUN bit and OverrunCount of ASC_Status (a loaded machine may overrun a cycle; the
    replay comparison leaves them out too unless --strict-timing)."""
    db = load_database()
    status = db.get_message_by_name("ASC_Status")
    out = []
    for s in result.sent:
        msg = s.message
        if msg.arbitration_id == status.frame_id:
            values = status.decode(bytes(msg.data), decode_choices=False)
            values.pop("CRC"), values.pop("OverrunCount")
            values["FaultFlags"] = int(values["FaultFlags"]) & ~int(FaultFlag.OVERRUN)
            out.append((msg.arbitration_id, tuple(sorted(values.items())), msg.timestamp, s.cycle))
        else:
            out.append((msg.arbitration_id, bytes(msg.data), msg.timestamp, s.cycle))
    return out


def test_the_ecu_core_is_deterministic(golden, golden_replay):
    again = replay(golden)
    assert _sent_without_timing(golden_replay) == _sent_without_timing(again)
    # not only the quantized frames: the ECU's own figures are equal to the last bit
    for a, b in zip(golden_replay.telemetry, again.telemetry, strict=True):
        for key in ("compensation_nm", "slope_estimate", "est_shaft_twist_rad", "est_engine_speed_rad_s"):
            assert a[key] == b[key] or (a[key] != a[key] and b[key] != b[key]), key
    assert compare(golden_replay)["match"] is True


def _with_torque(frames: list[can.Message], index: int, delta_nm: float) -> list[can.Message]:
    """A copy of ``frames`` whose ``index``-th ASC_TorqueComp asks ``delta_nm`` more (CRC
    recomputed: a plausible frame, not a corrupt one)."""
    db = load_database()
    message = db.get_message_by_name("ASC_TorqueComp")
    config = e2e.e2e_table(db)["ASC_TorqueComp"]
    out, seen = [], 0
    for msg in frames:
        if msg.arbitration_id == message.frame_id:
            if seen == index:
                values = message.decode(bytes(msg.data), decode_choices=False)
                values["TorqueComp"] += delta_nm
                data = bytearray(message.encode(values, strict=False))
                e2e.protect(data, config)
                msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, data=bytes(data),
                                  is_extended_id=False, channel=msg.channel)
            seen += 1
        out.append(msg)
    return out


def test_a_changed_ecu_frame_is_the_first_divergence(golden, tmp_path):
    tampered = write_log(tmp_path / "tampered.blf", _with_torque(list(golden), 40, 0.10))  # two LSB
    out = tmp_path / "r.json"
    assert cli_main(["replay", str(tampered), "--json", str(out)]) == 1
    comparison = json.loads(out.read_text())["comparison"]
    first = comparison["first_divergence"]
    assert comparison["match"] is False
    assert (first["message"], first["index"], first["signal"]) == ("ASC_TorqueComp", 40, "TorqueComp")
    assert first["recorded"] - first["replayed"] == pytest.approx(0.10)
    assert first["tolerance"] == pytest.approx(0.05)
    assert comparison["messages"]["ASC_TorqueComp"]["mismatching_frames"] == 1
    assert comparison["messages"]["ASC_Status"]["mismatching_frames"] == 0


def test_one_lsb_is_within_tolerance(golden, tmp_path):
    nudged = write_log(tmp_path / "nudged.blf", _with_torque(list(golden), 40, 0.05))
    assert cli_main(["replay", str(nudged)]) == 0


def test_a_frame_missing_from_the_recording_is_a_divergence(golden, tmp_path):
    comps = [m for m in golden if m.arbitration_id == 0x120]
    lost = comps[60]
    path = write_log(tmp_path / "lost.blf", [m for m in golden if m is not lost])
    result = replay(load_log(path))
    comparison = compare(result)
    assert comparison["match"] is False
    first = comparison["first_divergence"]
    assert (first["message"], first["index"], first["signal"]) == ("ASC_TorqueComp", 60, "AliveCounter")
    assert first["recorded_t_s"] == pytest.approx(comps[61].timestamp)


def test_another_controller_diverges_from_the_recording(golden):
    comparison = compare(replay(golden, controller="flqt-dry"))
    assert comparison["match"] is False
    assert comparison["first_divergence"]["message"] in ("ASC_TorqueComp", "ASC_Status")


def test_outputs_as_log_csv_and_json_and_the_log_is_a_new_golden(tmp_path, capsys):
    out_log, out_csv, out_json = tmp_path / "new.asc", tmp_path / "out.csv", tmp_path / "out.json"
    assert cli_main(["replay", str(GOLDEN_LOG), "--out", str(out_log), "--csv", str(out_csv),
                     "--json", str(out_json)]) == 0
    rows = out_csv.read_text().splitlines()
    assert rows[0].startswith("t_s,message,cycle,final,")
    assert len(rows) == 1 + 150 + 30 + 1                     # TorqueComp, Status, the final frame
    assert rows[-1].split(",")[1:4] == ["ASC_TorqueComp", "150", "True"]
    outputs = json.loads(out_json.read_text())["outputs"]
    assert outputs[0]["message"] == "ASC_TorqueComp" and "TorqueComp" in outputs[0]
    written = load_log(out_log)
    assert sum(m.arbitration_id in INPUT_IDS for m in written) == 450
    assert sum(m.arbitration_id in ECU_IDS for m in written) == 181
    capsys.readouterr()
    assert cli_main(["replay", str(out_log)]) == 0            # replays to a match itself
    assert "ASC_TorqueComp: 151 compared" in capsys.readouterr().out
    only = tmp_path / "only.log"
    assert cli_main(["replay", str(GOLDEN_LOG), "--out", str(only), "--outputs-only"]) == 0
    assert {m.arbitration_id for m in load_log(only)} == ECU_IDS


def test_a_file_without_ecu_frames_replays_without_comparison(golden, tmp_path, capsys):
    inputs_only = write_log(tmp_path / "inputs.log", [m for m in golden if m.arbitration_id in INPUT_IDS])
    assert cli_main(["replay", str(inputs_only)]) == 0
    out = capsys.readouterr().out
    assert "150 ECU cycles, 180 frames sent" in out and "holds no ECU frames to compare" in out


# -- shadow mode ------------------------------------------------------------------------------

def test_replay_in_listen_only_computes_but_sends_nothing(golden):
    result = replay(golden, listen_only=True)
    assert result.sent == [] and result.cycles == 150
    modes = {t["mode"] for t in result.telemetry}
    assert modes == {"PASSIVE"}
    assert max(abs(t["compensation_nm"]) for t in result.telemetry) > 1.0   # computed, not applied


def test_the_ecu_in_listen_only_transmits_nothing_while_computing(golden, tmp_path, monkeypatch):
    """``antishuffle ecu --listen-only`` on a virtual bus fed with the golden inputs: an
    observer on the bus sees none of the ECU's ids; the stats and the ECU's log show it
    ran every cycle (telemetry off: NullPublisher)."""
    import antishuffle.service_support as service_support

    channel = "listen-only-test"
    opened = threading.Event()
    real_enter_bus = service_support.enter_bus

    def enter_bus(stack, cfg):
        bus = real_enter_bus(stack, cfg)
        opened.set()
        return bus

    monkeypatch.setattr(service_support, "enter_bus", enter_bus)
    inputs = [m for m in golden if m.arbitration_id in INPUT_IDS]
    seen: list[can.Message] = []

    def feed_and_watch() -> None:
        with open_bus({"interface": "virtual", "channel": channel}) as bus:
            opened.wait(30.0)
            for msg in inputs:
                bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False))
            while (msg := bus.recv(timeout=1.0)) is not None:     # anything the ECU sends
                seen.append(msg)

    feeder = threading.Thread(target=feed_and_watch)
    feeder.start()
    stats_json, log = tmp_path / "stats.json", tmp_path / "ecu.blf"
    try:
        rc = cli_main(["ecu", "--interface", "virtual", "--listen-only", "--channel", channel, "--no-telemetry",
                       "--max-cycles", "150", "--stats-json", str(stats_json), "--log", str(log)])
    finally:
        opened.set()
        feeder.join(30.0)
    assert rc == 0
    assert seen == [], f"the listen-only ECU sent {[hex(m.arbitration_id) for m in seen]}"
    stats = json.loads(stats_json.read_text())
    assert stats["cycles"] == 150 and stats["tx_errors"] == 0
    assert stats["compute_us"]["p50"] > 0.0
    logged = load_log(log)
    assert {m.arbitration_id for m in logged} == INPUT_IDS          # it saw the inputs, sent nothing
    assert len(logged) == 450


@pytest.mark.parametrize("suffix", [".asc", ".log", ".trc", ".csv", ".db"])
def test_the_golden_log_in_any_format_replays_to_a_match(golden, tmp_path, suffix):
    converted = write_log(tmp_path / f"golden{suffix}", golden)
    comparison = compare(replay(load_log(converted)))
    assert comparison["match"] is True, comparison["first_divergence"]
    assert comparison["messages"]["ASC_TorqueComp"]["compared"] == 150
