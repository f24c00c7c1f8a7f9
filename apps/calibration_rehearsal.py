"""The Motive-to-W registration rehearsed on the loopback backend, on the simulated clock.

The fake arm (``adapters.loopback.fake_robot``, which integrates commanded joint velocities) is
driven through a set of joint configurations; at each, once it has settled, the robot side of the
point pair is the marker's position in W from the arm's reported joints through the model's forward
kinematics (``robot.base_pose_in_world`` included). A fake Motive sees a rigid body whose pivot is
that marker: its position in Motive's Y-up frame is the hidden true ``motive_in_world`` inverted, plus
seeded Gaussian noise per axis, encoded as NatNet FRAMEOFDATA packets (f32 on the wire, as Motive
sends) and decoded by the real NatNet client (``NatNetBodySource.handle_datagram``, the path every lab
frame takes, with the identity registration so that it hands out positions in Motive's Z-up frame O).
The averaged frames at each pose are the Motive side. Then ``common.registration`` solves O in W.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adapters.base import RobotDescription
from adapters.loopback.fake_robot import FakeRobot
from adapters.natnet.client import NatNetBodySource
from adapters.natnet.config import NatNetConfig
from adapters.natnet.fake_motive import MOTIVE_3_1_VERSION
from adapters.natnet.frames import Registration
from adapters.natnet.packets import (
    FrameOfData,
    MessageId,
    ModelDef,
    RigidBodyData,
    RigidBodyDescription,
    ServerInfo,
    encode_frame_of_data,
    encode_model_def,
    encode_packet,
    encode_server_info,
)
from apps.motive_feed import world_pose_to_motive
from common.arrays import FloatArray
from common.rotations import RigidPose
from daemon.clock import SimulatedClock
from daemon.control.robot_model import RobotModel

MARKER_BODY_NAME = "effector_marker"
MARKER_BODY_ID = 7
MOTIVE_ADDRESS = "127.0.0.1"
STEP_S = 0.01  # the procedure's command period on the simulated clock [s]
POSE_GAIN_PER_S = 2.0  # joint-space P gain toward each pose [1/s]
ARRIVED_RAD = 1e-3  # a pose is reached when every joint is this close [rad]
SETTLE_S = 0.3  # still, before the frames are taken (the fake arm's lag is 0.03 s) [s]
POSE_TIMEOUT_S = 30.0  # a pose not reached in this long is an error [s]
JOINT_SPREAD_RAD = np.deg2rad(25.0)  # each pose is the start pose plus up to this per joint
LIMIT_MARGIN_RAD = 0.15  # poses stay this far inside the joint limits [rad]


class RehearsalError(RuntimeError):
    """The procedure itself failed (a pose not reached, a frame without a sample)."""


@dataclass(frozen=True)
class CollectedPoints:
    """Corresponding points from the procedure.

    Attributes:
        joint_positions_rad: (n, joints) the arm's reported joints at each pose [rad].
        points_in_motive_m: (n, 3) the marker in Motive's Z-up frame O, averaged over the frames [m].
        points_in_world_m: (n, 3) the marker in W from forward kinematics [m].
        frames_sent: FRAMEOFDATA packets decoded.
    """

    joint_positions_rad: FloatArray
    points_in_motive_m: FloatArray
    points_in_world_m: FloatArray
    frames_sent: int


def calibration_poses(model: RobotModel, start_rad: FloatArray, count: int, seed: int) -> FloatArray:
    """``count`` joint configurations around ``start_rad``, seeded, inside the limits [rad]."""
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-JOINT_SPREAD_RAD, JOINT_SPREAD_RAD, size=(count, model.joint_count))
    lower = model.lower_limits_rad + LIMIT_MARGIN_RAD
    upper = model.upper_limits_rad - LIMIT_MARGIN_RAD
    return np.asarray(np.clip(start_rad + offsets, lower, upper), dtype=np.float64)


_IDENTITY = Registration()


class FakeMotiveScene:
    """Motive's side: one rigid body at the marker, sent through the real NatNet decoder."""

    def __init__(self, motive_in_world: RigidPose, noise_m: float, seed: int, clock: SimulatedClock) -> None:
        self._world_in_motive = motive_in_world.inverse()
        self._noise_m = noise_m
        self._rng = np.random.default_rng(seed + 1)  # not the poses' stream
        self._clock = clock
        self._frame_number = 0
        self.source = NatNetBodySource(
            NatNetConfig(server_address=MOTIVE_ADDRESS, rigid_body_name=MARKER_BODY_NAME), clock.now
        )
        info = ServerInfo("Motive", (3, 1, 0, 0), MOTIVE_3_1_VERSION)
        model_def = ModelDef((RigidBodyDescription(MARKER_BODY_NAME, MARKER_BODY_ID),))
        self._receive(encode_packet(MessageId.SERVERINFO, encode_server_info(info)))
        self._receive(encode_packet(MessageId.MODELDEF, encode_model_def(model_def, MOTIVE_3_1_VERSION)))

    def _receive(self, datagram: bytes) -> None:
        self.source.handle_datagram(datagram, MOTIVE_ADDRESS, self._clock.now())

    def measure(self, marker_in_world: RigidPose) -> FloatArray:
        """One frame of the marker: its position in O (Z up) as the NatNet client decoded it [m]."""
        marker_in_motive = self._world_in_motive.compose(marker_in_world)
        position_zup = marker_in_motive.position + self._rng.normal(0.0, self._noise_m, 3)
        # Motive streams Y up: the Motive feed's own map, its registration the identity (O is Motive's).
        position_yup, quat_yup = world_pose_to_motive(position_zup, marker_in_motive.quat_xyzw, _IDENTITY)
        self._frame_number += 1
        body = RigidBodyData(
            MARKER_BODY_ID,
            (float(position_yup[0]), float(position_yup[1]), float(position_yup[2])),
            (float(quat_yup[0]), float(quat_yup[1]), float(quat_yup[2]), float(quat_yup[3])),
        )
        frame = FrameOfData(
            frame_number=self._frame_number, rigid_bodies=(body,), timestamp_s=self._clock.now()
        )
        self._receive(encode_packet(MessageId.FRAMEOFDATA, encode_frame_of_data(frame, MOTIVE_3_1_VERSION)))
        sample = self.source.latest(self._clock.now())
        if sample is None or sample.frame_number != self._frame_number:
            reason = self.source.health(self._clock.now()) or self.source.last_drop_reason
            raise RehearsalError(f"Motive frame {self._frame_number} gave no sample ({reason})")
        return np.asarray(sample.position_in_world, dtype=np.float64)


def _move_to(
    robot: FakeRobot, clock: SimulatedClock, target_rad: FloatArray, speed_rad_s: FloatArray
) -> None:
    """Drive the fake arm to ``target_rad`` by joint velocities, then let it settle."""
    deadline_s = clock.now() + POSE_TIMEOUT_S
    while True:
        feedback = robot.read_feedback(clock.now())
        error = target_rad - feedback.positions_rad
        if np.max(np.abs(error)) < ARRIVED_RAD:
            break
        if clock.now() > deadline_s:
            raise RehearsalError(f"the arm did not reach {np.rad2deg(target_rad).round(1).tolist()} deg")
        robot.send_joint_velocities(np.clip(POSE_GAIN_PER_S * error, -speed_rad_s, speed_rad_s), clock.now())
        clock.advance(STEP_S)
    robot.send_joint_velocities(np.zeros(len(target_rad)), clock.now())
    clock.advance(SETTLE_S)


def collect_points(
    model: RobotModel,
    description: RobotDescription,
    joint_targets_rad: FloatArray,
    *,
    true_motive_in_world: RigidPose,
    marker_in_effector_m: FloatArray,
    noise_m: float,
    seed: int,
    frames_per_pose: int,
    lag_s: float,
    latency_s: float,
) -> CollectedPoints:
    """Visit each configuration of ``joint_targets_rad`` with the fake arm and pair the points."""
    clock = SimulatedClock()
    robot = FakeRobot(description, lag_s, latency_s, start_time_s=clock.now(), now_s=clock.now)
    motive = FakeMotiveScene(true_motive_in_world, noise_m, seed, clock)
    speed_rad_s = 0.5 * description.velocity_limits_rad_s
    marker_in_effector = RigidPose(np.asarray(marker_in_effector_m, dtype=np.float64), np.eye(3))
    joints, in_motive, in_world = [], [], []
    for target_rad in joint_targets_rad:
        _move_to(robot, clock, np.asarray(target_rad, dtype=np.float64), speed_rad_s)
        reported_rad = robot.read_feedback(clock.now()).positions_rad
        marker_in_world = model.effector_pose(reported_rad).compose(marker_in_effector)
        frames = []
        for _ in range(frames_per_pose):
            frames.append(motive.measure(marker_in_world))
            clock.advance(STEP_S)
        joints.append(reported_rad)
        in_motive.append(np.mean(frames, axis=0))
        in_world.append(marker_in_world.position)
    robot.close()
    return CollectedPoints(
        np.array(joints), np.array(in_motive), np.array(in_world), len(joint_targets_rad) * frames_per_pose
    )
