"""Which DoF a controller solves in: a free camera (6) or a multirotor carrying one (4).

Every controller takes a :class:`DofSpec` and solves its servo law for the ``n`` commandable
DoF ``q`` through ``L @ J`` (``J`` maps ``q`` to the camera twist), rather than solving for
six and dropping two. Then :meth:`DofSpec.to_twist` tags the answer with its frame:

- ``camera6``: ``q`` is the camera twist (vx, vy, vz, wx, wy, wz), ``J = I6``, frame "camera".
- ``multirotor4``: ``q`` is (vx, vy, vz, yaw_rate) in body FRD (yaw-aligned and level, as PX4
  takes it), ``J = V_cam_body @ S`` (6x4), frame "body_frd" with ``w = (0, 0, yaw_rate)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from i2s_flight.frames import CameraMount, multirotor_jacobian, velocity_twist_matrix
from i2s_flight.types import BodyVelocityCommand, Twist

DofKind = Literal["camera6", "multirotor4"]
DOF_KINDS: tuple[str, ...] = ("camera6", "multirotor4")


@dataclass(frozen=True, eq=False)
class DofSpec:
    """The commandable DoF: ``kind`` and, for a multirotor, the camera mount ``T_body_cam``.

    (Compared by identity: it holds an array.)
    """

    kind: DofKind = "camera6"
    T_body_cam: np.ndarray = field(default_factory=lambda: CameraMount().T_body_cam)

    def __post_init__(self) -> None:
        if self.kind not in DOF_KINDS:
            raise ValueError(f"DofSpec.kind: expected one of {DOF_KINDS}, got {self.kind!r}")
        T = np.asarray(self.T_body_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(
                f"DofSpec.T_body_cam: expected a finite 4x4 matrix, got shape {T.shape}"
            )
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("DofSpec.T_body_cam: the rotation block is not a proper rotation")
        T = T.copy()
        T.setflags(write=False)
        object.__setattr__(self, "T_body_cam", T)

    @classmethod
    def camera6(cls) -> DofSpec:
        return cls("camera6")

    @classmethod
    def multirotor4(cls, T_body_cam: np.ndarray | None = None) -> DofSpec:
        return cls("multirotor4", CameraMount().T_body_cam if T_body_cam is None else T_body_cam)

    @property
    def n_dof(self) -> int:
        return 6 if self.kind == "camera6" else 4

    @property
    def twist_frame(self) -> Literal["camera", "body_frd"]:
        return "camera" if self.kind == "camera6" else "body_frd"

    @property
    def translational(self) -> slice:
        """Where the translational velocity sits in ``q`` (the first three in both kinds)."""
        return slice(0, 3)

    def jacobian(self, R_level_body: np.ndarray | None = None) -> np.ndarray:
        """``J`` (6 x n_dof): ``v_cam = J @ q``. ``R_level_body``: current roll/pitch, if known."""
        if self.kind == "camera6":
            return np.eye(6)
        return multirotor_jacobian(self.T_body_cam, R_level_body)

    def check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.n_dof,):
            raise ValueError(
                f"DofSpec({self.kind}): expected q of shape ({self.n_dof},), got {q.shape}"
            )
        if not np.all(np.isfinite(q)):
            raise ValueError(f"DofSpec({self.kind}): q holds non-finite values {q}")
        return q

    def to_twist(self, q: np.ndarray) -> Twist:
        """The DoF vector as a frame-tagged :class:`Twist`."""
        q = self.check_q(q)
        if self.kind == "camera6":
            return Twist.from_vector(q, "camera")
        return Twist(q[:3], np.array([0.0, 0.0, q[3]]), "body_frd")

    def camera_twist(self, q: np.ndarray, R_level_body: np.ndarray | None = None) -> np.ndarray:
        """The camera twist (6,) that ``q`` produces: ``J @ q``."""
        return self.jacobian(R_level_body) @ self.check_q(q)

    def project_camera_twist(self, v_cam: np.ndarray) -> np.ndarray:
        """Least-squares ``q`` for a given camera twist: ``pinv(J) @ v_cam``.

        For controllers that only have a 6-DoF answer; solving the servo law with ``L @ J``
        directly is better (this is what a 6-DoF answer projects to, not a drop of two).
        """
        v = np.asarray(v_cam, dtype=np.float64).reshape(6)
        if self.kind == "camera6":
            return v.copy()
        return np.linalg.lstsq(self.jacobian(), v, rcond=None)[0]


def camera_twist_to_body(v_cam: np.ndarray, T_body_cam: np.ndarray) -> np.ndarray:
    """A camera twist (6,) as the body twist (6,) of the vehicle carrying the camera."""
    return velocity_twist_matrix(np.asarray(T_body_cam, dtype=np.float64)) @ np.asarray(
        v_cam, dtype=np.float64
    ).reshape(6)


def body_command_from_twist(
    twist: Twist, stamp_s: float = 0.0, source: str = ""
) -> BodyVelocityCommand:
    """A "body_frd" twist from a 4-DoF controller as what the autopilot takes."""
    if twist.frame != "body_frd":
        raise ValueError(f"body_command_from_twist: expected a body_frd twist, got {twist.frame!r}")
    if abs(twist.w_rad_s[0]) > 1e-12 or abs(twist.w_rad_s[1]) > 1e-12:
        raise ValueError(
            f"body_command_from_twist: a multirotor takes only a yaw rate, got w={twist.w_rad_s}"
        )
    return BodyVelocityCommand(twist.v_m_s, float(twist.w_rad_s[2]), stamp_s, source)
