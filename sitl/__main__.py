"""``python -m sitl ...`` is ``i2s-flight sitl ...``."""

import sys

from i2s_flight.cli import app

if __name__ == "__main__":
    sys.exit(app(["sitl", *sys.argv[1:]]))
