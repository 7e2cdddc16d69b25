"""``python -m uavris_agent`` = ``uavris agent``: run an agent node."""

import sys

from .node import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
