"""``python -m ecu``: the ECU process, the same as ``antishuffle ecu``."""

import sys

from antishuffle import deferred_mf4

deferred_mf4.defer()   # before python-can is imported: asammdf only when an MF4 log is asked for
import ecu.main  # noqa: E402  (after the deferral)
from antishuffle.command import run_module

sys.exit(run_module(ecu.main, "python -m ecu"))
