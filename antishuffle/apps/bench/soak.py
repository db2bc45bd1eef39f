"""Soak: ECU and plant as two processes, realtime, for a long time; the scenario loops.

    scripts/in-private-netns python -m antishuffle.apps.bench.soak --duration 600 [--out DIR]

Runs the loopable ``soak`` scenario (12 s, the car returns to its initial speed) over
udp_multicast in a private network namespace, as many loops as fit in ``--duration``,
and reports: deadline misses (ECU overruns, plant periods that overran, and how late each
plant period ended: a stall while the plant waited slips its schedule too), RX->TX latency
p50/p99/max, ECU period jitter, the resident memory of both processes near the start and at
the end, frames sent/received in both directions, the answers that missed their period and
what the machine did meanwhile, the faults counted, and the machine with the load other
jobs put on it (load average, CPU pressure during the run).  A benchmark, not a unit test:
CI runs it for 2 minutes.

Verdict (``verdict``).  Functional, whatever the machine did: it exits 1 on an input frame
lost (the plant's count sent against the ECU's received), an ECU frame not sent, a plant
period whose trigger ran no ECU cycle, memory growth beyond ``--max-rss-growth-mb``, or an
exit code.  Timing: an ECU overrun fails; a plant period that overran (the plant's own work
past its deadline: the rig's, not the ECU's) and an answer that missed its period (the
plant's ``unanswered``: no ASC_TorqueComp within the period its trigger began) fail unless a
machine stall took what that period normally leaves over (the period less the answer's p99
latency, and for an overrun less the plant's work per period too, both of the same run); then
the soak passes with ``EXCUSED``, the count and the stalls, also in soak.json (``excused``).

The machine: a probe per CPU (pinned, SCHED_FIFO, one priority below the plant) wakes
every 5 ms, polls the clock for 0.25 ms and notes every stretch it did not run for more than
1 ms: the machine's own stalls (the hypervisor freezing that vCPU, other jobs' real-time
tasks, a pause of the whole VM), and the ECU's and the plant's own work on its CPU, told
apart by the CPU time the two used around the stall against the CPU time the probes lost
then, on this CPU and the others (``stall_probe.machine_stall``).  A stopped or busy ECU
is not a machine stall.

Outliers: the ECU counts its cycles and control steps beyond 2 ms and keeps its slowest
cycles with their thread CPU time.  A slow cycle whose CPU time is far below its wall time,
at a moment a probe stalled too, waited for the machine; ``outliers`` says which is which.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from antishuffle.bus import load_database, require_loopback_only_namespace
from antishuffle.bus.contract import control_period_s
from antishuffle.apps.bench.common import CpuPressure, children_cpu_s, load_average, machine
from antishuffle.apps.bench.stall_probe import (attribute_periods, explained, finish_probes, kept_stalls,
                                                stall_needed_s, start_probes)
from antishuffle.apps.crossprocess import _wait_ready, realtime_service_config
from antishuffle.command import run_cli
from antishuffle.memory import rss_kib
from antishuffle.resources import config_file
from plant_sim.scenario import load_scenario

SETTLE_S = 10.0   # the "start" memory is read after this much running (imports, JIT, caches)
OUTLIER_MS = 2.0
PROBE_SLACK_S = 120.0    # the probes stop with the plant; this bounds them if it hangs (its start-up)
def _children(pid: int) -> list[int]:
    """The children of ``pid`` (chrt execs the plant, so there are none today; kept exact)."""
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def rss_mb(pid: int) -> float | None:
    kib = rss_kib(pid)
    return None if kib is None else kib / 1024.0


def foreign_real_time(own: set[int]) -> list[dict]:
    """Processes under SCHED_FIFO/RR right now that are not ``own`` and not kernel threads:
    other jobs' real-time tasks, which stop a SCHED_FIFO task of the same or lower priority."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        pid = int(stat.parent.name)
        fields = text[text.rindex(")") + 2:].split()
        policy, priority = int(fields[38]), int(fields[37])   # stat fields 41 and 40
        if policy in (1, 2) and pid not in own and cmdline:
            # the program's name only: a committed soak names no path of this machine
            program = Path(cmdline.split(b"\0")[0].decode(errors="replace")).name
            found.append({"pid": pid, "priority": priority, "command": program})
    return found


def _probe_priority(ecu_priority: int) -> int:
    """The probes run below the plant (which runs at the ECU's): they measure the machine,
    not the two services (0: no real-time scheduling, as the services)."""
    return max(1, ecu_priority - 2) if shutil.which("chrt") and ecu_priority > 2 else 0


MISSED_ANSWER = ("answer missed its period", "answers missed their period")
OVERRAN_PERIOD = ("plant period overran", "plant periods overran")


def stall_verdict(what: tuple[str, str], missed: int, attributed: list[dict]) -> tuple[list[str], list[str]]:
    """(problems, excuses) of the periods that missed a deadline (``what``: the words for one
    and for many): all explained by a machine stall, an excuse that names the count and the
    stalls; any one not (or not recorded: beyond the plant's cap), a problem."""
    if missed == 0:
        return [], []
    count, stalls, named = explained(attributed)
    one, many = what
    if missed - count:
        return [f"{missed - count} of {missed} {many}, not explained by a machine stall"], []
    counted = f"1 {one}" if missed == 1 else f"{missed} {many}"
    return [], [f"{counted}, each during a machine stall ({stalls}: {named})"]


def outlier_verdict(ecu_stats: dict, probe: dict) -> dict:
    """Cycles and steps beyond OUTLIER_MS, and for each of the slowest cycles beyond it
    whether the ECU worked that long (its CPU time) or waited for the machine (a probe stall
    at the same moment, or CPU time below the limit)."""
    counts = ecu_stats.get("outliers", {})
    cycle = ecu_stats["service_cycle"]
    stalls = [s for s in probe["stalls"] if s["machine"]]
    slow = []
    for w in cycle.get("worst_cycles", []):
        if w["cycle_us"] <= OUTLIER_MS * 1e3:
            continue
        near = [s for s in stalls if s["start_s"] - 0.05 <= w["t_s"] <= s["start_s"] + s["length_ms"] / 1e3 + 0.05]
        own = w["cpu_us"] > OUTLIER_MS * 1e3
        slow.append({**w, "probe_stall_ms": max((s["length_ms"] for s in near), default=None),
                     "cause": "the ECU's own work" if own else "the machine (CPU time below the limit"
                     + (", the probe stalled too)" if near else ")")})
    own_work = [w for w in slow if w["cause"] == "the ECU's own work"]
    return {"limit_ms": OUTLIER_MS, "cycles_over": counts.get("cycles"), "steps_over": counts.get("steps"),
            "cycle_max_us": cycle["cycle_us"]["max"], "step_max_us": cycle["stages_us"]["step"]["max"],
            "slowest_over_limit": slow, "probe_periods": sum(probe["periods_by_cpu"].values()),
            # the machine's stalls; the ECU's and the plant's own work stalls the probe too
            "probe_stalls": {"count": len(stalls), "max_ms": max((s["length_ms"] for s in stalls), default=0.0),
                             "by_cpu": {cpu: sum(s["cpu"] == int(cpu) for s in stalls) for cpu in probe["periods_by_cpu"]},
                             "services_own_work": len(probe["stalls"]) - len(stalls)},
            "met": counts.get("cycles") == 0 and counts.get("steps") == 0,
            "own_work_over_limit": len(own_work)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="seconds (default 600)")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--max-rss-growth-mb", type=float, default=5.0)
    parser.add_argument("--realtime-priority", type=int, default=0,
                        help="run ECU and plant under SCHED_FIFO at this priority (0: normal scheduling)")
    args = parser.parse_args(argv)
    require_loopback_only_namespace()
    out = args.out or Path(tempfile.mkdtemp(prefix="soak-"))
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario("soak")
    loops = max(1, math.ceil(args.duration / scenario.duration_s))
    py = sys.executable
    ecu_config = config_file("services", "ecu-udp.toml")
    chrt: list[str] = []
    if args.realtime_priority > 0:
        ecu_config = realtime_service_config(ecu_config, args.realtime_priority, out)
        chrt = [shutil.which("chrt") or "chrt", "-f", str(args.realtime_priority)]
    host = machine()
    started_at = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    command = ("python -m antishuffle.apps.bench.soak --duration " + f"{args.duration:g}"
               + (f" --realtime-priority {args.realtime_priority}" if args.realtime_priority else ""))
    pressure = CpuPressure()
    ecu = subprocess.Popen([py, "-m", "ecu", "--config", str(ecu_config),
                            "--stats-json", str(out / "ecu-stats.json"), "--no-telemetry"],
                           stdout=subprocess.PIPE, text=True, bufsize=1)
    try:
        _wait_ready(ecu, 120.0)
        threading.Thread(target=lambda: [None for _ in ecu.stdout], daemon=True).start()  # keep the pipe drained
        children_before_s = children_cpu_s()   # the plant is the next child reaped
        plant = subprocess.Popen([*chrt, py, "-m", "plant_sim", "--config", str(config_file("services", "plant-udp.toml")),
                                  "--scenario", "soak", "--loops", str(loops), "--pacing", "realtime",
                                  "--stats-json", str(out / "plant-stats.json"), "--no-telemetry"],
                                 stdout=subprocess.DEVNULL)
        started = time.monotonic()
        pressure.start()
        probe_priority = _probe_priority(args.realtime_priority)
        probes = start_probes(out, {"ecu": ecu.pid, "plant": plant.pid}, loops * scenario.duration_s + PROBE_SLACK_S,
                              probe_priority)
        rss_start, rss_end = None, {}
        foreign_seconds, foreign_seen = 0, set()
        while plant.poll() is None:
            time.sleep(1.0)
            elapsed = time.monotonic() - started
            if rss_start is None and elapsed >= SETTLE_S:
                rss_start = {"ecu": rss_mb(ecu.pid), "plant": rss_mb(plant.pid)}
            if int(elapsed) % 10 == 0:
                print(f"soak: {elapsed:5.0f} / {loops * scenario.duration_s:.0f} s, ECU RSS {rss_mb(ecu.pid):.1f} MB",
                      file=sys.stderr, flush=True)
            others = foreign_real_time({ecu.pid, plant.pid, *(proc.pid for proc, _ in probes), *_children(plant.pid)})
            if others:
                foreign_seconds += 1
                foreign_seen.update((o["command"], o["priority"]) for o in others)
            if rss_start is not None:  # the last reading while both still run is the "end"
                now = {"ecu": rss_mb(ecu.pid), "plant": rss_mb(plant.pid)}
                rss_end = {k: v if v is not None else rss_end.get(k) for k, v in now.items()}
        plant_code = plant.wait()
        plant_cpu_s = children_cpu_s() - children_before_s
        pressure.stop()
        probe = finish_probes(probes)
    finally:
        ecu.send_signal(signal.SIGTERM)
        try:
            ecu.wait(timeout=30)
        except subprocess.TimeoutExpired:
            ecu.kill()
    ecu_stats = json.loads((out / "ecu-stats.json").read_text())
    plant_stats = json.loads((out / "plant-stats.json").read_text())
    cycles = plant_stats["cycles"]
    trigger_cycles = ecu_stats["cycles"] - ecu_stats["timer_cycles"]
    missed = cycles - (plant_stats["answered"] + plant_stats["answered_late"])
    period_s = control_period_s(load_database())   # the plant's, on the wall clock (time scale 1)
    # a stall explains a miss only if it took what the period normally leaves over: for a
    # plant period that overran, less the plant's own work too (its CPU time per period,
    # start-up included)
    plant_work_s = plant_cpu_s / cycles if cycles else 0.0
    answer_needed_s = stall_needed_s(period_s, plant_stats["answer_latency_us"])
    overran_needed_s = stall_needed_s(period_s, plant_stats["answer_latency_us"], plant_work_s)
    attributed = attribute_periods(plant_stats.get("unanswered_at_monotonic_s", []), period_s, probe["stalls"],
                                   answer_needed_s)
    overran = attribute_periods(plant_stats.get("late_at_monotonic_s", []), period_s, probe["stalls"],
                                overran_needed_s)
    for a in attributed + overran:
        a["after_start_s"] = a["at_s"] - started
    report = {
        "measured_at": started_at, "command": command,
        "duration_s": loops * scenario.duration_s, "loops": loops, "cycles": cycles,
        "realtime_priority": args.realtime_priority,
        # timing: an ECU overrun fails; a plant period that overran (the rig's own deadline, not
        # the ECU's) fails unless a machine stall took stall_needed_ms of it, as a missed answer
        "deadline_misses": {"ecu_overruns": ecu_stats["overruns"], "plant_overran_periods": plant_stats["late_cycles"],
                            "plant_overran_explained_by_machine_stall": explained(overran)[0],
                            "plant_work_per_period_ms": plant_work_s * 1e3,
                            "stall_needed_ms": overran_needed_s * 1e3,
                            "plant_overran_recorded": len(overran), "plant_overran": overran,
                            # the rig's schedule: how late each period ended, whatever held it
                            "plant_period_end_late_us": plant_stats["period_end_late_us"]},
        "rx_tx_latency_us": ecu_stats["rx_tx_latency_us"],
        "period_jitter_ms": ecu_stats["period_jitter_ms"],
        "rss_mb": {"start": rss_start, "end": rss_end},
        # counts sent against counts received: a difference is a frame lost
        "frames": {"plant_sent": plant_stats["frames_sent"], "ecu_received": ecu_stats["frames_received"],
                   "ecu_sent": ecu_stats["frames_sent"], "plant_received": plant_stats["frames_received"],
                   "inputs_lost": plant_stats["frames_sent"] - ecu_stats["frames_received"],
                   "ecu_transmit_errors": ecu_stats["tx_errors"]},
        # every plant period's trigger ran one ECU cycle (the ECU's timer cycles, before the
        # plant starts and after it stops, are not triggers)
        "triggers": {"plant_cycles": cycles, "ecu_trigger_cycles": trigger_cycles,
                     "not_run": cycles - trigger_cycles},
        # timing: when the answers came, against the plant's period (`answered`: in its first
        # half, `late`: after that but within it, `missed_period`: not within it)
        "answers": {"in_time": plant_stats["answered"], "late": plant_stats["answered_late"],
                    "missed_period": missed, "period_s": period_s,
                    "window": "the missed period itself, [sent, sent + period]: an answer counts until the period's end",
                    "explained_by_machine_stall": explained(attributed)[0],
                    # a stall explains a miss only if it overlapped this much of the period
                    "stall_needed_ms": answer_needed_s * 1e3,
                    "recorded": len(attributed), "missed": attributed},
        "probe": {"cpus": sorted(int(c) for c in probe["periods_by_cpu"]), "periods_by_cpu": probe["periods_by_cpu"],
                  "priority": probe_priority, **kept_stalls(probe["stalls"])},
        "faults": {"ecu_safe_cycles": ecu_stats["safe_cycles"], "ecu_timer_cycles": ecu_stats["timer_cycles"],
                   "plant_fallback_cycles": plant_stats["fallback_cycles"],
                   "plant_rejected_frames": plant_stats["rejected_frames"]},
        "exit_codes": {"ecu": ecu.returncode, "plant": plant_code},
        "machine": host, "load_average_end": load_average(), "cpu_pressure": pressure.share,
    }
    report["outliers"] = outlier_verdict(ecu_stats, probe)
    report["outliers"]["foreign_real_time"] = {
        "seconds_seen": foreign_seconds,
        "processes": sorted({f"{cmd} (priority {prio})" for cmd, prio in foreign_seen})}
    report["kernels_compiled_in_loop"] = ecu_stats.get("kernels_compiled_in_loop")
    report["ecu_loop"] = {k: ecu_stats.get(k) for k in ("gc_runs", "triggers_polled", "prewarm_skips")}
    growth = {k: (rss_end[k] - rss_start[k]) for k in ("ecu", "plant")
              if rss_start and rss_start.get(k) and rss_end.get(k)}
    report["rss_growth_mb"] = growth
    problems, excused = verdict(report, args.max_rss_growth_mb)
    report["problems"], report["excused"] = problems, excused
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    shown = {**report, "answers": {k: v for k, v in report["answers"].items() if k != "missed"},
             "deadline_misses": {k: v for k, v in report["deadline_misses"].items() if k != "plant_overran"},
             "probe": {**report["probe"], "stalls": len(report["probe"]["stalls"])}}   # (counted)
    print(json.dumps({k: v for k, v in shown.items() if k != "machine"}, indent=2))
    print("\n".join(stall_lines(report)))
    for line in excused:
        print("soak: EXCUSED: " + line)
    print("soak: " + ("PASS" if not problems else "FAIL: " + "; ".join(problems)))
    return 0 if not problems else 1


def verdict(report: dict, max_rss_growth_mb: float) -> tuple[list[str], list[str]]:
    """(problems, excuses).  Functional checks fail the soak whatever the machine did: a
    frame lost or not sent, a trigger the ECU ran no cycle for, memory growth, an exit code.
    Timing: an ECU overrun fails; a plant period that overran and an answer that missed its
    period fail unless a machine stall explains each (then they are excused, visibly, with
    the count and the stalls)."""
    problems = []
    growth = report["rss_growth_mb"]
    if any(g > max_rss_growth_mb for g in growth.values()):
        problems.append(f"memory grew by {growth} MB (bound {max_rss_growth_mb} MB)")
    frames = report["frames"]
    if frames["inputs_lost"]:
        problems.append(f"{frames['inputs_lost']} input frames lost (plant sent {frames['plant_sent']}, "
                        f"ECU received {frames['ecu_received']})")
    if frames["ecu_transmit_errors"]:
        problems.append(f"{frames['ecu_transmit_errors']} ECU frames not sent (transmit errors)")
    triggers = report["triggers"]
    if triggers["not_run"]:
        problems.append(f"the ECU ran {triggers['ecu_trigger_cycles']} trigger cycles for the plant's "
                        f"{triggers['plant_cycles']} periods")
    misses = report["deadline_misses"]
    if misses["ecu_overruns"]:
        problems.append(f"deadlines missed: {misses['ecu_overruns']} ECU overruns")
    answers = report["answers"]
    excused = []
    for what, missed, attributed in ((OVERRAN_PERIOD, misses["plant_overran_periods"], misses["plant_overran"]),
                                     (MISSED_ANSWER, answers["missed_period"], answers["missed"])):
        more_problems, more_excused = stall_verdict(what, missed, attributed)
        problems += more_problems
        excused += more_excused
    if any(code != 0 for code in report["exit_codes"].values()):
        problems.append(f"exit codes {report['exit_codes']}")
    return problems, excused


def _ms(value: float | None) -> str:
    return "not measured" if value is None else f"{value:.1f} ms"


def _services_cpu(stall: dict) -> str:
    by_service = stall.get("cpu_ms_by_service")
    if not by_service:
        return f"the ECU's and the plant's CPU time around it {_ms(stall['services_cpu_ms'])}"
    return "CPU time around it " + ", ".join(f"{name} {ms:.1f} ms" for name, ms in by_service.items())


def stall_lines(report: dict) -> list[str]:
    """The report's sections on the plant periods that overran and the answers that missed
    their period: each with its time and the machine stall that explains it, or none."""
    answers, misses = report["answers"], report["deadline_misses"]
    return (period_lines(f"plant periods overran: {misses['plant_overran_periods']} of {report['cycles']}",
                         misses["plant_overran_periods"], misses["plant_overran"])
            + period_lines(f"missed answers: {answers['missed_period']} of {report['cycles']} periods "
                           f"(window: {answers['window']})", answers["missed_period"], answers["missed"]))


def period_lines(title: str, count: int, attributed: list[dict]) -> list[str]:
    lines = [title]
    for a in attributed:
        s = a["stall"]
        own = a.get("own_work_stall")
        if s is None:
            needed_ms = a.get("needed_ms") or 0.0
            text = ("no machine stall " + (f"took {needed_ms:.1f} ms of it" if needed_ms > 0 else "overlaps it")
                    + ("" if own is None else
                    f" (the services' own work stalled cpu {own['cpu']} for {own['length_ms']:.1f} ms: "
                    f"{_services_cpu(own)})"))
        else:
            text = (f"probe stall on cpu {s['cpu']}, {s['length_ms']:.1f} ms, {a['overlap_ms']:.1f} ms of it in the "
                    f"period ({s['kind']}; {_services_cpu(s)}, the CPU's steal time {_ms(s.get('steal_ms'))})")
        lines.append(f"  period at {a['after_start_s']:8.3f} s: {text}")
    if len(attributed) < count:
        lines.append(f"  {count - len(attributed)} more not recorded (the plant's cap)")
    return lines


if __name__ == "__main__":
    sys.exit(run_cli(main))
