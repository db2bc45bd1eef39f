"""The printed metric tables: every metric with its unit, a bus run's table saying where its
estimator columns come from."""

from __future__ import annotations

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import EXTRA_NAMES, METRIC_NAMES, METRIC_UNITS, coverage_notes
from antishuffle.apps.report import bus_run_note, coverage_lines, format_table, run_result
from antishuffle.bus import load_database
from plant_sim.scenario import load_scenario


def _result():
    metrics = {name: 0.5 for name in METRIC_NAMES} | {"t90": None}
    return run_result("alqt", "paper", {"dry": metrics, "wet": metrics})


def test_every_metric_has_its_unit_under_its_name():
    header, units, rule, *rows = format_table([_result()]).splitlines()
    assert set(METRIC_UNITS) >= set(METRIC_NAMES) | set(EXTRA_NAMES)
    for name in METRIC_NAMES:
        end = header.index(name) + len(name)   # right-aligned columns: the unit ends where the name ends
        assert units[:end].rstrip().endswith(METRIC_UNITS[name]), (name, units)
    assert set(rule) == {"-"} and len(rows) == 2 and rows[0].split()[:2] == ["alqt", "dry"]
    assert rows[0].split()[2 + METRIC_NAMES.index("t90")] == "-"


def test_a_bus_table_says_where_its_estimator_columns_come_from():
    note = bus_run_note(0.02)
    status_ms = load_database().get_message_by_name("ASC_Status").cycle_time
    assert "from ASC_Status (SlopeEstimate, RoadClass)" in note and f"every {status_ms:g} ms" in note
    assert "every 20 ms ECU step" in note
    table = format_table([_result()], note=note)
    assert table.endswith(note) and table.splitlines()[1].split() == [METRIC_UNITS[n] for n in METRIC_NAMES]


def test_what_the_run_did_not_cover_is_said(tmp_path, settings):
    """A road by distance the car never reaches and a tip-in too late for its window: no
    config rule can know these before the run, so the table says so after it."""
    scenario = tmp_path / "by-distance.toml"
    scenario.write_text("""
name = "by-distance"
duration_s = 3.0
initial_speed_m_s = 5.0
initial_torque_nm = 15.0
road_sequence = [{ road = "dry", from_m = 0.0 }, { road = "wet", from_m = 8.0 }, { road = "cobble", from_m = 500.0 }]
[demand]
initial_nm = 15.0
events = [{ kind = "step", at_s = 0.3, to_nm = 90.0 }, { kind = "step", at_s = 2.5, to_nm = 120.0 }]
""")
    trace = run_closed_loop(load_scenario(scenario), settings, "alqt")
    assert trace.road_index[-1] == 1    # on wet asphalt at the end: 8 m reached, 500 m not
    assert coverage_notes(trace) == [
        "road_sequence[2] (cobble) was never reached in the 3 s of the run, so it has no row",
        "wet: the tip-in at 2.5 s leaves 0.50 s of its 1.8 s window before the end of the run: its row covers "
        "the shorter window"]
    assert coverage_lines({"a": ["x"], "b": ["x"]}) == ["note: x"]
    assert coverage_lines({"a": ["x"], "b": []}) == ["note: a: x"]
