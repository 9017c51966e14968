"""Core value types. Names carry their frame and unit.

Frames used across the project:
- ``ned``: local world frame, North-East-Down, origin at home (MAVLink local).
- ``body_frd``: vehicle body, Forward-Right-Down.
- ``camera``: optical frame as OpenCV: x right, y down, z along the optical axis.
- ``enu``: the simulator's PyBullet world (East-North-Up); only ``sitl/`` uses it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

TwistFrame = Literal["camera", "body_frd", "ned"]
TWIST_FRAMES: tuple[str, ...] = ("camera", "body_frd", "ned")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in OpenCV pixel convention (pixel i's centre is at i)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(
                f"Intrinsics: width/height must be > 0, got {self.width}x{self.height}"
            )
        if not (np.isfinite(self.fx) and np.isfinite(self.fy) and self.fx > 0 and self.fy > 0):
            raise ValueError(
                f"Intrinsics: fx, fy must be finite and > 0, got fx={self.fx}, fy={self.fy}"
            )

    @property
    def K(self) -> np.ndarray:
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @classmethod
    def from_fov(cls, width: int, height: int, vfov_deg: float) -> Intrinsics:
        """Square pixels, principal point at the image centre, vertical field of view."""
        fy = 0.5 * height / np.tan(np.radians(vfov_deg) / 2.0)
        return cls(
            fx=fy, fy=fy, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height
        )

    def scaled(self, width: int, height: int) -> Intrinsics:
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
        )

    def as_list(self) -> list[float]:
        return [self.fx, self.fy, self.cx, self.cy, float(self.width), float(self.height)]


@dataclass(frozen=True)
class Pose:
    """A rigid pose: position of the frame's origin and its orientation, in a parent frame.

    ``q_wxyz`` rotates vectors from the child frame into the parent frame.
    """

    p_m: np.ndarray
    q_wxyz: np.ndarray
    parent: str = "ned"
    child: str = "camera"

    def __post_init__(self) -> None:
        p = np.asarray(self.p_m, dtype=np.float64).reshape(3)
        q = np.asarray(self.q_wxyz, dtype=np.float64).reshape(4)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise ValueError(f"Pose: non-finite value p={p}, q={q}")
        n = np.linalg.norm(q)
        if n < 1e-9:
            raise ValueError(f"Pose: zero quaternion q={q}")
        object.__setattr__(self, "p_m", p)
        object.__setattr__(self, "q_wxyz", q / n)


@dataclass(frozen=True)
class Frame:
    """One camera image with its stamp (seconds, on the clock of its source) and intrinsics."""

    rgb: np.ndarray
    stamp_s: float
    intrinsics: Intrinsics
    index: int = 0
    pose_true: Pose | None = None  # privileged: only a simulator fills it
    depth_m: np.ndarray | None = None  # privileged: true depth along the optical axis

    def __post_init__(self) -> None:
        rgb = self.rgb
        if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3:
            shape = getattr(rgb, "shape", None)
            raise ValueError(f"Frame.rgb: expected an HxWx3 array, got shape {shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"Frame.rgb: expected dtype uint8, got {rgb.dtype}")
        if rgb.shape[0] == 0 or rgb.shape[1] == 0:
            raise ValueError(f"Frame.rgb: empty image of shape {rgb.shape}")
        if (rgb.shape[1], rgb.shape[0]) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"Frame.rgb: image is {rgb.shape[1]}x{rgb.shape[0]} but intrinsics say "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        if not np.isfinite(self.stamp_s):
            raise ValueError(f"Frame.stamp_s: must be finite, got {self.stamp_s}")


@dataclass(frozen=True)
class Twist:
    """A velocity twist expressed in ``frame``: linear m/s and angular rad/s."""

    v_m_s: np.ndarray
    w_rad_s: np.ndarray
    frame: TwistFrame = "camera"

    def __post_init__(self) -> None:
        if self.frame not in TWIST_FRAMES:
            raise ValueError(f"Twist.frame: expected one of {TWIST_FRAMES}, got {self.frame!r}")
        object.__setattr__(self, "v_m_s", np.asarray(self.v_m_s, dtype=np.float64).reshape(3))
        object.__setattr__(self, "w_rad_s", np.asarray(self.w_rad_s, dtype=np.float64).reshape(3))

    @classmethod
    def zero(cls, frame: TwistFrame = "camera") -> Twist:
        return cls(np.zeros(3), np.zeros(3), frame)

    @classmethod
    def from_vector(cls, v6: np.ndarray, frame: TwistFrame = "camera") -> Twist:
        v6 = np.asarray(v6, dtype=np.float64).reshape(6)
        return cls(v6[:3], v6[3:], frame)

    def as_vector(self) -> np.ndarray:
        return np.concatenate([self.v_m_s, self.w_rad_s])


@dataclass(frozen=True)
class BodyVelocityCommand:
    """What a multirotor can be commanded: a velocity and a yaw rate.

    PX4 rotates a BODY_NED velocity by yaw only, so the velocity is taken in the level,
    yaw-aligned frame (forward, right, down; z stays down), not the tilted body FRD: hence
    ``v_level_frd_m_s`` (it was ``v_body_frd_m_s``, issue 17).
    """

    v_level_frd_m_s: np.ndarray
    yaw_rate_rad_s: float
    stamp_s: float = 0.0
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "v_level_frd_m_s", np.asarray(self.v_level_frd_m_s, dtype=np.float64).reshape(3)
        )

    @classmethod
    def hold(cls, stamp_s: float = 0.0, source: str = "hold") -> BodyVelocityCommand:
        return cls(np.zeros(3), 0.0, stamp_s, source)


@dataclass(frozen=True)
class FlowField:
    """Dense optical flow in pixels, ``uv_px[y, x] = (du, dv)`` from image A to image B."""

    uv_px: np.ndarray
    method: str = ""
    meta: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        uv = self.uv_px
        if not isinstance(uv, np.ndarray) or uv.ndim != 3 or uv.shape[2] != 2:
            raise ValueError(
                f"FlowField.uv_px: expected HxWx2, got shape {getattr(uv, 'shape', None)}"
            )
