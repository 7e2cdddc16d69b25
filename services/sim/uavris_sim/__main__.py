"""``python -m uavris_sim`` = ``uavris sim``: run a simulator node."""

import sys

from .node import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
