"""i2s-flight: Imagine2Servo visual servoing for drones and arms.

Importing this package pulls in numpy only; backends (MAVLink, PyBullet,
torch, Zenoh) load lazily where they are used.
"""

__version__ = "0.1.0"
