import sys

from antishuffle.apps.cli import main

sys.exit(main(["ecu", *sys.argv[1:]]))
