import sys

from antishuffle.cli import main

sys.exit(main(["ecu", *sys.argv[1:]]))
