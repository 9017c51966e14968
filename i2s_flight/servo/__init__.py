"""Servo controllers behind one protocol, chosen by name: ``CONTROLLERS.create(name, **kw)``.

Importing this package registers every controller: ``rtvs`` (the paper's), ``ibvs``
(Gauss-Newton), ``lm`` (Levenberg-Marquardt), ``photometric`` (ViSP luminance) and
``cam-axis`` (the paper's Cam-Axis baseline). They need numpy and OpenCV only.
"""

from i2s_flight.servo import cam_axis, ibvs, photometric, rtvs  # noqa: F401  (registration)
from i2s_flight.servo.base import CONTROLLERS, Controller, ServoObservation, ServoOutput

__all__ = ["CONTROLLERS", "Controller", "ServoObservation", "ServoOutput"]
