"""The vision core imports nothing of MAVLink, MAVSDK, PyBullet, Zenoh, torch or the simulator."""

from __future__ import annotations

import subprocess
import sys

CORE_MODULES = [
    "i2s_flight.types",
    "i2s_flight.frames",
    "i2s_flight.flow",
    "i2s_flight.flow.dis",
    "i2s_flight.flow.farneback",
    "i2s_flight.flow.raft",
    "i2s_flight.servo.interaction",
    "i2s_flight.servo.depth",
    "i2s_flight.servo.pipeline",
    "i2s_flight.servo.ibvs",
    "i2s_flight.servo.photometric",
    "i2s_flight.servo.cam_axis",
    "i2s_flight.servo.convergence",
    "i2s_flight.servo.synthetic",
]
FORBIDDEN = {
    "pymavlink",
    "mavsdk",
    "pybullet",
    "zenoh",
    "torch",
    "torchvision",
    "sitl",
    "diffusers",
}


def test_core_imports_no_heavy_or_app_modules() -> None:
    code = (
        "import importlib, sys\n"
        f"for m in {CORE_MODULES!r}: importlib.import_module(m)\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {sorted(FORBIDDEN)!r})\n"
        "print(','.join(bad))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"core modules pulled in: {res.stdout.strip()}"


def test_the_check_can_fail() -> None:
    code = "import sys, json; import i2s_flight.flow; print('json' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.stdout.strip() == "True"  # the subprocess sees what was imported
