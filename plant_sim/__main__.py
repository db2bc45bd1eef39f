"""``python -m plant_sim``: the plant process alone (``antishuffle plant`` adds the metrics)."""

import sys

import plant_sim.main
from antishuffle.command import run_module

sys.exit(run_module(plant_sim.main, "python -m plant_sim"))
