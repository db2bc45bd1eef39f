"""What torque does a healthy ALQT command?  The data behind ``[envelope]`` in config/ecu.toml.

    python -m antishuffle.apps.bench.command_envelope [--scenarios N] [--suite DIR ...]
        [--ecu-config FILE ...] [--json FILE] [--plot DIR] [--check]

Runs ALQT offline (``run_closed_loop``) over the ``paper`` scenario and a broad scenario set
-- N generated scenarios, and the tuning suites ``config/suites/*/`` when they exist (below:
vehicles from light to loaded and soft to stiff shafts, the ECU keeping its own model; tip-ins
from 40 to 115 Nm as steps, ramps and raised cosines; step and smooth tip-outs; every order
of the three roads and one road change in five inside a tip-in; a noise seed each) -- first
with the output envelope lifted, then with the envelope of each ECU config, and reports:

    lifted, per 20 ms cycle       |u| and |du|/dt: p50, p99, p99.9, max over every cycle
    candidates                    the share of lifted cycles a (max_abs, max_rate) pair leaves alone
    with the configured limits    cycles at a limit (the envelope changed them, closed loop)
    the paper run                 the share of each limit it uses (its peak over the limit)
    safe-state ramp-out           time from full scale (max_abs_nm) to 0
    a faulty controller           feedback sign flipped, paper: peak |u| without the envelope
                                  (the signal's full scale) and with it

``--check`` exits 1 unless every config keeps >= 99.9 % of the healthy cycles unclipped, its
ramp-out from full scale takes >= 100 ms, the paper run uses >= 60 % of both limits and the
faulty controller stays within max_abs_nm.  The README's "Output envelope" figures come from
``--json`` (docs/measured/command-envelope.json; the runs are deterministic: the README
figures' check re-runs it, docs/readme-figures.toml).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import itertools
import json
import multiprocessing
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")   # files only; set before pyplot is imported
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from antishuffle.apps.closed_loop import run_closed_loop  # noqa: E402
from antishuffle.bus import load_database  # noqa: E402
from antishuffle.bus.contract import COMPENSATION_MESSAGE  # noqa: E402
from antishuffle.config.loader import read_toml  # noqa: E402
from antishuffle.resources import config_file  # noqa: E402
from antishuffle.runtime import limit_blas_threads  # noqa: E402
from ecu.config import load_ecu_settings  # noqa: E402
from ecu.controller import AntiShuffleController  # noqa: E402
from ecu.envelope import MIN_RAMP_OUT_S, TorqueEnvelope  # noqa: E402
from plant_sim.scenario import load_scenario  # noqa: E402

UNCLIPPED_TARGET = 0.999       # share of cycles a healthy controller must leave untouched
PAPER_USE_TARGET = 0.6         # share of each limit the paper run must reach
LIFTED_NM = 1.0e6              # an envelope that never binds
AT_LIMIT_TOL_NM = 1e-9
CANDIDATE_ABS_NM = (35.0, 40.0, 45.0, 50.0, 60.0)
CANDIDATE_RATE_NM_S = (1500.0, 2000.0, 2500.0, 3000.0, 4000.0)

# -- the generated scenario set -------------------------------------------------------------

VEHICLES = {   # name -> changes to config/vehicle.toml (the plant's car; the ECU keeps its model)
    "base": {},
    "light": {"mass_kg": 1300.0},
    "loaded": {"mass_kg": 1750.0},
    "soft-shaft": {"shaft_stiffness_nm_rad": 3950.0},
    "stiff-shaft": {"shaft_stiffness_nm_rad": 5350.0},
    "low-damping": {"shaft_damping_nm_s_rad": 3.3},
}
ROADS = ("dry", "wet", "cobble")
TIP_IN_NM = (40.0, 115.0)      # the tip-ins' targets, drawn uniformly
TIP_IN_SHAPES = (("step", 0.0), ("ramp", 0.1), ("ramp", 0.25), ("raised_cosine", 0.15), ("raised_cosine", 0.3))
TIP_OUT_SHAPES = (("raised_cosine", 0.5), ("step", 0.0), ("ramp", 0.2))
SEGMENT_S = 10.0 / 3.0


def _event(kind: str, at_s: float, duration_s: float, to_nm: float) -> str:
    text = f'[[demand.events]]\nkind = "{kind}"\nat_s = {at_s:.3f}\nto_nm = {to_nm:.1f}\n'
    return text + (f"duration_s = {duration_s}\n" if kind != "step" else "")


def generate_scenarios(directory: Path, count: int, seed: int = 12) -> list[Path]:
    """``count`` scenario files in ``directory``: 10 s, three tip-ins each, drawn at random
    from the factors above (seeded: the same set on every run)."""
    directory.mkdir(parents=True, exist_ok=True)
    base = read_toml(config_file("vehicle.toml"))
    vehicles = {}
    for name, changes in VEHICLES.items():
        vehicles[name] = directory / f"vehicle-{name}.toml"
        vehicles[name].write_text("".join(f"{k} = {float(v)!r}\n" for k, v in {**base, **changes}.items()))
    rng = np.random.default_rng(seed)
    orders = list(itertools.permutations(ROADS)) + [(road,) * 3 for road in ROADS]
    paths = []
    for k in range(count):
        vehicle = list(VEHICLES)[rng.integers(len(VEHICLES))]
        order = orders[rng.integers(len(orders))]
        base_nm = float(rng.choice([10.0, 15.0, 25.0]))
        speed_m_s = float(rng.uniform(4.0, 8.0))
        roads, events = [], []
        for i, road in enumerate(order):
            start_s = i * SEGMENT_S
            # one road change in five inside the previous tip-in's hold, not at low torque
            from_s = 0.0 if i == 0 else (start_s - 1.4 if rng.random() < 0.2 else start_s)
            roads.append(f'[[road_sequence]]\nroad = "{road}"\nfrom_s = {from_s:.3f}\n')
            kind, duration_s = TIP_IN_SHAPES[rng.integers(len(TIP_IN_SHAPES))]
            events.append(_event(kind, start_s + 0.3, duration_s, float(rng.uniform(*TIP_IN_NM))))
            kind, duration_s = TIP_OUT_SHAPES[rng.integers(len(TIP_OUT_SHAPES))]
            events.append(_event(kind, start_s + 2.3, duration_s, base_nm))
        path = directory / f"broad-{k:03d}.toml"
        path.write_text(
            f'name = "broad-{k:03d}"\ndescription = "generated: {vehicle}, roads {"-".join(order)}, '
            f'base {base_nm:g} Nm"\nduration_s = 10.0\nplant_step_s = 0.0005\n'
            f"initial_speed_m_s = {speed_m_s:.3f}\ninitial_torque_nm = {base_nm}\n"
            f'vehicle_file = "{vehicles[vehicle].name}"\nroads_file = "{config_file("roads.toml")}"\n\n'
            + "\n".join(roads) + f"\n[demand]\ninitial_nm = {base_nm}\n\n" + "\n".join(events)
            + f"\n[noise]\nenabled = true\nseed = {k + 1}\n")
        paths.append(path)
    return paths


# -- the runs (in worker processes) ----------------------------------------------------------

class SignFlipped(AntiShuffleController):
    """ALQT with its feedback sign flipped: a plausible coding or wiring fault."""

    def _feedback_gain(self, ad, bd, regime):
        return -super()._feedback_gain(ad, bd, regime)


def _run(job: tuple[str, str, tuple[float, float] | None, bool]) -> np.ndarray:
    """The compensation of every cycle of one ALQT run (``faulty``: sign-flipped feedback,
    readable backend, whose gain the subclass can reach)."""
    scenario_path, ecu_config, envelope, faulty = job
    settings = load_ecu_settings(ecu_config)
    if envelope is not None:
        settings = dataclasses.replace(settings, envelope=settings.envelope.model_copy(
            update={"max_abs_nm": envelope[0], "max_rate_nm_s": envelope[1]}))
    scenario = load_scenario(scenario_path)
    if faulty:
        return run_closed_loop(scenario, settings, "alqt", backend="reference",
                               controller_type=SignFlipped).ecu_compensation_nm
    return run_closed_loop(scenario, settings, "alqt").ecu_compensation_nm


def run_all(jobs: list, workers: int | None) -> list[np.ndarray]:
    context = multiprocessing.get_context("spawn")   # nothing of this process (threads, BLAS state)
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                initializer=limit_blas_threads) as pool:
        return list(pool.map(_run, jobs, chunksize=4))


# -- figures ---------------------------------------------------------------------------------

def _changes(run: np.ndarray) -> np.ndarray:
    """|du| per cycle; the first cycle's from 0 (the ECU starts at 0 Nm)."""
    return np.abs(np.diff(run, prepend=0.0))


def distribution(runs: list[np.ndarray], dt_s: float) -> dict:
    """|u| [Nm] and |du|/dt [Nm/s] per cycle over every run."""
    u = np.abs(np.concatenate(runs))
    rate = np.concatenate([_changes(r) for r in runs]) / dt_s

    def stats(x: np.ndarray) -> dict:
        p50, p99, p999 = np.percentile(x, [50, 99, 99.9])
        return {"p50": float(p50), "p99": float(p99), "p99_9": float(p999), "max": float(x.max())}

    return {"cycles": int(u.size), "abs_nm": stats(u), "rate_nm_s": stats(rate)}


def clipped(runs: list[np.ndarray], max_abs_nm: float, max_rate_nm_s: float, dt_s: float) -> dict:
    """Cycles whose command sits at (or, lifted, beyond) a limit."""
    step = max_rate_nm_s * dt_s
    at_abs = at_rate = either = total = 0
    for r in runs:
        a = np.abs(r) >= max_abs_nm - AT_LIMIT_TOL_NM
        b = _changes(r) >= step - AT_LIMIT_TOL_NM
        at_abs, at_rate, either = at_abs + int(a.sum()), at_rate + int(b.sum()), either + int((a | b).sum())
        total += r.size
    return {"cycles": total, "at_abs_limit": at_abs, "at_rate_limit": at_rate, "clipped": either,
            "unclipped_share": 1.0 - either / total}


def plot(lifted: list[np.ndarray], limits: dict[str, dict], dt_s: float, out_dir: Path) -> Path:
    u = np.sort(np.abs(np.concatenate(lifted)))
    rate = np.sort(np.concatenate([_changes(r) for r in lifted]) / dt_s)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, x, label, key in ((axes[0], u, "|compensation| [Nm]", "max_abs_nm"),
                              (axes[1], rate, "|change per cycle| / 20 ms [Nm/s]", "max_rate_nm_s")):
        share_above = 1.0 - np.arange(1, x.size + 1) / x.size
        ax.semilogy(x, np.maximum(share_above, 1.0 / x.size), lw=1.5, label="ALQT, envelope lifted")
        ax.axhline(1.0 - UNCLIPPED_TARGET, color="0.5", ls=":", label="0.1 % of cycles")
        for (name, values), style in zip(limits.items(), ("--", "-.")):
            ax.axvline(values[key], color="C3", ls=style, label=f"{key} = {values[key]:g} ({name})")
        ax.set_xlabel(label)
        ax.set_ylabel("share of cycles above")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Commands of a healthy ALQT: {len(lifted)} runs, {u.size} cycles of 20 ms")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "envelope_distribution.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- main ------------------------------------------------------------------------------------

def default_configs() -> list[Path]:
    configs = [config_file("ecu.toml")]
    tuned = config_file("tuned", "ecu.toml")
    return configs + ([tuned] if tuned.exists() else [])


def default_suites() -> list[Path]:
    return sorted(p for p in config_file("suites").glob("*") if p.is_dir())


def full_scale_nm() -> float:
    """The largest torque ASC_TorqueComp can carry (the DBC range): full scale without the envelope."""
    signal = load_database().get_message_by_name(COMPENSATION_MESSAGE).get_signal_by_name("TorqueComp")
    return float(max(abs(signal.minimum), abs(signal.maximum)))


def study(configs: list[Path], scenarios: list[Path], workers: int | None, dt_s: float) -> dict:
    paper = str(config_file("scenarios", "paper.toml"))
    everything = [paper] + [str(p) for p in scenarios]
    lifted = (LIFTED_NM, LIFTED_NM / dt_s)
    full_scale = (full_scale_nm(), full_scale_nm() / dt_s)   # the signal saturates there anyway
    jobs, where = [], {}

    def add(name: str, new_jobs: list) -> None:
        where[name] = slice(len(jobs), len(jobs) + len(new_jobs))
        jobs.extend(new_jobs)

    for config in configs:
        add(f"{config}:lifted", [(s, str(config), lifted, False) for s in everything])
        add(f"{config}:configured", [(s, str(config), None, False) for s in everything])
        add(f"{config}:faulty-lifted", [(paper, str(config), full_scale, True)])
        add(f"{config}:faulty-configured", [(paper, str(config), None, True)])
    t0 = time.perf_counter()
    runs = run_all(jobs, workers)
    result = {"scenarios": len(everything), "runs": len(jobs), "wall_s": time.perf_counter() - t0,
              "full_scale_nm": full_scale[0], "configs": []}
    for config in configs:
        settings = load_ecu_settings(config)
        envelope = TorqueEnvelope.of(settings.envelope)
        healthy = runs[where[f"{config}:lifted"]]
        configured = runs[where[f"{config}:configured"]]
        paper_u = configured[0]
        paper_use = {"abs": float(np.abs(paper_u).max() / envelope.max_abs_nm),
                     "rate": float(_changes(paper_u).max() / (envelope.max_rate_nm_s * dt_s))}
        faulty = {}
        for kind in ("lifted", "configured"):
            u = np.abs(runs[where[f"{config}:faulty-{kind}"]][0])
            peak = float(u.max())
            faulty[kind] = {"peak_abs_nm": peak, "time_to_peak_s": float(np.argmax(u >= peak - 1e-9) * dt_s)}
        ramp_out_s = envelope.max_abs_nm / envelope.ramp_out_rate_nm_s
        with_limits = clipped(configured, envelope.max_abs_nm, envelope.max_rate_nm_s, dt_s)
        checks = {"unclipped": with_limits["unclipped_share"] >= UNCLIPPED_TARGET,
                  "ramp_out": ramp_out_s >= MIN_RAMP_OUT_S - 1e-12,
                  "paper_uses_limits": min(paper_use.values()) >= PAPER_USE_TARGET,
                  "faulty_held": faulty["configured"]["peak_abs_nm"] <= envelope.max_abs_nm + AT_LIMIT_TOL_NM}
        result["configs"].append({
            "name": _name(config), "max_abs_nm": envelope.max_abs_nm, "max_rate_nm_s": envelope.max_rate_nm_s,
            "max_step_nm": envelope.max_rate_nm_s * dt_s, "ramp_out_rate_nm_s": envelope.ramp_out_rate_nm_s,
            "ramp_out_from_full_scale_s": ramp_out_s,
            "lifted": distribution(healthy, dt_s),
            "lifted_beyond_limits": clipped(healthy, envelope.max_abs_nm, envelope.max_rate_nm_s, dt_s),
            "candidates": [{"pair": f"{a:g}/{r:g}", "max_abs_nm": a, "max_rate_nm_s": r,
                            "unclipped_share": clipped(healthy, a, r, dt_s)["unclipped_share"]}
                           for a in CANDIDATE_ABS_NM for r in CANDIDATE_RATE_NM_S],
            "with_limits": with_limits, "paper_share_of_limit": paper_use, "faulty": faulty, "checks": checks})
    result["_lifted_runs"] = {str(c): runs[where[f"{c}:lifted"]] for c in configs}   # for the plot, not saved
    return result


def _name(config: Path) -> str:
    """``config/ecu.toml`` for a shipped config, else the path as given."""
    shipped = config_file()
    path = Path(config).resolve()
    return f"config/{path.relative_to(shipped.resolve()).as_posix()}" if path.is_relative_to(shipped.resolve()) else str(config)


def report(result: dict) -> list[str]:
    lines = [f"ALQT over paper + {result['scenarios'] - 1} scenarios ({result['source']}): {result['runs']} runs in "
             f"{result['wall_s']:.0f} s"]
    for c in result["configs"]:
        name = c["name"]
        a, r = c["lifted"]["abs_nm"], c["lifted"]["rate_nm_s"]
        w, use, f = c["with_limits"], c["paper_share_of_limit"], c["faulty"]
        lines += [
            f"{name}: max_abs_nm {c['max_abs_nm']:g}, max_rate_nm_s {c['max_rate_nm_s']:g} "
            f"({c['max_step_nm']:g} Nm per cycle); safe ramp-out {c['ramp_out_rate_nm_s']:g} Nm/s, "
            f"{c['ramp_out_from_full_scale_s'] * 1e3:.0f} ms from full scale",
            f"  lifted, {c['lifted']['cycles']} cycles: |u| p50 {a['p50']:.1f} p99 {a['p99']:.1f} p99.9 "
            f"{a['p99_9']:.1f} max {a['max']:.1f} Nm; |du|/dt p50 {r['p50']:.0f} p99 {r['p99']:.0f} p99.9 "
            f"{r['p99_9']:.0f} max {r['max']:.0f} Nm/s",
            "  lifted cycles the limits would leave alone, by (max_abs_nm, max_rate_nm_s): " + ", ".join(
                f"({x['max_abs_nm']:g}, {x['max_rate_nm_s']:g}) {100 * x['unclipped_share']:.3f} %"
                for x in c["candidates"]),
            f"  with the limits: {w['clipped']} of {w['cycles']} cycles at a limit, "
            f"{100 * w['unclipped_share']:.3f} % unclipped (absolute {w['at_abs_limit']}, rate {w['at_rate_limit']})",
            f"  paper run: {100 * use['abs']:.0f} % of max_abs_nm, {100 * use['rate']:.0f} % of the rate limit",
            f"  faulty (feedback sign flipped), paper: without the envelope {f['lifted']['peak_abs_nm']:.0f} Nm "
            f"(full scale {result['full_scale_nm']:g}) after {f['lifted']['time_to_peak_s']:.2f} s; with it "
            f"{f['configured']['peak_abs_nm']:.1f} Nm",
            "  checks: " + ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in c["checks"].items())]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=120, help="how many scenarios to generate (default 120)")
    parser.add_argument("--suite", type=Path, action="append", default=None,
                        help="a directory of scenario files (default: config/suites/*/ when present)")
    parser.add_argument("--ecu-config", type=Path, action="append", default=None,
                        help="ECU config(s) (default: config/ecu.toml, and config/tuned/ecu.toml if present)")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--json", type=Path, default=None, metavar="FILE")
    parser.add_argument("--plot", type=Path, default=None, metavar="DIR")
    parser.add_argument("--check", action="store_true", help="exit 1 unless the acceptance of issue 12 holds")
    args = parser.parse_args(argv)
    limit_blas_threads()
    configs = args.ecu_config or default_configs()
    suites = args.suite if args.suite is not None else default_suites()
    dt_s = load_ecu_settings(configs[0]).period_s
    with tempfile.TemporaryDirectory(prefix="antishuffle-envelope-") as tmp:
        scenarios = generate_scenarios(Path(tmp), args.scenarios) + sorted(p for s in suites for p in s.glob("*.toml"))
        result = study(configs, scenarios, args.workers, dt_s)
    result["source"] = ", ".join([f"{args.scenarios} generated"] + [_name(s) for s in suites])
    lifted_runs = result.pop("_lifted_runs")
    lines = report(result)
    if args.plot:
        limits = {c["name"]: {"max_abs_nm": c["max_abs_nm"], "max_rate_nm_s": c["max_rate_nm_s"]}
                  for c in result["configs"]}
        lines.append(f"figure {plot(lifted_runs[str(configs[0])], limits, dt_s, args.plot)}")
    print("\n".join(lines))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    ok = all(all(c["checks"].values()) for c in result["configs"])
    return 0 if ok or not args.check else 1


if __name__ == "__main__":
    sys.exit(main())
