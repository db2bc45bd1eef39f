"""The machine's floor under the ECU's timing figures, measured in the same bench run.

    python -m antishuffle.apps.bench.floor [--quick] [--json FILE]

In a child process under SCHED_FIFO (chrt -f 50, as the ECU), 20 ms periods:

    sleep_late_us        how late a thread that sleeps to each deadline runs (the wake-up
                         latency every sleeping task pays: the ECU waiting for its trigger)
    poll_late_us         the same thread woken 0.5 ms early, polling the clock to the deadline
    gap_us               the longest stretch a thread polling the clock was not running
                         (interrupts, the hypervisor): nothing running here can be faster
    warm_step_us         the control step back to back (what the control-step figure measures)
    cold_step_us         the same step once per 20 ms period, sleeping in between: caches
                         cold, as in the ECU's cycle; ``cold_warm_ratio`` = their medians' ratio
"""

from __future__ import annotations

import json
import sys
import time

from antishuffle.apps.bench.common import fifo_child_json, load_average, percentiles, ratio, standalone_main
from antishuffle.apps.bench.control_step import _setup, record_paper_inputs
from antishuffle.command import run_cli
from ecu.controller import AntiShuffleController

PERIOD_S = 0.02
EARLY_S = 0.0005


def _late_us(periods: int, early_s: float) -> tuple[list[float], float]:
    clock = time.monotonic_ns
    late, gap = [], 0
    deadline = clock() + int(PERIOD_S * 1e9)
    for _ in range(periods):
        wait_s = (deadline - clock()) / 1e9 - early_s
        if wait_s > 0:
            time.sleep(wait_s)
        last = clock()
        while (now := clock()) < deadline:
            gap = max(gap, now - last)
            last = now
        late.append((clock() - deadline) / 1e3)
        deadline += int(PERIOD_S * 1e9)
    return late, gap / 1e3


def child(periods: int) -> None:
    """The SCHED_FIFO child: its figures as JSON on stdout."""
    sleep_late, _ = _late_us(periods, 0.0)
    poll_late, gap = _late_us(periods, EARLY_S)
    settings, scenario = _setup()
    inputs = record_paper_inputs(settings, scenario)
    ctrl = AntiShuffleController(settings, "alqt")
    clock = time.perf_counter_ns
    warm, cold = [], []
    for x in inputs[:periods]:
        t0 = clock()
        ctrl.step(x)
        warm.append((clock() - t0) / 1e3)
    ctrl = AntiShuffleController(settings, "alqt")
    for x in inputs[:periods]:
        time.sleep(PERIOD_S)
        t0 = clock()
        ctrl.step(x)
        cold.append((clock() - t0) / 1e3)
    print(json.dumps({"sleep_late_us": percentiles(sleep_late), "poll_late_us": percentiles(poll_late),
                      "gap_us": gap, "warm_step_us": percentiles(warm), "cold_step_us": percentiles(cold)}))


def run(quick: bool = False) -> dict:
    periods = 100 if quick else 300
    r = fifo_child_json(f"from antishuffle.apps.bench.floor import child; child({periods})")
    if "skipped" in r:
        return r
    r["cold_warm_ratio"] = ratio(r["cold_step_us"]["p50"], r["warm_step_us"]["p50"])
    r["periods"] = periods
    r["scheduling"] = "SCHED_FIFO 50"
    r["load_average_after"] = load_average()
    return r


def report(r: dict) -> list[str]:
    if r.get("skipped"):
        return ["Machine floor", f"  skipped: {r['skipped']}"]
    s, p, w, c = r["sleep_late_us"], r["poll_late_us"], r["warm_step_us"], r["cold_step_us"]
    return [f"Machine floor ({r['scheduling']}, {r['periods']} periods of 20 ms; load {r['load_average_after']})",
            f"  woken at the deadline: late median {s['p50']:.0f} us, p99 {s['p99']:.0f} us, max {s['max']:.0f} us; "
            f"woken 0.5 ms early and polling: median {p['p50']:.0f} us, p99 {p['p99']:.0f} us, max {p['max']:.0f} us; "
            f"longest stall while polling {r['gap_us']:.0f} us",
            f"  control step back to back median {w['p50']:.0f} us; once per period (cold caches) median "
            f"{c['p50']:.0f} us, p99 {c['p99']:.0f} us: x{r['cold_warm_ratio']:.1f}"]


def main(argv: list[str] | None = None) -> int:
    return standalone_main(__doc__, run, report, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main))
