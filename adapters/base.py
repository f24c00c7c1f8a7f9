"""The seams between the control loop and the outside world.

Each hardware or fake adapter implements one of these small protocols. Device threads (a NatNet
socket, a HID reader, a Zenoh callback) write into a :class:`LatestValue`; the control loop reads
each source once per tick with ``latest(now_s)``, so a tick sees one consistent snapshot and a
recording can replace the live sources (see ``daemon.sense``).

Time: every ``*_time_s`` / ``now_s`` here is the daemon's monotonic clock [s], never a sender's
stamp. A sample is stamped on receipt; a device's own stamp travels alongside for latency figures.
Frames: a pose source hands out poses already expressed in the world frame W (each adapter applies
its device's axis convention and the registration transform from the config).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar, runtime_checkable

import numpy as np

from common.arrays import FloatArray
from common.errors import BodylinkError


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One tracked body pose (thorax, head, ...) in the world frame W.

    Attributes:
        position_in_world: origin of the tracked frame E_H in W [m], shape (3,).
        quat_xyzw: orientation of E_H in W, unit quaternion (x, y, z, w).
        receive_time_s: daemon monotonic time when the sample was received [s].
        device_time_s: the sender's own stamp [s], for latency figures only (None if unknown).
        frame_number: the sender's frame counter (None if it has none).
    """

    position_in_world: FloatArray
    quat_xyzw: FloatArray
    receive_time_s: float
    device_time_s: float | None = None
    frame_number: int | None = None


@dataclass(frozen=True, slots=True)
class JoystickSample:
    """One 3D joystick reading, in the device's own axes (not yet mapped to W).

    Attributes:
        deflection: translation deflection per device axis, unitless, nominally -1..1, shape (3,).
        buttons: pressed state of each button, device order.
        receive_time_s: daemon monotonic time of the report that produced this value [s].
        rotation_deflection: rotation (twist) deflection about each device axis, right-handed, unitless,
            nominally -1..1, shape (3,); zeros for a device or a producer without rotations (and in
            recordings made before they were read). Used only with ``control.orientation.source: joystick``.
    """

    deflection: FloatArray
    buttons: tuple[bool, ...] = ()
    receive_time_s: float = 0.0
    rotation_deflection: FloatArray = field(default_factory=lambda: NO_ROTATION)


NO_ROTATION: FloatArray = np.zeros(3)
NO_ROTATION.setflags(write=False)  # one read-only zero serves every sample without rotations


@dataclass(frozen=True, slots=True)
class JointFeedback:
    """Measured joint state of the arm.

    Attributes:
        positions_rad: joint angles, joint_1 first [rad].
        velocities_rad_s: joint velocities [rad/s].
        receive_time_s: daemon monotonic time of the reading [s].
        fault: the robot's own fault description, or None when it reports none.
    """

    positions_rad: FloatArray
    velocities_rad_s: FloatArray
    receive_time_s: float
    fault: str | None = None


@dataclass(frozen=True, slots=True)
class RobotDescription:
    """What a robot adapter needs to know of the arm's model.

    Attributes:
        name: model name (``gen3``, ``jaco2``).
        lower_limits_rad / upper_limits_rad: position limits, -inf/+inf for continuous joints [rad].
        velocity_limits_rad_s: the model's joint speed limits [rad/s].
        start_joint_positions_rad: where a simulated arm starts [rad].
    """

    name: str
    lower_limits_rad: FloatArray
    upper_limits_rad: FloatArray
    velocity_limits_rad_s: FloatArray
    start_joint_positions_rad: FloatArray

    @property
    def joint_count(self) -> int:
        return len(self.velocity_limits_rad_s)


@dataclass(frozen=True, slots=True)
class GazeSample:
    """One gaze ray of the headset wearer, in the world frame W.

    Attributes:
        origin_in_world: where the ray starts [m], shape (3,).
        direction_in_world: where it points, unit length, shape (3,).
        receive_time_s: daemon monotonic time when the ray was received [s].
        device_time_s: the sender's own stamp [s], for latency figures only (None if unknown).
    """

    origin_in_world: FloatArray
    direction_in_world: FloatArray
    receive_time_s: float
    device_time_s: float | None = None


class AdapterError(BodylinkError):
    """Base of every adapter error; ``adapter`` names the adapter kind (for example ``natnet``)."""

    def __init__(self, adapter: str, message: str) -> None:
        super().__init__(f"{adapter}: {message}", adapter=adapter)
        self.adapter = adapter


class AdapterUnavailable(AdapterError):
    """A vendor library or system package the adapter needs is missing (the message says how to install)."""


class AdapterInitError(AdapterError):
    """The adapter could not connect to or configure its device."""


class AdapterOperationError(AdapterError):
    """The device failed while running (I/O error, robot fault)."""


@runtime_checkable
class Adapter(Protocol):
    """Lifecycle shared by every adapter: ``open()`` before the loop starts, ``close()`` on every exit."""

    def open(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class BodyPoseSource(Adapter, Protocol):
    """Where the body pose T_{W -> E_H} comes from (OptiTrack, headset, simulated operator)."""

    def latest(self, now_s: float) -> PoseSample | None:
        """The newest valid sample received up to ``now_s``, or None if there has been none."""
        ...

    def health(self, now_s: float) -> str | None:
        """None while the source works; else a short machine-readable reason (``"disconnected"``)."""
        ...


@runtime_checkable
class JoystickSource(Adapter, Protocol):
    """Where the joystick deflection comes from (SpaceMouse, bridge, simulated operator)."""

    def latest(self, now_s: float) -> JoystickSample | None:
        """The newest reading up to ``now_s``, or None if the device has said nothing yet."""
        ...

    def health(self, now_s: float) -> str | None:
        """None while the device works; else a reason such as ``"unplugged"`` or ``"stuck"``.

        A joystick at rest is silent: silence alone is not a fault, a non-zero value that stops
        being refreshed is.
        """
        ...


@runtime_checkable
class GazeSource(Adapter, Protocol):
    """Where the gaze ray comes from (a headset's eye tracking), for the attach gesture."""

    def latest(self, now_s: float) -> GazeSample | None:
        """The newest valid ray received up to ``now_s``, or None if there has been none."""
        ...

    def health(self, now_s: float) -> str | None:
        """None while the source works; else a short reason (``"no_headset"``, ``"tracking_lost"``)."""
        ...


@runtime_checkable
class RobotAdapter(Adapter, Protocol):
    """A joint-velocity-controlled arm (Kinova Gen3 over Kortex, Jaco 2, the fake robot)."""

    def read_feedback(self, now_s: float) -> JointFeedback:
        """Measured joint state at ``now_s``."""
        ...

    def send_joint_velocities(self, velocities_rad_s: FloatArray, now_s: float) -> None:
        """Command joint velocities [rad/s], joint_1 first. Stays in force until replaced or stopped."""
        ...

    def stop(self) -> None:
        """Zero every joint velocity now. Safe to call at any time, more than once."""
        ...


T = TypeVar("T")


@dataclass
class LatestValue(Generic[T]):
    """A thread-safe, latest-value-wins mailbox between a device thread and the control loop.

    A writer thread calls :meth:`put`; the loop calls :meth:`get` once per tick. Old values are
    overwritten, never queued, so a burst of delayed messages cannot be executed as a backlog.
    ``dropped`` counts messages a writer rejected (malformed, non-finite); it is reported in status.
    """

    _value: T | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)
    received: int = 0
    dropped: int = 0

    def put(self, value: T) -> None:
        with self._lock:
            self._value = value
            self.received += 1

    def count_dropped(self) -> None:
        with self._lock:
            self.dropped += 1

    def get(self) -> T | None:
        with self._lock:
            return self._value
