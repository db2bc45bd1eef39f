"""``antishuffle tune``: search the ECU's tuning on a scenario suite (Optuna on Dask).

    antishuffle tune --suite train --trials 200 --out DIR [--scheduler tcp://HOST:8786]
                     [--storage URL] [--resume] [--seeds 2] [--test-suite test]

Every trial is a complete ECU configuration (tune_space.py: per-regime F, Q, R on log
scales, the road model each regime linearizes around, the thresholds, hysteresis, dwell, the
RLS forgetting, the friction filter, the mass estimate), run closed loop (ALQT) on every
scenario of the suite with ``--seeds`` noise seeds on the Dask engine; scoring.py turns the
runs into two objectives (damping against no control, torque use) and three constraints
(speed tracking, switch accuracy, no road worse than no control).  The sampler is Optuna's
multivariate TPE with those constraints; by default (``--objectives scalar``) it minimizes one
number, the damping plus penalties for violated constraints plus 0.01 per Nm of torque use
(measured on the train suite: the two-objective search, ``--objectives pareto``, ended 200
trials at a damping of 0.81 against 0.6 for the scalar one); the report shows the Pareto
front of damping and torque use over all trials either way.  Several trials are in flight
at once (``--parallel``) so that every worker has work.  The first trial is the base configuration itself (Table I for
config/ecu.toml).

The study lives in its storage: by default a journal file ``DIR/study.journal``; ``--storage``
takes an SQLite or PostgreSQL URL (``postgresql+psycopg://user@host/db``) for several tuners
on several machines at once (an RDB storage keeps heartbeats: a trial whose tuner died is
failed and re-run by the next tuner that asks).  ``--resume`` continues a study: what finished
stays, a trial that was running when its tuner was killed is re-run with the same parameters,
and ``--trials`` counts finished trials, so a resumed tune ends with exactly that many.

At the end: ``DIR/ecu-tuned.toml`` (a complete ECU configuration: ``simulate``/``demo
--ecu-config`` and the ECU service load it), ``DIR/report.json`` and the figures (tune_report.py),
which compare the tuned set with the base set and with no control on the suite and on the
held-out ``--test-suite`` (never run during the search) and on ``paper``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import signal
import socket
import sys
import time
import warnings
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

import optuna
from distributed import wait
from optuna.exceptions import ExperimentalWarning
from optuna.storages import (JournalStorage, RDBStorage, RetryHeartbeatStaleTrialCallback,
                             fail_stale_trials)
from optuna.storages.journal import JournalFileBackend
from optuna.trial import TrialState
from tqdm import tqdm

from antishuffle.apps import scoring
from antishuffle.apps.engine import Engine, EngineError, Job
from antishuffle.apps.suites import load_suite
from antishuffle.apps.tune_space import SearchSpace
from antishuffle.errors import ConfigError
from antishuffle.resources import config_file
from plant_sim.scenario import load_scenario

STUDY_ATTR = "antishuffle"
# scalar objective: a 10 Nm RMS compensation weighs as much as 0.1 of the damping ratio
TORQUE_WEIGHT_PER_NM = 0.01
DEFAULT_SEEDS = 2     # noise seeds per scenario and trial
INVALID_ATTR = "invalid"      # a point that is no valid ECU configuration: the reason
INVALID_VALUE = 100.0
OWNER_ATTR = "owner"
HEARTBEAT_S = 20
GRACE_S = 60


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", default="train", help="scenario suite to tune on (name in config/suites or a path; default train)")
    parser.add_argument("--trials", type=int, default=200, help="finished trials the study should have (default 200)")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (study, tuned config, report)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786 (default: a local cluster)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes of the local cluster (default: CPUs)")
    parser.add_argument("--storage", default=None, metavar="URL",
                        help="Optuna storage: a .journal file, sqlite:///FILE or postgresql+psycopg://... "
                             "(default: DIR/study.journal)")
    parser.add_argument("--study", default="antishuffle", help="study name in the storage (default antishuffle)")
    parser.add_argument("--resume", action="store_true", help="continue the study in the storage")
    parser.add_argument("--seeds", type=int, default=DEFAULT_SEEDS,
                        help=f"noise seeds per scenario and trial (default {DEFAULT_SEEDS})")
    parser.add_argument("--parallel", type=int, default=None, help="trials in flight (default: 2 x workers)")
    parser.add_argument("--chunk", type=int, default=2, help="runs per Dask task (default 2)")
    parser.add_argument("--objectives", choices=("scalar", "pareto"), default="scalar",
                        help="scalar (default): minimize the penalized damping plus 0.01 per Nm of torque use; "
                             "pareto: damping and torque use as two objectives (multi-objective TPE)")
    parser.add_argument("--sampler-seed", type=int, default=13)
    parser.add_argument("--ecu-config", type=Path, default=None, help="base ECU config (default: config/ecu.toml)")
    parser.add_argument("--test-suite", default="test", help="held-out suite for the report (default test)")
    parser.add_argument("--report-seeds", type=int, default=5, help="noise seeds in the final report (default 5)")
    parser.add_argument("--no-report", action="store_true", help="skip the final evaluation, report and figures")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:

    if args.trials < 1 or args.seeds < 1:
        print("error: --trials and --seeds must be at least 1", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    stop = _StopOnSignal()
    try:
        tuner = Tuner(args)
        with Engine(args.scheduler, args.workers, chunk=args.chunk) as engine:
            print(f"engine: {engine.worker_count()} workers at {engine.address} "
                  f"(start-up {engine.start_up_s:.1f} s)", flush=True)
            tuner.optimize(engine, stop)
            stop.restore()           # from here on (the report) a signal ends the run as usual
            if stop.fired:
                print(f"interrupted: {tuner.finished()} of {args.trials} trials finished; "
                      f"continue with --resume", file=sys.stderr)
                return 130
            best = tuner.write_best()
            if not args.no_report:
                # the report (and matplotlib) only at the end of a tune
                from antishuffle.apps.tune_report import write_report

                for path in write_report(tuner, engine, best):
                    print(f"wrote {path}")
    except EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except TuneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        stop.restore()
    return 0


class TuneError(ValueError):
    """A study that cannot be started or continued as asked; the message says why and what to do."""


class _StopOnSignal:
    """SIGINT / SIGTERM end the tune between two results: the trials in flight go back to
    the study's queue, so ``--resume`` runs them again."""

    def __init__(self) -> None:
        self.fired = False
        self._old = {sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum, frame) -> None:
        self.fired = True

    def restore(self) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def mask_url(url: str) -> str:
    """A storage URL without its password (what reports and messages show)."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = f"{parts.username}:***@{parts.hostname}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit(parts._replace(netloc=netloc))


def open_storage(url: str | None, out_dir: Path):
    """(Optuna storage, its description) for ``--storage``."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if url is None or url.endswith(".journal") or url.startswith("journal:"):
        path = out_dir / "study.journal" if url is None else Path(url.removeprefix("journal:"))
        return JournalStorage(JournalFileBackend(str(path))), str(path)
    if "://" not in url:
        raise TuneError(f"--storage {url!r}: expected a .journal file, sqlite:///FILE or postgresql+psycopg://...")
    if url.startswith("postgresql+psycopg:") and importlib.util.find_spec("psycopg") is None:
        # SQLAlchemy loads the driver by the URL's name; without it, say which extra installs it
        raise TuneError(f"--storage {mask_url(url)}: the PostgreSQL driver psycopg is not installed "
                        f"(pip install -e '.[postgres]')")
    try:
        storage = RDBStorage(url, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S,
                             heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=3),
                             engine_kwargs={"pool_pre_ping": True})
    except Exception as exc:   # sqlalchemy's errors: a missing driver, a refused connection
        raise TuneError(f"--storage {mask_url(url)}: {type(exc).__name__}: {str(exc).splitlines()[0]}") from None
    return storage, mask_url(url)


class Tuner:
    """One tuning run: the study, the suite's jobs, the loop that keeps the workers busy."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.base_path = args.ecu_config or config_file("ecu.toml")
        self.space = SearchSpace(self.base_path)
        self.suite = load_suite(args.suite)
        self.scenarios = [load_scenario(p) for p in self.suite.scenario_paths()]
        self.seeds = list(range(args.seeds))
        self.storage, self.storage_text = open_storage(args.storage, args.out)
        self.owner = f"{socket.gethostname()}:{os.getpid()}"
        identity = {"suite": self.suite.config.name, "suite_seed": self.suite.config.seed,
                    "scenarios": len(self.scenarios), "seeds": args.seeds,
                    "base": str(Path(self.base_path).name), "params": [p.name for p in self.space.params],
                    "objectives": args.objectives}
        sampler = optuna.samplers.TPESampler(seed=args.sampler_seed, multivariate=True, constant_liar=True,
                                             n_startup_trials=min(20, max(5, args.trials // 5)))
        names = optuna.get_all_study_names(self.storage)
        if args.study in names and not args.resume:
            study = optuna.load_study(study_name=args.study, storage=self.storage)
            raise TuneError(f"{self.storage_text} already holds study '{args.study}' with {len(study.trials)} "
                            f"trials: pass --resume to continue it, or another --out / --study")
        if args.resume and args.study not in names:
            raise TuneError(f"--resume: no study '{args.study}' in {self.storage_text} (start one without --resume)")
        self.study = optuna.create_study(study_name=args.study, storage=self.storage, sampler=sampler,
                                         directions=["minimize"] * (2 if args.objectives == "pareto" else 1),
                                         load_if_exists=args.resume)
        if args.resume:
            stored = self.study.user_attrs.get(STUDY_ATTR)
            if stored != identity:
                diff = sorted(k for k in identity if (stored or {}).get(k) != identity[k])
                raise TuneError(f"--resume: the study in {self.storage_text} was made with other "
                                f"{', '.join(diff)}; use the same --suite/--seeds/--ecu-config or a new --out")
            self.requeue_dead_trials()
        else:
            self.study.set_user_attr(STUDY_ATTR, identity)
            self.study.enqueue_trial(self.space.base_point())
        self.wall_s = 0.0
        self.simulated_s = 0.0
        self.load_range: tuple[float, float] | None = None   # 1-min load average seen while it ran
        self.baseline = None

    # -- study bookkeeping ----------------------------------------------------------------------
    def finished(self) -> int:
        return len(self.evaluated())

    def evaluated(self) -> list:
        """The finished trials that ran (not the points rejected as invalid configurations)."""
        return [t for t in self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                if INVALID_ATTR not in t.user_attrs]

    def requeue_dead_trials(self) -> int:
        """Trials left RUNNING by a tuner of this machine that no longer runs: failed, and their
        parameters queued again (RDB storages also do this by heartbeat, on any machine)."""
        host = socket.gethostname()
        n = 0
        for trial in self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            owner = trial.user_attrs.get(OWNER_ATTR, "")
            owner_host, _, pid = owner.rpartition(":")
            if owner_host == host and pid.isdigit() and not _alive(int(pid)):
                self.study._storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
                self.study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
                n += 1
        if n:
            print(f"resume: {n} trial(s) interrupted by the last run are queued again", flush=True)
        return n

    def jobs(self, key: str, controller: str = "alqt", scenarios=None, seeds=None):
        return [Job(sc, key, controller, sc.noise.seed + 1000 * j)
                for sc in (scenarios or self.scenarios) for j in (seeds if seeds is not None else self.seeds)]

    # -- the loop -------------------------------------------------------------------------------
    def optimize(self, engine, stop) -> None:
        t0 = time.perf_counter()
        engine.put_settings("base", self.space.base)
        self.baseline, stats = engine.run(self.jobs("base", "none"))
        self.simulated_s += stats.simulated_s
        parallel = self.args.parallel or max(2, 2 * engine.worker_count())
        target = self.args.trials
        pending: dict[int, tuple] = {}
        last_beat = time.monotonic()
        storage = self.study._storage
        with tqdm(total=target, initial=min(self.finished(), target), unit="trial", desc="tune",
                  file=sys.stderr, disable=self.args.no_progress or None, dynamic_ncols=True) as bar:
            while not stop.fired:
                load = os.getloadavg()[0]
                self.load_range = (min(load, self.load_range[0]), max(load, self.load_range[1])) \
                    if self.load_range else (load, load)
                done = self.finished()
                bar.n = min(done, target)
                bar.refresh()
                if done + len(pending) < target and len(pending) < parallel:
                    self._start_trial(engine, pending)
                    continue
                if not pending:
                    if done >= target:
                        break
                    time.sleep(1.0)    # other tuners hold the remaining trials
                    continue
                futures = [f for _, fs, _ in pending.values() for f in fs]
                try:
                    wait(futures, timeout=HEARTBEAT_S / 2, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    pass           # nothing finished yet: beat the heartbeats, look again
                for number in [n for n, (_, fs, _) in pending.items() if all(f.done() for f in fs)]:
                    trial, fs, key = pending.pop(number)
                    results = engine.gather(fs)
                    engine.forget_settings(key)
                    self.simulated_s += sum(r.simulated_s for r in results)
                    figs = scoring.figures(results, self.baseline)
                    damping, torque = scoring.objectives(figs, scoring.compensation_rms_nm(results))
                    cons = scoring.constraints(figs)
                    penalized = scoring.penalized(damping, cons)
                    values = ((penalized, torque) if self.args.objectives == "pareto"
                              else (penalized + TORQUE_WEIGHT_PER_NM * torque,))
                    trial.set_user_attr("damping", damping)
                    trial.set_user_attr("torque_rms_nm", torque)
                    trial.set_user_attr("constraints", [cons[c] for c in scoring.CONSTRAINTS])
                    for name in scoring.CONSTRAINTS:
                        trial.set_constraint(name, cons[name])   # what the sampler reads
                    trial.set_user_attr("figures", scoring.figures_json(figs))
                    trial.set_user_attr("delays_s", [c.delay_s for r in results for c in r.changes])
                    if all(math.isfinite(v) for v in values):
                        self.study.tell(trial, list(values))
                    else:
                        self.study.tell(trial, state=TrialState.FAIL)
                    best = self.best_trial()
                    if best is not None:
                        bar.set_postfix_str(f"best damping {_damping(best):.3f} (trial {best.number}"
                                            + ("" if _feasible(best) else ", misses a constraint") + ")")
                if time.monotonic() - last_beat > HEARTBEAT_S / 2 and hasattr(storage, "record_heartbeat"):
                    for trial, _, _ in pending.values():
                        storage.record_heartbeat(trial._trial_id)
                    last_beat = time.monotonic()
            if stop.fired:
                for trial, fs, key in pending.values():
                    engine.client.cancel(fs)
                    self.study.tell(trial, state=TrialState.FAIL)
                    self.study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
        self.wall_s += time.perf_counter() - t0

    def _start_trial(self, engine, pending: dict) -> None:
        with warnings.catch_warnings():
            # ask/tell with heartbeats: this loop beats them itself (optimize() would, in a thread)
            warnings.filterwarnings("ignore", message="Heartbeat of storage")
            warnings.filterwarnings("ignore", category=ExperimentalWarning)
            if hasattr(self.study._storage, "record_heartbeat"):
                fail_stale_trials(self.study)
            trial = self.study.ask()
        trial.set_user_attr(OWNER_ATTR, self.owner)
        if hasattr(self.study._storage, "record_heartbeat"):
            self.study._storage.record_heartbeat(trial._trial_id)
        point = self.space.suggest(trial)
        try:
            settings = self.space.settings(point)
        except ConfigError as exc:
            # e.g. road models out of the thresholds' order (ecu/config.py refuses those): told
            # as a very bad, infeasible point so that the sampler learns to avoid it; it costs
            # no run and does not count as a finished trial
            trial.set_user_attr(INVALID_ATTR, exc.reason)
            for name in scoring.CONSTRAINTS:
                trial.set_constraint(name, INVALID_VALUE)
            self.study.tell(trial, [INVALID_VALUE] * len(self.study.directions))
            return
        key = f"trial-{trial.number}"
        engine.put_settings(key, settings)
        pending[trial.number] = (trial, engine.submit(self.jobs(key)), key)

    # -- the result -----------------------------------------------------------------------------
    def best_trial(self):
        """The finished trial the tune ships: the lowest damping objective among the trials
        that meet every constraint (torque use breaks ties within 1 %); if none does, the one
        that misses them by the least."""
        trials = self.evaluated()
        if not trials:
            return None
        feasible = [t for t in trials if _feasible(t)]
        if feasible:
            lowest = min(_damping(t) for t in feasible)
            near = [t for t in feasible if _damping(t) <= lowest * 1.01]
            return min(near, key=lambda t: (_torque(t), t.number))
        return min(trials, key=lambda t: (t.values[0], t.number))     # the least penalized

    def write_best(self):
        best = self.best_trial()
        if best is None:
            raise TuneError("the study has no finished trial")
        cons = dict(zip(_constraint_names(), best.user_attrs["constraints"]))
        feasible = _feasible(best)
        header = (f"ECU configuration tuned by `antishuffle tune` (trial {best.number} of study "
                  f"'{self.args.study}', suite {self.suite.config.name}, {self.args.seeds} noise seed(s)).\n"
                  f"Objectives: damping {_damping(best):.4f} (mean ratio against no control), "
                  f"torque use {_torque(best):.2f} Nm RMS.\n"
                  f"Constraints (<= 0 met): " + ", ".join(f"{k} {v:+.4f}" for k, v in cons.items())
                  + ("" if feasible else "\nNOT every constraint is met: see report.json"))
        path = self.space.write(dict(best.params), self.args.out / "ecu-tuned.toml", header)
        print(f"best trial {best.number}: damping {_damping(best):.4f}, torque {_torque(best):.2f} Nm, "
              + ", ".join(f"{k} {v:+.4f}" for k, v in cons.items()) + f"; wrote {path}", flush=True)
        return best


def _damping(trial) -> float:
    return trial.user_attrs.get("damping", trial.values[0])


def _torque(trial) -> float:
    return trial.user_attrs.get("torque_rms_nm", trial.values[-1])


def _feasible(trial) -> bool:
    return max(trial.user_attrs.get("constraints", [math.inf])) <= 0.0


def _constraint_names():
    return scoring.CONSTRAINTS


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
