"""The headset-world-to-W registration rehearsed on the loopback backend, on the simulated clock.

The paper registers the headset's world W_AR in the common world W with an OptiTrack rigid body on
the headset: at each of several head poses, the headset reports its head pose in W_AR while Motive
sees the rigid body, whose pivot is put at the head frame's origin (Motive lets one move a pivot), in
its frame O; with Motive already registered in W (``motive_in_world``), each pose gives one pair of
corresponding points, the head's origin in W_AR and in W, and ``common.registration`` solves W_AR in W.

Here the participant's head visits seeded poses (a few decimetres apart, turned and tilted as a seated
person can). The headset side is encoded as the headset app sends it (Unity's left-handed axes, the
``headset/pose`` message) and decoded by the real HoloLens adapter (``HoloLensBodySource.
handle_payload``, with the identity registration, so that it hands out poses in W_AR); the Motive
side is a NatNet rigid body decoded by the real NatNet client (:class:`FakeMotiveScene` of
``calibration_rehearsal``), put into W by the known ``motive_in_world``. Both sides carry seeded
Gaussian noise per axis, and are averaged over the frames of each pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adapters.hololens.config import HoloLensConfig
from adapters.hololens.frames import position_right_handed_to_unity, quat_right_handed_to_unity
from adapters.hololens.subscriber import HoloLensBodySource
from adapters.registry import AdapterContext
from apps.calibration_rehearsal import STEP_S, FakeMotiveScene, RehearsalError
from common.arrays import FloatArray
from common.rotations import RigidPose, axis_angle_to_matrix, rotation_about_z
from daemon.clock import SimulatedClock
from protocol.headset import HeadsetPoseMessage, encode_headset_pose

#: Where the rehearsal's head sits in W (in front of a table-mounted arm, seated) [m].
HEAD_CENTRE_IN_WORLD_M = np.array([1.1, 0.3, 0.55])
HEAD_SPREAD_M = 0.15  # each pose is the centre plus up to this per axis [m]
HEAD_YAW_RAD = np.deg2rad(50.0)  # turned up to this about z, ...
HEAD_PITCH_RAD = np.deg2rad(25.0)  # ... and tilted up to this about y


@dataclass(frozen=True)
class HeadsetPoints:
    """Corresponding points of the procedure.

    Attributes:
        points_in_headset_world_m: (n, 3) the head's origin in W_AR, as the headset reported it, averaged [m].
        points_in_world_m: (n, 3) the same point in W, from Motive through ``motive_in_world``, averaged [m].
        frames_sent: frames decoded on each side.
    """

    points_in_headset_world_m: FloatArray
    points_in_world_m: FloatArray
    frames_sent: int


def head_poses(count: int, seed: int) -> list[RigidPose]:
    """``count`` seeded head poses in W around :data:`HEAD_CENTRE_IN_WORLD_M`, facing the arm (-x)."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(count):
        position = HEAD_CENTRE_IN_WORLD_M + rng.uniform(-HEAD_SPREAD_M, HEAD_SPREAD_M, 3)
        yaw = rotation_about_z(np.pi + rng.uniform(-HEAD_YAW_RAD, HEAD_YAW_RAD))
        pitch = axis_angle_to_matrix(np.array([0.0, rng.uniform(-HEAD_PITCH_RAD, HEAD_PITCH_RAD), 0.0]))
        poses.append(RigidPose(position, yaw @ pitch))
    return poses


class _FakeHeadset:
    """The headset's side: the head pose in W_AR, sent as the app sends it and decoded by the adapter."""

    def __init__(
        self, headset_world_in_world: RigidPose, noise_m: float, seed: int, clock: SimulatedClock
    ) -> None:
        self._world_in_headset_world = headset_world_in_world.inverse()
        self._noise_m = noise_m
        self._rng = np.random.default_rng(seed + 2)  # neither the poses' stream nor Motive's
        self._clock = clock
        self._frame_number = 0
        self.source = HoloLensBodySource(HoloLensConfig(), AdapterContext(now_s=clock.now))

    def measure(self, head_in_world: RigidPose) -> FloatArray:
        """One frame: the head's origin in W_AR as the adapter decoded it [m]."""
        head_in_headset_world = self._world_in_headset_world.compose(head_in_world)
        position = head_in_headset_world.position + self._rng.normal(0.0, self._noise_m, 3)
        self._frame_number += 1
        message = HeadsetPoseMessage(
            t_device_s=self._clock.now(),
            frame="unity_left_handed",
            position=tuple(position_right_handed_to_unity(position).tolist()),
            quat_xyzw=tuple(quat_right_handed_to_unity(head_in_headset_world.quat_xyzw).tolist()),
            frame_number=self._frame_number,
        )
        if not self.source.handle_payload(encode_headset_pose(message), self._clock.now()):
            raise RehearsalError(
                f"headset frame {self._frame_number} was dropped ({self.source.last_drop_reason})"
            )
        sample = self.source.latest(self._clock.now())
        assert sample is not None  # stored just above
        return np.asarray(sample.position_in_world, dtype=np.float64)


def collect_headset_points(
    poses: list[RigidPose],
    *,
    true_headset_world_in_world: RigidPose,
    motive_in_world: RigidPose,
    noise_m: float,
    seed: int,
    frames_per_pose: int,
) -> HeadsetPoints:
    """Hold the head at each of ``poses`` (in W) and pair the headset's points with Motive's."""
    clock = SimulatedClock()
    headset = _FakeHeadset(true_headset_world_in_world, noise_m, seed, clock)
    motive = FakeMotiveScene(motive_in_world, noise_m, seed, clock)
    in_headset_world, in_world = [], []
    for head_in_world in poses:
        headset_frames, motive_frames = [], []
        for _ in range(frames_per_pose):
            headset_frames.append(headset.measure(head_in_world))
            motive_frames.append(motive_in_world.transform_point(motive.measure(head_in_world)))
            clock.advance(STEP_S)
        in_headset_world.append(np.mean(headset_frames, axis=0))
        in_world.append(np.mean(motive_frames, axis=0))
    return HeadsetPoints(np.array(in_headset_world), np.array(in_world), len(poses) * frames_per_pose)
