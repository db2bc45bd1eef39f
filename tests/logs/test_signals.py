"""A signal during ``convert`` or ``replay`` ends it early with its outputs holding what was
done, closed and readable, and one line saying they are partial (exit 128 + the signal); one
while ``convert`` still reads its input writes nothing and says so."""

from __future__ import annotations

import csv
import json
import signal

import pytest
from logs_helpers import GOLDEN_LOG, write_log

import antishuffle.apps.convert as convert_module
import antishuffle.apps.replay as replay_module
import antishuffle.timing.loading as loading
from antishuffle.apps.cli import main as cli_main
from antishuffle.bus import load_database
from antishuffle.timing import load_log

FRAMES_BEFORE_THE_SIGNAL = 90


def test_sigterm_during_convert_leaves_a_finalized_partial_out(tmp_path, capsys, monkeypatch):
    real_writer = convert_module.log_writer

    def writer_that_signals(*args, **kwargs):
        writer = real_writer(*args, **kwargs)
        write = writer.on_message_received
        written = 0

        def on_message_received(msg):
            nonlocal written
            write(msg)
            written += 1
            if written == FRAMES_BEFORE_THE_SIGNAL:
                signal.raise_signal(signal.SIGTERM)   # handled before raise_signal returns

        writer.on_message_received = on_message_received
        return writer

    monkeypatch.setattr(convert_module, "log_writer", writer_that_signals)
    out = tmp_path / "out.blf"
    assert cli_main(["convert", str(GOLDEN_LOG), str(out)]) == 128 + signal.SIGTERM
    total = len(load_log(GOLDEN_LOG))
    assert capsys.readouterr().err.strip() == (f"antishuffle convert: stopped by SIGTERM: {out} is partial, "
                                               f"{FRAMES_BEFORE_THE_SIGNAL} of {total} frames written "
                                               "(closed, readable)")
    # load_log raises on a BLF whose header was never finalized
    assert len(load_log(out)) == FRAMES_BEFORE_THE_SIGNAL


LINES_BEFORE_THE_SIGNAL = 100


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_convert_reads_its_input_writes_nothing_and_says_so(tmp_path, capsys, monkeypatch, sig):
    # was: SIGTERM's default while IN was read: the process ended without a word
    asc = write_log(tmp_path / "in.asc", load_log(GOLDEN_LOG).messages)
    real_next = loading._CountingLines.__next__

    def next_that_signals(self):
        line = real_next(self)
        if self.line == LINES_BEFORE_THE_SIGNAL:
            signal.raise_signal(sig)                  # handled before raise_signal returns
        return line

    monkeypatch.setattr(loading._CountingLines, "__next__", next_that_signals)
    unhandled = []           # stands in for the default (which would end pytest) where convert set none
    previous = signal.signal(sig, lambda signum, _frame: unhandled.append(signum))
    out = tmp_path / "out.blf"
    try:
        rc = cli_main(["convert", str(asc), str(out)])
    finally:
        signal.signal(sig, previous)
    assert unhandled == [] and rc == 128 + sig
    assert capsys.readouterr().err == (f"antishuffle convert: stopped by {sig.name} while reading {asc}: "
                                       f"nothing written to {out}\n")
    assert not out.exists()


def test_sigint_during_replay_writes_the_replay_so_far(tmp_path, capsys, monkeypatch):
    real_recv = replay_module.ReplayBus.recv

    def recv_that_signals(self, timeout=None):
        msg = real_recv(self, timeout)
        if self.served == FRAMES_BEFORE_THE_SIGNAL and msg is not None:
            signal.raise_signal(signal.SIGINT)      # Ctrl-C
        return msg

    monkeypatch.setattr(replay_module.ReplayBus, "recv", recv_that_signals)
    out, rows, figures = tmp_path / "out.blf", tmp_path / "out.csv", tmp_path / "out.json"
    argv = ["replay", str(GOLDEN_LOG), "--out", str(out), "--csv", str(rows), "--json", str(figures)]
    assert cli_main(argv) == 128 + signal.SIGINT
    captured = capsys.readouterr()
    inputs = len(replay_module.input_frames(load_log(GOLDEN_LOG), load_database()))
    assert captured.err.strip() == (f"error: stopped by SIGINT after {FRAMES_BEFORE_THE_SIGNAL} of {inputs} input "
                                    "frames: the replay and its outputs are partial (closed, readable)")
    assert "not compared (stopped by SIGINT: a partial replay)" in captured.out
    data = json.loads(figures.read_text())
    assert data["stopped_by"] == "SIGINT" and data["input_frames"] == FRAMES_BEFORE_THE_SIGNAL
    with rows.open(newline="") as fh:
        assert len(list(csv.DictReader(fh))) == len(data["outputs"]) > 0
    assert len(load_log(out)) == FRAMES_BEFORE_THE_SIGNAL + len(data["outputs"])
