"""``python -m sitl ...`` is ``i2s-flight sitl ...``."""

import sys

from i2s_flight.app.cli import main

if __name__ == "__main__":
    main(["sitl", *sys.argv[1:]])
