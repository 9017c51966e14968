"""``python fuzz/run.py --target NAME --seconds N`` (the same as ``python -m fuzz ...``)."""

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fuzz.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
