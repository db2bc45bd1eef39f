"""The one RSS helper: a live process's resident memory now and at its peak."""

from __future__ import annotations

import os
import subprocess
import sys

from antishuffle.memory import rss_kib


def test_rss_of_this_process():
    now, peak = rss_kib(os.getpid()), rss_kib(os.getpid(), peak=True)
    assert now is not None and peak is not None
    assert 1024 < now <= peak          # a Python process with numpy: more than 1 MiB


def test_rss_of_a_process_that_is_gone():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    assert rss_kib(proc.pid) is None and rss_kib(proc.pid, peak=True) is None
