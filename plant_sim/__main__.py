import sys

from antishuffle.cli import main

sys.exit(main(["plant", *sys.argv[1:]]))
