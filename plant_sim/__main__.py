import sys

from antishuffle.apps.cli import main

sys.exit(main(["plant", *sys.argv[1:]]))
