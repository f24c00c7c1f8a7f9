"""The scene of one tick, built from the daemon's public messages alone: what the browser view draws.

:func:`build_scene` is pure: a decoded :class:`~protocol.state.StateMessage` (and the session's
message, when a session runs) in, a :class:`Scene` of named spheres, segments, boxes, frames and text
lines out. The robot's links come from the kinematic model at the state's joint positions
(:class:`RobotLinks`); the workspace and the keep-out boxes of a pseudo-inverse run come from the
daemon's configuration (:class:`FixedBoxes`), those of a QP run from the state's ``keep_out``.
Everything is in W [m]; colours are RGB 0-255. The headset draws the same things (the state
message's docstring): the light-blue desired sphere, the segment from the body marker to it, the red
effector sphere and the target with its tolerance sphere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from common.arrays import FloatArray
from daemon.config.models import Config
from daemon.control.robot_model import RobotModel
from protocol.session import SessionMessage
from protocol.state import StateMessage

Rgb = tuple[int, int, int]
Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]

DESIRED_RGB: Rgb = (110, 190, 255)
"""The desired point x*(t): light blue, as the headset shows it."""
EFFECTOR_RGB: Rgb = (230, 30, 30)
"""The effector: red."""
LINK_RGB: Rgb = (40, 180, 60)
"""The virtual link, from the body marker to the desired point: green."""
ROBOT_RGB: Rgb = (250, 170, 20)
"""The arm's links and joints: amber (no other object has that hue)."""
TARGET_RGB: Rgb = (220, 40, 220)
"""The current target and its tolerance sphere: magenta."""
WORKSPACE_RGB: Rgb = (170, 170, 170)
KEEP_OUT_RGB: Rgb = (150, 90, 200)

DESIRED_RADIUS_M = 0.02
EFFECTOR_RADIUS_M = 0.025
TARGET_CENTRE_RADIUS_M = 0.006
"""The target's centre, an opaque dot inside its translucent tolerance sphere."""
TOLERANCE_OPACITY = 0.35
KEEP_OUT_OPACITY = 0.2
ROBOT_JOINT_DIAMETER_M = 0.025
"""viser's point size, a joint's disc: smaller than the effector's sphere beside it."""
LINK_THICKNESS_M = 0.008
ROBOT_THICKNESS_M = 0.035
IDENTITY_QUAT_XYZW: Quaternion = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Sphere:
    name: str
    centre_in_world: Vector3
    radius_m: float
    rgb: Rgb
    opacity: float = 1.0


@dataclass(frozen=True)
class Segments:
    """Line segments ``points_in_world[i, 0] -> points_in_world[i, 1]`` (shape (n, 2, 3)) [m]."""

    name: str
    points_in_world: FloatArray
    rgb: Rgb
    thickness_m: float


@dataclass(frozen=True)
class Points:
    """Round points of one size at ``points_in_world`` (shape (n, 3)) [m]: one node for many."""

    name: str
    points_in_world: FloatArray
    rgb: Rgb
    diameter_m: float


@dataclass(frozen=True)
class Box:
    name: str
    centre_in_world: Vector3
    quat_xyzw: Quaternion
    half_extents_m: Vector3
    rgb: Rgb
    wireframe: bool
    opacity: float = 1.0


@dataclass(frozen=True)
class Frame:
    """A coordinate frame drawn as axes: the body marker's frame E_H."""

    name: str
    position_in_world: Vector3
    quat_xyzw: Quaternion


@dataclass(frozen=True)
class Scene:
    """Everything drawn for one tick; an object absent here is hidden (names are stable per object)."""

    spheres: tuple[Sphere, ...]
    segments: tuple[Segments, ...]
    points: tuple[Points, ...]
    boxes: tuple[Box, ...]
    frames: tuple[Frame, ...]
    text: tuple[str, ...]

    def names(self) -> set[str]:
        groups: Sequence[Sequence[Sphere | Segments | Points | Box | Frame]] = (
            self.spheres, self.segments, self.points, self.boxes, self.frames
        )  # fmt: skip
        return {item.name for group in groups for item in group}


class RobotLinks:
    """The arm's link frames in W at given joint positions, from the project's kinematic model.

    Args:
        model: the arm (its base placed in W as the daemon places it).
    """

    def __init__(self, model: RobotModel) -> None:
        self._model = model
        # A serial arm: the link frames in the URDF's order are the chain from the base to the tool.
        self._frame_ids = tuple(model.frame_id(name) for name in model.frame_names)

    @classmethod
    def from_config(cls, config: Config) -> RobotLinks:
        return cls(RobotModel.from_config(config.robot))

    @property
    def joint_count(self) -> int:
        return self._model.joint_count

    def points_in_world(self, joint_positions_rad: Sequence[float]) -> FloatArray:
        """The link frames' origins in W [m], base first: shape (n, 3)."""
        angles = np.asarray(joint_positions_rad, dtype=np.float64)
        points = self._model.frame_positions(angles, self._frame_ids)
        # Consecutive frames at one origin (a joint's two link frames) would draw nothing: keep one.
        kept = [points[0]]
        for point in points[1:]:
            if np.linalg.norm(point - kept[-1]) > 1e-6:
                kept.append(point)
        return np.array(kept)


@dataclass(frozen=True)
class FixedBoxes:
    """The configured boxes in W: the workspace (min, max corners) and the fixed keep-out boxes [m]."""

    workspace_min_m: Vector3
    workspace_max_m: Vector3
    keep_out_in_world: tuple[tuple[Vector3, Vector3], ...]

    @classmethod
    def from_config(cls, config: Config) -> FixedBoxes:
        safety = config.safety
        box = safety.workspace_box_in_world
        return cls(box.min_m, box.max_m, tuple((b.min_m, b.max_m) for b in safety.keep_out_boxes_in_world))


def _vector(values: Sequence[float] | FloatArray) -> Vector3:
    return (float(values[0]), float(values[1]), float(values[2]))


def _aligned_box(name: str, low: Vector3, high: Vector3, rgb: Rgb, wireframe: bool, opacity: float) -> Box:
    centre = _vector((np.add(low, high)) / 2.0)
    half = _vector((np.subtract(high, low)) / 2.0)
    return Box(name, centre, IDENTITY_QUAT_XYZW, half, rgb, wireframe, opacity)


def _boxes(state: StateMessage, fixed: FixedBoxes) -> list[Box]:
    boxes = [
        _aligned_box("/workspace", fixed.workspace_min_m, fixed.workspace_max_m, WORKSPACE_RGB, True, 1.0)
    ]
    if state.keep_out is not None:  # the QP servo's own boxes, a body box where the body now places it
        for box in state.keep_out.boxes:
            boxes.append(
                Box(
                    f"/keep_out/{box.kind}/{box.index}", box.center_in_world, box.quat_xyzw,
                    box.half_extents_m, KEEP_OUT_RGB, False, KEEP_OUT_OPACITY,
                )
            )  # fmt: skip
        return boxes
    for index, (low, high) in enumerate(fixed.keep_out_in_world):
        boxes.append(
            _aligned_box(f"/keep_out/fixed/{index}", low, high, KEEP_OUT_RGB, False, KEEP_OUT_OPACITY)
        )
    return boxes


def _robot(points_in_world: FloatArray) -> tuple[Segments, Points]:
    segments = np.stack([points_in_world[:-1], points_in_world[1:]], axis=1)
    # None at the last point, the effector frame: the effector's own sphere is drawn there. One node
    # for every joint: a frame then moves the arm with two messages, not one per joint.
    joints = Points("/robot/joints", points_in_world[:-1], ROBOT_RGB, ROBOT_JOINT_DIAMETER_M)
    return Segments("/robot/links", segments, ROBOT_RGB, ROBOT_THICKNESS_M), joints


def text_lines(
    state: StateMessage, session: SessionMessage | None, loop_rate_hz: float | None, dropped: int | None
) -> tuple[str, ...]:
    """The status panel: mode, status, the reasons acting, the last stop, trial and target, rates."""
    lines = [f"mode: {state.mode}", f"status: {state.status}"]
    lines.append(f"reasons: {', '.join(state.reasons) if state.reasons else 'none'}")
    if state.stop_reason is not None:
        lines.append(f"last stop: {state.stop_reason}")
    if session is not None:
        trial = session.trial_name or "none"
        lines.append(
            f"session: {session.phase}, trial {trial} ({session.trials_complete}/{session.trial_count})"
        )
    if session is not None and session.target_index is not None and session.target_count is not None:
        lines.append(f"target: {session.target_index + 1}/{session.target_count}")
    elif state.target is not None:
        lines.append(f"target: {state.target.index + 1}")
    else:
        lines.append("target: none")
    if state.target is not None:
        distance_m = float(
            np.linalg.norm(np.subtract(state.effector_position_in_world, state.target.position_in_world))
        )
        lines.append(f"distance to target: {100.0 * distance_m:.1f} cm")
    lines.append("loop rate: " + ("-" if loop_rate_hz is None else f"{loop_rate_hz:.0f} Hz"))
    lines.append(f"t: {state.t:.3f} s, tick {state.seq}")
    if dropped is not None:
        lines.append(f"states not drawn: {dropped}")
    return tuple(lines)


def build_scene(
    state: StateMessage,
    robot: RobotLinks,
    fixed: FixedBoxes,
    session: SessionMessage | None = None,
    loop_rate_hz: float | None = None,
    dropped: int | None = None,
) -> Scene:
    """The scene of one state message.

    Args:
        state: the tick to draw.
        robot: the arm's kinematics (its joint count must be the state's).
        fixed: the configured workspace and fixed keep-out boxes.
        session: the session's newest message, if a session runs (its trial and target count).
        loop_rate_hz: the daemon's tick rate as seen from the states [Hz]; None if not known yet.
        dropped: states the viewer received but did not draw (a live view); None for a recording.

    Raises:
        ValueError: the state's joints are not the model's.
    """
    if len(state.joint_positions) != robot.joint_count:
        raise ValueError(f"the state has {len(state.joint_positions)} joints, the model {robot.joint_count}")
    links, joints = _robot(robot.points_in_world(state.joint_positions))
    spheres = [
        Sphere("/effector", state.effector_position_in_world, EFFECTOR_RADIUS_M, EFFECTOR_RGB),
        Sphere("/desired", state.desired_position_in_world, DESIRED_RADIUS_M, DESIRED_RGB),
    ]
    segments = [links]
    frames: list[Frame] = []
    body = state.body_pose_in_world
    if body is not None:
        frames.append(Frame("/body", body.position, body.quat_xyzw))
        link = np.array([[body.position, state.desired_position_in_world]], dtype=np.float64)
        segments.append(Segments("/link", link, LINK_RGB, LINK_THICKNESS_M))
    if state.target is not None:
        centre = state.target.position_in_world
        spheres.append(Sphere("/target/centre", centre, TARGET_CENTRE_RADIUS_M, TARGET_RGB))
        spheres.append(
            Sphere("/target/tolerance", centre, state.target.radius, TARGET_RGB, TOLERANCE_OPACITY)
        )
    return Scene(
        spheres=tuple(spheres),
        segments=tuple(segments),
        points=(joints,),
        boxes=tuple(_boxes(state, fixed)),
        frames=tuple(frames),
        text=text_lines(state, session, loop_rate_hz, dropped),
    )


class TickRate:
    """The daemon's tick rate seen from its states: ticks (``seq``) per second of daemon time (``t``)
    over the last ``window_s`` [s]; it holds with a throttled publisher (``state_rate_hz``) too."""

    def __init__(self, window_s: float = 1.0) -> None:
        self._window_s = window_s
        self._samples: list[tuple[float, int]] = []

    def add(self, t_s: float, seq: int) -> float | None:
        """Take one state's time [s] and tick counter; return the rate [Hz] (None until two states)."""
        if self._samples and (t_s < self._samples[-1][0] or seq < self._samples[-1][1]):
            self._samples.clear()  # a new run, or a scrub backwards: start again
        self._samples.append((t_s, seq))
        while len(self._samples) > 2 and t_s - self._samples[1][0] >= self._window_s:
            self._samples.pop(0)
        (t0_s, seq0), (t1_s, seq1) = self._samples[0], self._samples[-1]
        return None if t1_s <= t0_s else (seq1 - seq0) / (t1_s - t0_s)
