"""``python -m ecu``: the ECU process, the same as ``antishuffle ecu``."""

import sys

import ecu.main
from antishuffle.command import run_module

sys.exit(run_module(ecu.main, "python -m ecu"))
