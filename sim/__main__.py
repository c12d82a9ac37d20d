"""``python -m sim``: the simulated lab as a service (``handover world``)."""

import sys

from sim.world import main

if __name__ == "__main__":
    sys.exit(main())
