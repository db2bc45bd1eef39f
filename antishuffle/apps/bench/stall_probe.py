"""The machine-stall probe: one per CPU, and which stalls were the machine's, not the services'.

    python -m antishuffle.apps.bench.stall_probe DURATION_S OUT.json CPU ecu=PID,plant=PID

Pinned to ``CPU`` (a hypervisor stall freezes one vCPU, and only a probe on that CPU sees
it), the probe wakes every 5 ms and polls the clock for 0.25 ms; a stall is a stretch of more
than 1 ms it did not run: between two clock reads ("poll": exact), or a wake-up that late
("wake": it began at most a probe period before the deadline it was due at).  Run below the
ECU and the plant (SCHED_FIFO, by its caller), it is stalled by their own work too: with each
stall goes the CPU time the two used (all their threads, ``/proc/<pid>/task/*/schedstat``)
from the probe's last look before the stall to its first after it (a thread that ended
meanwhile: all of it), and the time the hypervisor took from the CPU meanwhile (``/proc/stat``
steal, 10 ms ticks).  It stops with the plant, or after ``DURATION_S``.

``machine_stall`` tells the machine's stalls from the services' own work;
``attribute_periods`` sets them beside the periods that missed their deadline.
"""

from __future__ import annotations

import bisect
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

PROBE_STALL_MS = 1.0     # a stretch the probe did not run, longer than this, is a stall
# It wakes this often and polls the clock for PROBE_POLL_MS.  Short, so that a probe is due
# within a few ms of any moment: a pause of the whole VM then shows on every CPU's probe for
# nearly its whole length (a sleeping probe sees only the part after its deadline), and a
# late wake-up's start is known to within this.
PROBE_PERIOD_S = 0.005
PROBE_POLL_MS = 0.25
OWN_WORK_KEPT_MS = 5.0   # a report keeps the services' own-work stalls from this long on


def services_cpu_ns(pids: dict[int, str]) -> dict[str, tuple[str, int]]:
    """{thread id: (service, CPU time ns)} of the watched processes; {} without schedstat."""
    times = {}
    for pid, name in pids.items():
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                    times[tid] = (name, int(f.read().split()[0]))
            except (OSError, ValueError, IndexError):
                pass
    return times


def used_ms(services: list[str], before: dict, after: dict, over_ns: int) -> dict[str, float] | None:
    """CPU time per service between two looks: a new thread counts whole, one that ended
    meanwhile (its share unseen) as if it ran all along; None if nothing could be read."""
    if not before and not after:
        return None
    used = dict.fromkeys(services, 0)
    for tid, (name, t) in after.items():
        used[name] += t - before.get(tid, (name, 0))[1]
    for tid, (name, _) in before.items():
        used[name] += over_ns if tid not in after else 0
    return {name: ns / 1e6 for name, ns in used.items()}


def steal_ms(cpu: int) -> float | None:
    """The time the hypervisor took from this vCPU since boot (``/proc/stat``)."""
    row = f"cpu{cpu} "
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith(row):
                    return int(line.split()[8]) * 1000 / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        pass
    return None


def probe(duration_s: float, cpu: int, pids: dict[int, str]) -> dict:
    """Watch ``cpu`` until the last of ``pids`` (the plant) exits or ``duration_s`` passes."""
    period_ns, window_ns, poll_ns = round(PROBE_PERIOD_S * 1e9), round(PROBE_STALL_MS * 1e6), round(PROBE_POLL_MS * 1e6)
    watched = f"/proc/{list(pids)[-1]}"
    os.sched_setaffinity(0, {cpu})
    clock = time.monotonic_ns
    end = clock() + int(duration_s * 1e9)
    stalls, periods, deadline = [], 0, clock() + period_ns
    looked, stolen = services_cpu_ns(pids), steal_ms(cpu)
    looked_ns = clock()
    while clock() < end and os.path.exists(watched):
        time.sleep(max(0.0, (deadline - clock()) / 1e9))
        woke = last = clock()
        due = max(deadline, looked_ns)   # the last look may have ended after the deadline: due at once
        found = [("wake", due, woke - due)] if woke - due > window_ns else []
        stop = woke + poll_ns
        while (now := clock()) < stop:
            if now - last > window_ns:
                found.append(("poll", last, now - last))
            last = now
        # the look at the services' CPU time and the steal, timed too: a stall while it reads
        times, steal = services_cpu_ns(pids), steal_ms(cpu)
        now = clock()
        if now - last > window_ns:
            found.append(("poll", last, now - last))
        used = used_ms(list(pids.values()), looked, times, now - looked_ns)
        for kind, start, length in found:
            stalls.append({"cpu": cpu, "kind": kind, "start_s": start / 1e9, "length_ms": length / 1e6,
                           "services_cpu_ms": None if used is None else sum(used.values()),
                           "cpu_ms_by_service": used, "services_cpu_over_ms": (now - looked_ns) / 1e6,
                           "steal_ms": None if steal is None or stolen is None else steal - stolen})
        looked_ns, looked, stolen = now, times, steal
        periods += 1
        deadline += period_ns
        if deadline < clock():       # more than a period behind (a stall, seen already): skip ahead
            deadline = clock() + period_ns
    return {"cpu": cpu, "periods": periods, "stalls": stalls}


def load_probes(paths: list[Path]) -> dict:
    """The per-CPU probes' files merged: the stalls of all CPUs in time order, each marked
    the machine's or not (``mark_machine_stalls``), and the periods each probe ran (a probe
    that wrote nothing counts 0: its CPU was not watched)."""
    periods, stalls = {}, []
    for path in paths:
        try:
            probe = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        periods[str(probe["cpu"])] = probe["periods"]
        stalls.extend(probe["stalls"])
    return {"periods_by_cpu": periods, "stalls": mark_machine_stalls(stalls)}


def machine_stall(stall: dict, stalls: list[dict] = ()) -> bool:
    """A probe stall the machine made: the ECU and the plant (which the probe runs below)
    used less CPU time around it than the CPUs were stalled, by more than PROBE_STALL_MS, so
    something else held them that long, or nothing did (the hypervisor).  Stalled: this
    stall, plus, per other CPU, the longest part of one of ``stalls`` that overlaps it (a
    whole-VM pause stalls every probe at once, and charges its time to whatever task was
    running, the ECU's spin included).  The time the hypervisor
    took from the CPU meanwhile (steal) is not theirs either.  Unknown CPU time (no
    schedstat) does not make it theirs."""
    used = stall.get("services_cpu_ms")
    if used is None:
        return True
    start, end = stall["start_s"], stall["start_s"] + stall["length_ms"] / 1e3
    others: dict[int, float] = {}
    for s in stalls:
        overlap_ms = (min(end, s["start_s"] + s["length_ms"] / 1e3) - max(start, s["start_s"])) * 1e3
        if s["cpu"] != stall["cpu"] and overlap_ms > 0.0:
            others[s["cpu"]] = max(others.get(s["cpu"], 0.0), overlap_ms)
    # the machine's part must itself be a stall: the kernel's own work for the services
    # (interrupts, switches) is charged to no thread, and must not make their work the machine's
    return stall["length_ms"] + sum(others.values()) - (used - (stall.get("steal_ms") or 0.0)) > PROBE_STALL_MS


def stall_interval_s(stall: dict) -> tuple[float, float]:
    """When the CPU was taken from the probe: a late wake-up began at most one probe period
    before the deadline it was due at; a stall between two clock reads is exact."""
    start = stall["start_s"] - (PROBE_PERIOD_S if stall["kind"] == "wake" else 0.0)
    return start, stall["start_s"] + stall["length_ms"] / 1e3


def stall_needed_s(period_s: float, answer_latency_us: dict, work_s: float = 0.0) -> float:
    """How much of a missed period a machine stall must take to explain the miss: the period
    less what it normally needs, measured in the same run, the answer's latency (the plant's
    p99, sent to received) and ``work_s`` (the plant's own work, for a period it overran).
    Nothing measured: the whole period."""
    p99_us = answer_latency_us.get("p99")
    return max(0.0, period_s - (0.0 if p99_us is None else p99_us / 1e6) - work_s)


def attribute_periods(periods_at_s: list[float], period_s: float, stalls: list[dict],
                      needed_s: float = 0.0) -> list[dict]:
    """Each period that missed its deadline (its start, monotonic s: an answer that did not
    come within it, or the plant's own work that overran it) with the machine stalls that
    overlap the window [start, start + period_s] for at least ``needed_s`` (the caller's
    derivation: how much of the period the machine must have taken for the miss, the
    period less what the service normally needs of it).  The longest such stall explains
    the miss, with its overlap (``overlap_ms``); a period with none is unexplained (the
    longest stall of the services' own work overlapping it, if any, is named beside it: it
    explains nothing).  ``stalls``: marked by ``mark_machine_stalls``."""
    by_start = sorted(((stall_interval_s(s), s) for s in stalls), key=lambda pair: pair[0][0])   # ((start, end), stall)
    starts = [start for (start, _), _ in by_start]
    reach_s = max((s["length_ms"] / 1e3 for s in stalls), default=0.0) + PROBE_PERIOD_S
    attributed = []
    for at_s in periods_at_s:
        near = by_start[bisect.bisect_left(starts, at_s - reach_s):bisect.bisect_right(starts, at_s + period_s)]
        overlaps = [(s, min(end, at_s + period_s) - max(start, at_s)) for (start, end), s in near]
        explained = max(((s, o) for s, o in overlaps if s["machine"] and o >= max(needed_s, 0.0)),
                        key=lambda so: so[0]["length_ms"], default=None)
        own = max((s for s, o in overlaps if not s["machine"] and o >= 0.0), key=lambda s: s["length_ms"], default=None)
        attributed.append({"at_s": at_s, "stall": None if explained is None else explained[0],
                           "overlap_ms": None if explained is None else explained[1] * 1e3,
                           "needed_ms": needed_s * 1e3, "own_work_stall": own})
    return attributed


def explained(attributed: list[dict]) -> tuple[int, int, str]:
    """Of ``attribute_periods``' answer: how many periods a machine stall explains, how many
    distinct stalls explain them, and those named once each ("cpu 0 44.9 ms, ...")."""
    stalls = [a["stall"] for a in attributed if a["stall"] is not None]
    distinct = {(s["cpu"], s["start_s"]): s for s in stalls}
    return len(stalls), len(distinct), ", ".join(f"cpu {s['cpu']} {s['length_ms']:.1f} ms" for s in distinct.values())


def mark_machine_stalls(stalls: list[dict]) -> list[dict]:
    """``stalls`` in time order, each marked ``"machine"``: ``machine_stall`` of it against
    the others at the same time (found by bisection: a long soak's probes note thousands).
    Marked once, in place: the verdicts read the mark, and soak.json shows it."""
    stalls = sorted(stalls, key=lambda s: s["start_s"])
    starts = [s["start_s"] for s in stalls]
    reach_s = max((s["length_ms"] / 1e3 for s in stalls), default=0.0)
    for s in stalls:
        s["machine"] = machine_stall(s, stalls[bisect.bisect_left(starts, s["start_s"] - reach_s):
                                              bisect.bisect_right(starts, s["start_s"] + s["length_ms"] / 1e3)])
    return stalls


def kept_stalls(stalls: list[dict]) -> dict:
    """What soak.json keeps of the probes' (marked) stalls: every machine stall, the services' own
    work from OWN_WORK_KEPT_MS on, and how many shorter ones (probe-cpu*.json has them all:
    the ECU and the plant wake the probe on their CPU a millisecond late, hundreds of times)."""
    kept = [s for s in stalls if s["machine"] or s["length_ms"] >= OWN_WORK_KEPT_MS]
    return {"stalls": kept, "own_work_shorter_not_kept": len(stalls) - len(kept)}


def start_probes(out_dir: Path, services: dict[str, int], duration_s: float,
                 priority: int) -> list[tuple[subprocess.Popen, Path]]:
    """One probe per CPU this process may run on, under SCHED_FIFO ``priority`` (chrt; 0:
    normal scheduling), watching ``services`` ({name: pid}: they stop when the last exits, or
    after ``duration_s``); each writes ``out_dir/probe-cpu<N>.json``."""
    chrt = shutil.which("chrt")
    prefix = [chrt, "-f", str(priority)] if chrt and priority > 0 else []
    watched = ",".join(f"{name}={pid}" for name, pid in services.items())
    probes = []
    for cpu in sorted(os.sched_getaffinity(0)):
        path = out_dir / f"probe-cpu{cpu}.json"
        probes.append((subprocess.Popen([*prefix, sys.executable, "-m", "antishuffle.apps.bench.stall_probe",
                                         f"{duration_s:g}", str(path), str(cpu), watched]), path))
    return probes


def finish_probes(probes: list[tuple[subprocess.Popen, Path]], timeout_s: float = 60.0) -> dict:
    """Wait for the probes (their watched process has exited) and merge their files."""
    for proc, _ in probes:
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return load_probes([path for _, path in probes])


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 4:
        print("usage: python -m antishuffle.apps.bench.stall_probe DURATION_S OUT.json CPU ecu=PID,plant=PID",
              file=sys.stderr)
        return 2
    duration_s, out, cpu = float(args[0]), Path(args[1]), int(args[2])
    pids = {int(pid): name for name, pid in (item.split("=") for item in args[3].split(","))}
    out.write_text(json.dumps(probe(duration_s, cpu, pids)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
