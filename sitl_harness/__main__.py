"""``python -m sitl_harness``: run the vehicle simulator (see sitl_harness.cli)."""

import sys

from sitl_harness.cli import main

if __name__ == "__main__":
    sys.exit(main())
