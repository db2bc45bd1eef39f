"""Bus timing, cross-process: the ECU's RX->TX latency and period jitter, loaded or not.

With and without a background CPU load, with and without SCHED_FIFO; also the peak RSS of
the ECU process.

    python -m antishuffle.apps.bench.bus_timing [--quick] [--json FILE]

Each configuration is one ``antishuffle.apps.crossprocess`` run (ECU and plant as two processes
on udp_multicast inside a private network namespace, realtime pacing; it writes
timing.json).  ``load``: one busy-loop process per core, started here, bounded in time and
stopped by its pid when the run ends.  ``fifo``: the ECU with ``realtime_priority = 50`` (a
copy of its service config) and the plant under ``chrt -f 49``: the ECU's period is
triggered by the plant's frames, so the plant's timing is in it.  Without a private
namespace (no root, no ``unshare``) every figure is None and the reason is given.

    no-load    no load started by the bench (other jobs on the machine: see the load average)
    pinned     normal scheduling, the ECU on CPU 1 and the plant on CPU 0 (``cpu_affinity``)
    rx_tx      ECU: trigger frame received -> ASC_TorqueComp sent [ms]
    jitter     ECU: |cycle start-to-start period - 20 ms| [ms]
    service_cycle_us   ECU: the cycle's work, trigger in hand -> its statistics done
                       (decode ... stats) [us]; ``stages_us`` each stage of it, ``receive``
                       the bus's receive stamp -> frame in hand (docs/performance.md)
    compute_us         ECU: cycle start -> ASC_TorqueComp sent [us] (the figure before stages)
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from antishuffle.apps.bench.common import load_average, standalone_main
from antishuffle.command import run_cli
from antishuffle.netns import NETNS_COMMAND, private_netns_problem
from antishuffle.resources import config_file

# (CPU load started by the bench, scheduling): "no-load" adds none -- what other jobs on the
# machine do meanwhile is in the load average reported with each run
CONFIGS = (("no-load", "normal"), ("no-load", "normal-pinned"), ("no-load", "fifo"), ("load", "normal"),
           ("load", "fifo"))
PINNED_CPUS = {"ecu": 1, "plant": 0}   # normal-pinned: the shipped configs with cpu_affinity set
ECU_FIFO_PRIORITY = 50
PLANT_FIFO_PRIORITY = 49

_BUSY_LOOP = "import sys, time\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end:\n    pass\n"


def short_scenario(directory: Path, duration_s: float) -> Path:
    """A `paper`-like scenario of ``duration_s``: dry asphalt, one tip-in to 90 Nm at 0.3 s."""
    path = directory / "bench-bus.toml"
    path.write_text(f'''name = "bench-bus"
description = "bus benchmark: dry asphalt, one tip-in"
duration_s = {duration_s}
plant_step_s = 0.0005
initial_speed_m_s = 5.0
initial_torque_nm = 15.0
vehicle_file = "{config_file("vehicle.toml")}"
roads_file = "{config_file("roads.toml")}"

[[road_sequence]]
road = "dry"
from_s = 0.0

[demand]
initial_nm = 15.0

[[demand.events]]
kind = "step"
at_s = 0.3
to_nm = 90.0
''')
    return path


def start_load(duration_s: float) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", _BUSY_LOOP, str(duration_s)]) for _ in range(os.cpu_count() or 1)]


def stop_load(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _ms(stats: dict | None) -> dict:
    if not stats:
        return {"p50": None, "p99": None, "max": None}
    return {k: (None if stats.get(k) is None else stats[k] / 1e3) for k in ("p50", "p99", "max")}


def pinned_configs(directory: Path) -> list[str]:
    """crossprocess arguments for copies of the shipped udp configs with ``cpu_affinity`` set."""
    args = []
    for service, option in (("ecu", "--ecu-config"), ("plant", "--plant-config")):
        source = config_file("services", f"{service}-udp.toml")
        text = re.sub(r'^(\s*\w+\s*=\s*)"\.\./', rf'\1"{source.parent.parent}/', source.read_text(), flags=re.M)
        text, n = re.subn(r"^cpu_affinity = \[\]", f"cpu_affinity = [{PINNED_CPUS[service]}]", text, flags=re.M)
        if n != 1:
            raise ValueError(f"{source}: no 'cpu_affinity = []' line to pin")
        directory.mkdir(parents=True, exist_ok=True)
        target = directory / f"{service}-udp-pinned.toml"
        target.write_text(text)
        args += [option, str(target)]
    return args


def run_config(out: Path, scenario: str, load: bool, fifo: bool, timeout_s: float, pinned: bool = False) -> dict:
    cmd = [*NETNS_COMMAND, sys.executable, "-m", "antishuffle.apps.crossprocess", "--out", str(out),
           "--pacing", "realtime", "--scenario", scenario]
    if pinned:
        cmd += pinned_configs(out / "configs")
    if fifo:
        cmd += ["--realtime-priority", str(ECU_FIFO_PRIORITY), "--plant-realtime-priority", str(PLANT_FIFO_PRIORITY)]
    busy = start_load(timeout_s) if load else []
    try:
        time.sleep(0.5 if load else 0.0)
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        load_after = load_average()
    finally:
        stop_load(busy)
    timing_path = out / "timing.json"
    if proc.returncode != 0 or not timing_path.exists():
        return {"error": f"crossprocess exit {proc.returncode}: {(proc.stderr or proc.stdout).strip()[-600:]}"}
    t = json.loads(timing_path.read_text())
    cycles = t["plant_cycles"]
    return {
        "rx_tx_ms": _ms(t["ecu_rx_tx_latency_us"]),
        "jitter_ms": t["ecu_period_jitter_ms"],
        "period_ms": t["ecu_period_ms"],
        "compute_us": t["ecu_compute_us"],
        "cycles": cycles,
        "answered": t["plant_answered"] + t["plant_answered_late"],
        "answered_late": t["plant_answered_late"],
        "unanswered": t["plant_unanswered"],
        "ecu_overruns": t["ecu_overruns"],
        "ecu_scheduling": t.get("ecu_scheduling"),
        "plant_realtime_priority": t.get("plant_realtime_priority"),
        "ecu_peak_rss_mib": None if t.get("ecu_peak_rss_kb") is None else t["ecu_peak_rss_kb"] / 1024,
        "plant_peak_rss_mib": None if t.get("plant_peak_rss_kb") is None else t["plant_peak_rss_kb"] / 1024,
        **_cycle_figures(t.get("ecu_service_cycle")),
        "ecu_loop": t.get("ecu_loop"),
        "load_average_after": load_after,
    }


def _pct(h: dict | None) -> dict:
    h = h or {}
    return {"p50": h.get("p50"), "p99": h.get("p99"), "max": h.get("max"), "n": h.get("n")}


def _cycle_figures(cycle: dict | None) -> dict:
    """The ECU's service_cycle summary as the bench reports it."""
    if not cycle:
        return {"service_cycle_us": _pct(None), "service_cycle_cpu_us": _pct(None), "stages_us": {},
                "worst_cycles": []}
    return {"service_cycle_us": _pct(cycle["cycle_us"]), "service_cycle_cpu_us": _pct(cycle["cpu_us"]),
            "stages_us": {name: _pct(h) for name, h in cycle["stages_us"].items() if h.get("n")},
            "worst_cycles": cycle.get("worst_cycles", [])}


def run(quick: bool = False) -> dict:
    problem = private_netns_problem()
    empty = {"rx_tx_p99_ms": None, "jitter_p99_ms": None}
    if problem is not None:
        return {**empty, "skipped": problem, "configs": {}}
    duration_s = 3.0 if quick else 10.0
    configs: dict = {}
    with tempfile.TemporaryDirectory(prefix="antishuffle-bench-bus-") as tmp:
        tmp_path = Path(tmp)
        scenario = "paper" if not quick else str(short_scenario(tmp_path, duration_s))
        for load, sched in CONFIGS:
            name = f"{load}-{sched}"
            configs[name] = run_config(tmp_path / name, scenario, load == "load", sched == "fifo",
                                       timeout_s=120.0 + 3 * duration_s, pinned=sched.endswith("pinned"))
    base, best = configs.get("no-load-normal", {}), configs.get("load-fifo", {})

    def p99(c: dict, key: str):
        return (c.get(key) or {}).get("p99")
    return {"rx_tx_p99_ms": p99(base, "rx_tx_ms"), "jitter_p99_ms": p99(base, "jitter_ms"),
            "rx_tx_p99_ms_load_fifo": p99(best, "rx_tx_ms"), "jitter_p99_ms_load_fifo": p99(best, "jitter_ms"),
            "jitter_p99_ms_load_normal": p99(configs.get("load-normal", {}), "jitter_ms"),
            "ecu_peak_rss_mib": base.get("ecu_peak_rss_mib"),
            "scenario": "paper" if not quick else f"dry tip-in, {duration_s} s", "configs": configs}


def stage_table(r: dict, configs: tuple[str, ...] = ("no-load-normal", "no-load-fifo", "load-fifo")) -> list[str]:
    """The per-stage medians / p99 of ``configs`` as Markdown table rows (docs/performance.md)."""
    names: list[str] = []
    for c in configs:
        for name in (r["configs"].get(c) or {}).get("stages_us", {}):
            if name not in names:
                names.append(name)
    rows = ["| stage | " + " | ".join(configs) + " |", "|---|" + "---|" * len(configs)]
    for name in [*names, "service_cycle_us"]:
        cells = []
        for c in configs:
            cfg = r["configs"].get(c) or {}
            h = cfg.get("service_cycle_us") if name == "service_cycle_us" else cfg.get("stages_us", {}).get(name)
            cells.append("–" if not h or h.get("p50") is None else f"{h['p50']:.0f} / {h['p99']:.0f}")
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return rows


def report(r: dict) -> list[str]:
    lines = ["Bus, cross-process (udp_multicast, private netns, realtime pacing)"]
    if r.get("skipped"):
        return lines + [f"  skipped: {r['skipped']}"]
    lines[0] += f", scenario {r['scenario']}"
    def f(v, digits=3):
        return "n/a" if v is None else f"{v:.{digits}f}"

    for name, c in r["configs"].items():
        if "error" in c:
            lines.append(f"  {name:14s} failed: {c['error']}")
            continue
        rx, jit, sc = c["rx_tx_ms"], c["jitter_ms"], c["service_cycle_us"]
        lines.append(f"  {name:14s} RX->TX median {f(rx['p50'])} p99 {f(rx['p99'])} max {f(rx['max'])} ms; "
                     f"period jitter median {f(jit['p50'])} p99 {f(jit['p99'])} max {f(jit['max'])} ms; "
                     f"{c['answered']}/{c['cycles']} answered; service cycle median {f(sc['p50'], 0)} "
                     f"p99 {f(sc['p99'], 0)} max {f(sc['max'], 0)} us (compute {f(c['compute_us']['p50'], 0)}); "
                     f"ECU peak RSS {f(c['ecu_peak_rss_mib'], 0)} MiB; load {c['load_average_after']}")
        stages = c.get("stages_us") or {}
        if stages:
            lines.append("      stages, median/p99 us: " + ", ".join(
                f"{n} {f(h['p50'], 0)}/{f(h['p99'], 0)}" for n, h in stages.items()))
    return lines


def main(argv: list[str] | None = None) -> int:
    return standalone_main(__doc__, run, report, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main))
