"""A publishing process stops on SIGTERM: stop flag, session closed in finally, exit 0."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from telemetry_helpers import connecting_session, wait_until

from antishuffle.telemetry.schema import validate_sample
from antishuffle.telemetry.subscriber import SampleQueue, subscribe

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parents[1]
SCRIPT = HERE / "publish_until_sigterm.py"


def test_publisher_process_closes_its_session_and_exits_0_on_sigterm(port):
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.Popen([sys.executable, str(SCRIPT), str(port)], cwd=REPO_ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watchdog = threading.Timer(9.0, proc.kill)  # a hung child must not hang the test run
    watchdog.start()
    try:
        assert proc.stdout.readline().strip() == "READY", proc.stderr.read()
        # The child really publishes: an independent session receives its samples.
        samples = SampleQueue()
        with connecting_session(port, "client-connect.json5") as session:
            subscriber = subscribe(session, "antishuffle/ecu/status", samples)
            sample = samples.get(3.0)
            subscriber.undeclare()
        assert sample is not None
        assert validate_sample(sample.key, sample.data) == []

        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=5.0)
        out, err = proc.communicate(timeout=2.0)
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0, err
    words = out.split()
    assert words[0] == "CLOSED" and int(words[1]) > 0
    assert words[2:] == ["SIGTERM", "closed=True"]


def test_the_stop_flag_pattern_also_works_without_a_signal():
    # stop_on_signals outside the main thread installs nothing but still yields a flag.
    from antishuffle.shutdown import stop_on_signals

    result = {}

    def worker() -> None:
        with stop_on_signals() as stop:
            result["handler_untouched"] = signal.getsignal(signal.SIGTERM) is before
            stop.set()
            result["set"] = stop.is_set()

    before = signal.getsignal(signal.SIGTERM)
    thread = threading.Thread(target=worker)
    thread.start()
    thread.join(2.0)
    assert result == {"handler_untouched": True, "set": True}
    assert wait_until(lambda: signal.getsignal(signal.SIGTERM) is before, 0.1)


def test_stop_on_signals_sets_the_flag_and_restores_the_handler():
    from antishuffle.shutdown import stop_on_signals

    before = signal.getsignal(signal.SIGTERM)
    with stop_on_signals() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(1.0)
        assert stop.signal is signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before
