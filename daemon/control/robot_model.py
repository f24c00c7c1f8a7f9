"""Kinematic models of the supported arms, on Pinocchio.

The URDFs in ``models/`` are the project's own, written from Kinova's published joint tables (see
``shared/reference/kinova.md``). Pinocchio turns a URDF ``continuous`` joint into a unit-circle
joint with two configuration coefficients (cos, sin) and one velocity, so configurations are always
built from joint angles through :meth:`RobotModel.configuration`, never by copying angles into q.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from common.arrays import FloatArray
from common.rotations import RigidPose, quat_normalized, quat_to_matrix
from daemon.config.models import RobotConfig


@dataclass(frozen=True)
class ModelSpec:
    """What the daemon needs to know about one arm beside its URDF."""

    urdf: str
    effector_frame: str
    start_joint_positions_deg: tuple[float, ...]


MODEL_SPECS: dict[str, ModelSpec] = {
    # Near Kinova "Home" (0, 15, 180, -130, 0, 55, 90) but with the elbow opened and the shoulder
    # forward: from Home itself, targets 13 cm toward the base put joint_4 on its limit with the
    # orientation held. From here the whole 15 cm task sphere is reachable (tests check it).
    "gen3": ModelSpec("gen3.urdf", "end_effector_link", (0.0, 30.0, 180.0, -115.0, 0.0, 55.0, 90.0)),
    # A usable start pose in front of the base (all-zero angles are outside the Jaco's limits).
    "jaco2": ModelSpec("jaco2.urdf", "end_effector", (275.0, 167.5, 57.5, 240.0, 82.5, 75.0)),
}


class RobotModel:
    """Forward kinematics and Jacobians of one arm's effector frame.

    Args:
        name: ``gen3`` or ``jaco2``.
        base_in_world: the robot base's pose in the world frame W (``robot.base_pose_in_world``);
            identity (W is the base) if None. Every pose and Jacobian this model returns is in W.
    """

    def __init__(self, name: str, base_in_world: RigidPose | None = None) -> None:
        if name not in MODEL_SPECS:
            raise ValueError(f"unknown robot model {name!r}; known: {', '.join(MODEL_SPECS)}")
        self.name = name
        self.spec = MODEL_SPECS[name]
        urdf_path = resources.files("daemon.control").joinpath("models", self.spec.urdf)
        with resources.as_file(urdf_path) as path:
            self._model = pin.buildModelFromUrdf(str(path))
        self._data = self._model.createData()
        self._frame_id = self._model.getFrameId(self.spec.effector_frame)
        # A reference into ``_data`` (Pinocchio updates it in place): looked up once, not per tick.
        self._effector_placement = self._data.oMf[self._frame_id]
        # The joint angles ``_data`` holds the Jacobians and frame placements of (None: unknown, or
        # only the placements): the arm points' kinematics reuse the effector's pass at the same joints.
        self._jacobians_at: bytes | None = None
        self._placements: dict[int, pin.SE3] = {}
        joints = list(self._model.joints)[1:]
        self.joint_count = len(joints)
        self._idx_q = [int(j.idx_q) for j in joints]
        self._circular = np.array([int(j.nq) == 2 for j in joints])
        self.velocity_limits_rad_s = np.asarray(self._model.velocityLimit, dtype=np.float64).copy()
        lower = np.full(self.joint_count, -np.inf)
        upper = np.full(self.joint_count, np.inf)
        for i, (idx, circular) in enumerate(zip(self._idx_q, self._circular, strict=True)):
            if not circular:
                lower[i] = self._model.lowerPositionLimit[idx]
                upper[i] = self._model.upperPositionLimit[idx]
        self.lower_limits_rad = lower
        self.upper_limits_rad = upper
        idx_q = np.array(self._idx_q, dtype=np.intp)
        self._linear_index = idx_q[~self._circular]  # q of a limited joint: its angle
        self._cos_index = idx_q[self._circular]  # q of a continuous joint: (cos, sin) from here
        self._sin_index = self._cos_index + 1
        self._linear_joints = np.flatnonzero(~self._circular)
        self._circular_joints = np.flatnonzero(self._circular)
        if self._linear_index.size + 2 * self._cos_index.size != self._model.nq:
            raise ValueError(f"{name}: joints other than revolute and continuous are not supported")
        identity = base_in_world is None or (
            not np.any(base_in_world.position) and np.array_equal(base_in_world.rotation, np.eye(3))
        )
        # None when W is the base: the kinematics are then returned as Pinocchio computes them.
        self._base_in_world = None if identity else base_in_world

    @classmethod
    def from_config(cls, robot: RobotConfig) -> RobotModel:
        """The model ``robot.model`` with its base at ``robot.base_pose_in_world``."""
        base = robot.base_pose_in_world
        rotation = quat_to_matrix(quat_normalized(np.array(base.quat_xyzw, dtype=np.float64)))
        return cls(robot.model, RigidPose(np.array(base.position_m, dtype=np.float64), rotation))

    @property
    def pinocchio_model_and_data(self) -> tuple[pin.Model, pin.Data]:
        """Pinocchio's model and the data this object computes in (the servo floor's benchmark
        calls Pinocchio on them directly). The caller may change the data: nothing computed is reused
        after this."""
        self._jacobians_at = None
        return self._model, self._data

    @property
    def effector_frame_id(self) -> int:
        return int(self._frame_id)

    @property
    def continuous_joints(self) -> NDArray[np.bool_]:
        """True for each joint without position limits (a URDF continuous joint)."""
        return self._circular.copy()

    @property
    def start_joint_positions_rad(self) -> FloatArray:
        return np.deg2rad(np.array(self.spec.start_joint_positions_deg, dtype=np.float64))

    def configuration(self, joint_positions_rad: FloatArray) -> FloatArray:
        """Pinocchio configuration q (nq) of joint angles [rad], joint_1 first."""
        angles = joint_positions_rad
        if type(angles) is not np.ndarray or angles.dtype != np.float64:
            angles = np.asarray(angles, dtype=np.float64)
        if angles.shape != (self.joint_count,):
            raise ValueError(f"{self.name} has {self.joint_count} joints, got {angles.shape}")
        q = np.empty(self._model.nq)
        # A continuous joint is (cos, sin) in Pinocchio's q; the others are their angle. Index
        # arrays made once (``take`` with them is the boolean masks' selection, cheaper per tick).
        q[self._linear_index] = angles.take(self._linear_joints)
        circular = angles.take(self._circular_joints)
        q[self._cos_index] = np.cos(circular)
        q[self._sin_index] = np.sin(circular)
        return q

    def effector_pose(self, joint_positions_rad: FloatArray) -> RigidPose:
        """Pose of the effector frame in W."""
        q = self.configuration(joint_positions_rad)
        pin.framesForwardKinematics(self._model, self._data, q)
        self._jacobians_at = None  # placements at q, but not the Jacobians
        return self._in_world(*self._placement())

    def _placement(self) -> tuple[FloatArray, FloatArray]:
        """The effector's position [m] and rotation in the base, from Pinocchio's last update:
        one 4 x 4 conversion (the same numbers as ``translation`` and ``rotation``, read separately)."""
        homogeneous = self._effector_placement.homogeneous
        return homogeneous[:3, 3].copy(), homogeneous[:3, :3].copy()

    def _in_world(self, position_in_base: FloatArray, rotation_in_base: FloatArray) -> RigidPose:
        base = self._base_in_world
        if base is None:
            return RigidPose(position_in_base, rotation_in_base)
        return RigidPose(base.rotation @ position_in_base + base.position, base.rotation @ rotation_in_base)

    def effector_pose_and_jacobian(self, joint_positions_rad: FloatArray) -> tuple[RigidPose, FloatArray]:
        """Effector pose and its 6 x n Jacobian, world-aligned at the effector origin.

        Rows 0-2 map joint velocities [rad/s] to the effector's linear velocity in W [m/s]; rows 3-5
        to its angular velocity in W [rad/s]. The pose is the effector's in W.
        """
        q = self.configuration(joint_positions_rad)
        self._jacobians_at = None
        pin.computeJointJacobians(self._model, self._data, q)
        pin.updateFramePlacements(self._model, self._data)
        self._jacobians_at = q.tobytes()
        jacobian = pin.getFrameJacobian(
            self._model, self._data, self._frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        pose = self._in_world(*self._placement())
        base = self._base_in_world
        if base is None:
            return pose, np.array(jacobian)
        jacobian_in_world = np.empty_like(jacobian)
        jacobian_in_world[:3] = base.rotation @ jacobian[:3]
        jacobian_in_world[3:] = base.rotation @ jacobian[3:]
        return pose, jacobian_in_world

    @property
    def frame_names(self) -> tuple[str, ...]:
        """The names of the model's link frames (the URDF's links), base first."""
        return tuple(str(frame.name) for frame in self._model.frames if frame.type == pin.FrameType.BODY)

    def frame_id(self, frame_name: str) -> int:
        """Pinocchio's id of the link frame ``frame_name``.

        Raises:
            ValueError: naming the frame and the link frames the model has.
        """
        if frame_name not in self.frame_names:
            raise ValueError(
                f"{self.name} has no link frame {frame_name!r}; its frames: {', '.join(self.frame_names)}"
            )
        return int(self._model.getFrameId(frame_name, pin.FrameType.BODY))

    def frame_points_and_jacobians(
        self, joint_positions_rad: FloatArray, frame_ids: tuple[int, ...]
    ) -> tuple[FloatArray, FloatArray]:
        """Positions [m] (P x 3) and 3 x n linear Jacobians (P x 3 x n) of the frames' origins, in W,
        from one kinematics pass, in the order of ``frame_ids``.

        A Jacobian maps joint velocities [rad/s] to the origin's linear velocity in W [m/s]: the
        same world alignment as the first three rows of :meth:`effector_pose_and_jacobian`.
        """
        self._kinematics_at(joint_positions_rad)
        positions = np.empty((len(frame_ids), 3))
        jacobians = np.empty((len(frame_ids), 3, self.joint_count))
        for k, frame_id in enumerate(frame_ids):
            jacobians[k] = pin.getFrameJacobian(
                self._model, self._data, frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )[:3]
            positions[k] = self._placement_of(frame_id).translation
        base = self._base_in_world
        if base is not None:
            positions = positions @ base.rotation.T + base.position
            jacobians = base.rotation @ jacobians
        return positions, jacobians

    def frame_positions(
        self, joint_positions_rad: FloatArray, frame_ids: tuple[int, ...]
    ) -> list[FloatArray]:
        """The positions [m] in W of the frames' origins (:meth:`frame_points_and_jacobians` without
        the Jacobians: what a display shows)."""
        self._kinematics_at(joint_positions_rad)
        return [self._frame_position(frame_id) for frame_id in frame_ids]

    def _kinematics_at(self, joint_positions_rad: FloatArray) -> None:
        """Pinocchio's joint Jacobians and frame placements at these joints in ``_data``."""
        q = self.configuration(joint_positions_rad)
        if q.tobytes() != self._jacobians_at:  # else: the effector's pass at these joints holds them
            self._jacobians_at = None
            pin.computeJointJacobians(self._model, self._data, q)
            pin.updateFramePlacements(self._model, self._data)
            self._jacobians_at = q.tobytes()

    def _placement_of(self, frame_id: int) -> pin.SE3:
        """A frame's placement in the base frame: a reference into ``_data``, updated in place by each
        kinematics pass, so looked up once."""
        placement = self._placements.get(frame_id)
        if placement is None:
            placement = self._placements[frame_id] = self._data.oMf[frame_id]
        return placement

    def _frame_position(self, frame_id: int) -> FloatArray:
        """A frame's origin in W [m], from ``_data``'s last placements."""
        position = np.array(self._placement_of(frame_id).translation, dtype=np.float64)
        base = self._base_in_world
        return position if base is None else base.rotation @ position + base.position
