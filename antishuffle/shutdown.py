"""Signals become a stop flag; the loop ends by itself and cleans up in ``finally``.

The service pattern (the ECU service and ``antishuffle telemetry`` follow it)::

    with stop_on_signals() as stop:                 # SIGTERM/INT/HUP/QUIT -> stop.set()
        session = open_session(config_path)
        try:
            with TelemetryPublisher(session) as telemetry:
                while not stop.is_set():
                    ...                             # one step, publish, sleep to the deadline
        finally:
            session.close()                         # runs on a signal, an error, or normal end

A handler that only sets a flag never interrupts the loop half-way (no half-written log
line, no frame sent twice); the loop must wait with a timeout (``stop.wait(dt)``,
``queue.get(timeout=...)``) so that it notices the flag within one period.

Work that cannot check a flag and has nothing to finish (``convert`` reading its input
before it writes a byte) runs under ``raise_on_signals`` instead: the signal raises
``StoppedBySignal`` there, and the command says it was stopped (exit 128 + the signal).
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

log = logging.getLogger(__name__)

# SIGHUP (the terminal went away, or a supervisor's reload) and SIGQUIT (Ctrl-\) would end
# the process at once by default: no ramp-out, no final frame, a log without its end.  Every
# service ends on each of them as on SIGTERM.
DEFAULT_STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT)


class StopFlag(threading.Event):
    """A ``threading.Event`` that also remembers which signal set it (``None`` if none did)."""

    def __init__(self) -> None:
        super().__init__()
        self.signal: signal.Signals | None = None


@contextmanager
def stop_on_signals(signals: tuple[signal.Signals, ...] = DEFAULT_STOP_SIGNALS) -> Iterator[StopFlag]:
    """Set the yielded flag on any of ``signals``; restore the previous handlers on exit.

    Signal handlers can only be installed from the main thread; elsewhere the flag is
    returned without handlers (and a debug message), so library code can still use it.
    """
    stop = StopFlag()

    def handler(signum: int, _frame: object) -> None:
        stop.signal = signal.Signals(signum)
        stop.set()

    with _handling(signals, handler):
        yield stop


class StoppedBySignal(BaseException):
    """A signal ended work that checks no flag (``raise_on_signals``).  Not an ``Exception``:
    a reader's ``except Exception`` (damage at this position) must not take it for one."""

    def __init__(self, sig: signal.Signals) -> None:
        super().__init__(f"stopped by {sig.name}")
        self.signal = sig


@contextmanager
def raise_on_signals(signals: tuple[signal.Signals, ...] = DEFAULT_STOP_SIGNALS) -> Iterator[None]:
    """Raise ``StoppedBySignal`` where the work is on any of ``signals``: for a step that
    cannot wait with a timeout (reading a whole log file) and has nothing to finish, so
    that the command says it was stopped instead of dying without a word."""

    def handler(signum: int, _frame: object) -> None:
        raise StoppedBySignal(signal.Signals(signum))

    with _handling(signals, handler):
        yield


@contextmanager
def _handling(signals: tuple[signal.Signals, ...], handler) -> Iterator[None]:
    """``handler`` for ``signals`` while inside (main thread only), the previous ones after."""
    previous: dict[signal.Signals, object] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in signals:
            previous[sig] = signal.signal(sig, handler)
    else:
        log.debug("signal handlers outside the main thread: none installed")
    try:
        yield
    finally:
        for sig, old in previous.items():
            # None: the old handler was not installed from Python; the default is the best guess.
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
