"""The xArm6 with its gripper on one PyBullet client, driven kinematically: joint
positions are set (``resetJointState``), never simulated, so the same commands give the
same poses bit for bit.

URDF: ``pybullet_data/xarm/xarm6_with_gripper.urdf`` (UFACTORY xArm6, 6 revolute joints,
and the xArm gripper: ``drive_joint`` and five mimic joints, 0 open .. 0.85 rad closed).
The paper used an xArm7: one joint more, so its arm can keep the camera pose while it
moves its elbow; a 6-joint arm has one configuration per pose and branch, so the sim
solves the pre-grasp pose from the ready pose turned toward it (:func:`ready_toward`)
and follows the path back from there (:mod:`manipulation.start_pose`), keeping one
natural branch (elbow up) for the whole episode.

The tool frame is the flange (``link6``): z along the approach axis, the gripper's
fingers open along its y. The arm's links are invisible to the cameras (alpha 0, which
TinyRenderer skips): renders show the scene only, the wrist camera's view at any pose
(``render_at``) matches its live view, and drawing the meshes would cost ~30 ms a frame.
"""

from __future__ import annotations

import itertools

import numpy as np
import pybullet as pb
import pybullet_data

from manipulation.poses import matrix_to_rotvec

URDF = "xarm/xarm6_with_gripper.urdf"
ARM_JOINTS = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
GRIPPER_JOINTS = (
    "drive_joint",
    "left_finger_joint",
    "left_inner_knuckle_joint",
    "right_outer_knuckle_joint",
    "right_finger_joint",
    "right_inner_knuckle_joint",
)
TOOL_LINK = "link6"
GRIPPER_CLOSED_RAD = 0.85
# Elbow up, the flange 0.44 m above the table pointing down, 0.39 m in front of the base.
READY_Q = np.array([0.0, -0.3, -1.0, 0.0, 1.3, 0.0])
# Links that sit on the table by design (the base) and never count as touching it.
_BASE_LINKS = ("link_base", "link1")
_IK_DAMPING = 0.01


def ready_toward(p_base_m: np.ndarray) -> np.ndarray:
    """``READY_Q`` with the shoulder turned toward ``p_base_m``: the IK start that keeps
    the arm in its natural branch (elbow up, facing the work)."""
    q = READY_Q.copy()
    q[0] = float(np.arctan2(p_base_m[1], p_base_m[0]))
    return q


def dls(J: np.ndarray, x: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares: ``J^T (J J^T + damping^2 I)^-1 x`` (bounded near singularities)."""
    JJt = J @ J.T + (damping**2) * np.eye(J.shape[0])
    return np.asarray(J.T @ np.linalg.solve(JJt, x))


class XArmModel:
    """Kinematics, joint limits, gripper and contacts of one xArm6 on ``client_id``."""

    n_joints = len(ARM_JOINTS)

    def __init__(self, client_id: int) -> None:
        self.cid = cid = client_id
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        self.body = pb.loadURDF(
            URDF,
            [0.0, 0.0, 0.0],
            useFixedBase=True,
            flags=pb.URDF_USE_SELF_COLLISION,
            physicsClientId=cid,
        )
        joints = [pb.getJointInfo(self.body, j, physicsClientId=cid) for j in range(self._n_all)]
        by_name = {j[1].decode(): j for j in joints}
        self.link_names = {int(j[0]): j[12].decode() for j in joints}
        self.link_names[-1] = "world"
        link_index = {name: i for i, name in self.link_names.items()}
        self.arm_idx = [int(by_name[n][0]) for n in ARM_JOINTS]
        self.gripper_idx = [int(by_name[n][0]) for n in GRIPPER_JOINTS]
        self.tool_idx = link_index[TOOL_LINK]
        self.q_lo = np.array([by_name[n][8] for n in ARM_JOINTS])
        self.q_hi = np.array([by_name[n][9] for n in ARM_JOINTS])
        # calculateJacobian wants every movable joint, in index order.
        self._movable = [int(j[0]) for j in joints if j[2] != pb.JOINT_FIXED]
        self._arm_cols = [self._movable.index(i) for i in self.arm_idx]
        self._gripper_cols = [self._movable.index(i) for i in self.gripper_idx]
        self._jac_q = [0.0] * len(self._movable)  # every movable joint's position
        self._jac_zeros = [0.0] * len(self._movable)
        self._base_links = [-1] + [link_index[n] for n in _BASE_LINKS]
        for link in range(-1, self._n_all):  # invisible to the cameras (module docstring)
            pb.changeVisualShape(self.body, link, rgbaColor=[1, 1, 1, 0], physicsClientId=cid)
        # The gripper's linkage overlaps itself and the flange by design: no self-contacts.
        hand = [self.tool_idx] + [i for i in self.link_names if i > self.tool_idx]
        for a, b in itertools.combinations(hand, 2):
            pb.setCollisionFilterPair(self.body, self.body, a, b, 0, physicsClientId=cid)
        self.q = READY_Q.copy()
        self.gripper_rad = 0.0
        self.set_q(self.q)
        self.set_gripper(False)

    @property
    def _n_all(self) -> int:
        return int(pb.getNumJoints(self.body, physicsClientId=self.cid))

    # ------------------------------------------------------------------ state

    def set_q(self, q_rad: np.ndarray) -> None:
        q = np.asarray(q_rad, dtype=np.float64).reshape(self.n_joints)
        pb.resetJointStatesMultiDof(
            self.body, self.arm_idx, [[float(v)] for v in q], physicsClientId=self.cid
        )
        self.q = q.copy()
        for col, v in zip(self._arm_cols, q, strict=True):
            self._jac_q[col] = float(v)

    def set_gripper(self, closed: bool) -> None:
        self.gripper_rad = GRIPPER_CLOSED_RAD if closed else 0.0
        pb.resetJointStatesMultiDof(
            self.body,
            self.gripper_idx,
            [[self.gripper_rad]] * len(self.gripper_idx),
            physicsClientId=self.cid,
        )
        for col in self._gripper_cols:
            self._jac_q[col] = self.gripper_rad

    def _link_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(T_base_tool, T_base_com) of the tool link at the current ``q``."""
        ls = pb.getLinkState(
            self.body, self.tool_idx, computeForwardKinematics=True, physicsClientId=self.cid
        )
        T_tool, T_com = np.eye(4), np.eye(4)
        T_tool[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(ls[5]), (3, 3))
        T_tool[:3, 3] = ls[4]
        T_com[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(ls[1]), (3, 3))
        T_com[:3, 3] = ls[0]
        return T_tool, T_com

    def T_base_tool(self) -> np.ndarray:
        return self._link_state()[0]

    def frame_and_jacobian(self, T_tool_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``T_base_x`` of a frame x carried by the tool link, and the 6x6 Jacobian
        ``[J_v; J_w]`` (base axes) of x's origin over the arm joints, at the current ``q``."""
        T_tool, T_com = self._link_state()
        T_x = T_tool @ T_tool_x
        # PyBullet takes the point in the link's centre-of-mass frame.
        local = T_com[:3, :3].T @ (T_x[:3, 3] - T_com[:3, 3])
        jv, jw = pb.calculateJacobian(
            self.body,
            self.tool_idx,
            local.tolist(),
            self._jac_q,
            self._jac_zeros,
            self._jac_zeros,
            physicsClientId=self.cid,
        )
        J = np.vstack([np.asarray(jv), np.asarray(jw)])
        return T_x, J[:, self._arm_cols]

    # ------------------------------------------------------------------ contacts

    def ignore_base_contacts(self, body: int) -> None:
        """The base sits on ``body`` (the table): its contacts there are not collisions."""
        for link in self._base_links:
            pb.setCollisionFilterPair(self.body, body, link, -1, 0, physicsClientId=self.cid)

    def contacts(self, body_names: dict[int, str], margin_m: float = 0.0) -> set[str]:
        """Names of what the arm penetrates now (or comes closer to than ``margin_m``,
        at most 2 cm, PyBullet's contact threshold): scene bodies by name, and
        ``self:<link>/<link>`` for its own non-adjacent links."""
        pb.performCollisionDetection(physicsClientId=self.cid)
        out: set[str] = set()
        for pt in pb.getContactPoints(bodyA=self.body, physicsClientId=self.cid):
            if pt[8] >= margin_m:
                continue
            other, link_a, link_b = int(pt[2]), int(pt[3]), int(pt[4])
            if other == self.body:
                a, b = sorted((self.link_names[link_a], self.link_names[link_b]))
                out.add(f"self:{a}/{b}")
            else:
                out.add(body_names.get(other, f"body{other}"))
        return out

    def dexterity(self) -> float:
        """The smallest singular value of the tool Jacobian (0 at a singularity)."""
        J = self.frame_and_jacobian(np.eye(4))[1]
        return float(np.linalg.svd(J, compute_uv=False)[-1])

    # ------------------------------------------------------------------ inverse kinematics

    def solve_ik(
        self,
        T_base_tool: np.ndarray,
        q0: np.ndarray | None = None,
        *,
        iterations: int = 150,
        tol_m: float = 1e-5,
        tol_rad: float = 1e-4,
    ) -> np.ndarray | None:
        """Joint positions that put the tool at ``T_base_tool`` (Newton steps with damped
        least squares from ``q0``, default ``READY_Q``, within the joint limits), or None.
        Leaves the arm at its configuration before the call."""
        q_keep = self.q.copy()
        q = (READY_Q if q0 is None else np.asarray(q0, dtype=np.float64)).copy()
        target = np.asarray(T_base_tool, dtype=np.float64)
        found = None
        try:
            for _ in range(iterations):
                self.set_q(q)
                T, J = self.frame_and_jacobian(np.eye(4))
                e = np.concatenate(
                    [target[:3, 3] - T[:3, 3], matrix_to_rotvec(target[:3, :3] @ T[:3, :3].T)]
                )
                if np.linalg.norm(e[:3]) < tol_m and np.linalg.norm(e[3:]) < tol_rad:
                    found = q.copy()
                    break
                dq = dls(J, e, _IK_DAMPING)
                step = float(np.abs(dq).max())
                if step > 0.3:
                    dq *= 0.3 / step
                q = np.clip(q + dq, self.q_lo, self.q_hi)
        finally:
            self.set_q(q_keep)
        return found
