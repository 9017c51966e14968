"""The reach success test (the paper's): the wrist camera within ``LIN_TOL_M`` (3 cm,
linear) and ``ROT_TOL`` (0.03, quaternion-difference norm ``min(|q - q*|, |q + q*|)``)
of the task's expert pre-grasp camera pose, with no collision during the episode.

:func:`verdict` is pure; :class:`EpisodeJudge` only remembers the collisions (sticky for
the episode: one touch fails it, whatever comes after).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from manipulation.poses import check_transform, pose_error

LIN_TOL_M = 0.03
ROT_TOL = 0.03
STATUSES = ("running", "reached", "collision")


@dataclass(frozen=True)
class Verdict:
    status: str  # one of STATUSES
    lin_err_m: float
    rot_err: float
    contacts: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "lin_err_m": self.lin_err_m,
            "rot_err": self.rot_err,
            "contacts": list(self.contacts),
        }


def within_tolerance(
    lin_err_m: float, rot_err: float, lin_tol_m: float = LIN_TOL_M, rot_tol: float = ROT_TOL
) -> bool:
    return bool(lin_err_m < lin_tol_m and rot_err < rot_tol)


def verdict(
    T_base_cam: np.ndarray,
    T_base_cam_goal: np.ndarray,
    contacts: Iterable[str] = (),
    *,
    lin_tol_m: float = LIN_TOL_M,
    rot_tol: float = ROT_TOL,
) -> Verdict:
    """``collision`` if anything was touched, else ``reached`` within tolerance, else
    ``running``. ``contacts``: what the arm touched so far in the episode."""
    lin, rot = pose_error(
        check_transform(T_base_cam, "T_base_cam"),
        check_transform(T_base_cam_goal, "T_base_cam_goal"),
    )
    touched = tuple(sorted(set(contacts)))
    if touched:
        status = "collision"
    elif within_tolerance(lin, rot, lin_tol_m, rot_tol):
        status = "reached"
    else:
        status = "running"
    return Verdict(status=status, lin_err_m=lin, rot_err=rot, contacts=touched)


@dataclass
class EpisodeJudge:
    """Judges one episode: :meth:`update` with the current camera pose and what was
    touched since the last call; collisions stick until :meth:`reset`."""

    T_base_cam_goal: np.ndarray
    lin_tol_m: float = LIN_TOL_M
    rot_tol: float = ROT_TOL
    contacts: set[str] = field(default_factory=set)
    first_reached_s: float | None = None

    def reset(self, T_base_cam_goal: np.ndarray) -> None:
        self.T_base_cam_goal = check_transform(T_base_cam_goal, "T_base_cam_goal")
        self.contacts = set()
        self.first_reached_s = None

    def add_contacts(self, names: Iterable[str]) -> None:
        self.contacts.update(names)

    def update(self, T_base_cam: np.ndarray, t_s: float | None = None) -> Verdict:
        v = verdict(
            T_base_cam,
            self.T_base_cam_goal,
            self.contacts,
            lin_tol_m=self.lin_tol_m,
            rot_tol=self.rot_tol,
        )
        if v.status == "reached" and self.first_reached_s is None and t_s is not None:
            self.first_reached_s = float(t_s)
        return v
