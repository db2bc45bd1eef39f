"""A service process defers asammdf (antishuffle/deferred_mf4.py): ``python -m ecu`` does not
import it, and an MF4 frame log still writes and reads back after the deferral."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import can
import pytest

from antishuffle import deferred_mf4

pytest.importorskip("asammdf")

REPO = Path(__file__).resolve().parents[2]


def test_the_ecu_process_does_not_import_asammdf_for_a_log_it_does_not_write():
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "ecu", "--help"], capture_output=True,
                          text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    imported = [line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time")]
    assert "can" in imported and "can.io.mf4" in imported
    assert not [m for m in imported if m.startswith(("asammdf.", "pandas"))], "asammdf imported by the ECU"


def test_an_mf4_log_written_after_the_deferral_reads_back(tmp_path):
    script = textwrap.dedent(f"""
        import sys
        from antishuffle import deferred_mf4
        assert deferred_mf4.defer()
        import can
        assert can.io.mf4.asammdf is None                  # python-can took its no-asammdf branch
        from antishuffle.buslog import log_writer, mf4_dbc
        path = {str(tmp_path / "bus.mf4")!r}
        writer = log_writer(path)                           # lifts the deferral
        for i in range(20):
            writer.on_message_received(can.Message(timestamp=1000.0 + 0.02 * i, arbitration_id=0x100,
                                                   is_extended_id=False, data=bytes([i] * 8)))
        writer.stop()
        frames = list(can.LogReader(path))
        assert [f.data[0] for f in frames] == list(range(20)), frames
        name, dbc = mf4_dbc(path)
        assert name.endswith(".dbc") and dbc
        print("ok", len(frames))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    assert proc.stdout.split() == ["ok", "20"]


def test_in_a_process_that_imported_python_can_the_deferral_does_nothing():
    assert "can" in sys.modules and can.io.mf4 is not None
    assert deferred_mf4.defer() is False and not deferred_mf4.deferred()
    deferred_mf4.load()
