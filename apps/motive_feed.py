"""A simulated participant standing in the fake Motive volume: its thorax streamed over NatNet.

:class:`OperatorMotiveFeed` makes a :class:`~adapters.natnet.fake_motive.FakeMotiveServer` send the
thorax pose of a :class:`~apps.participant.operator.SimulatedOperator` as Motive would: in Motive's
own Y-up frame, at a fixed rate, from a thread. The pose the operator holds in W is taken back
through the exact inverse of what the NatNet adapter applies (the configured ``motive_in_world``
registration, then the Y-up -> Z-up axes), so the daemon's NatNet body source sees the operator's
thorax where the operator believes it stands.

The participant watches the daemon like a headset wearer: hand every state message to
:meth:`OperatorMotiveFeed.observe` (register it with ``daemon.pipeline.displays.append(...)``) or
every ``<prefix>/state`` payload to :meth:`OperatorMotiveFeed.observe_payload` (a Zenoh
subscriber's callback). Both only queue the message: the operator is touched by the feed thread
alone, so its (not thread-safe) dynamics need no lock and the daemon loop never waits for it.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from adapters.natnet.config import NatNetConfig
from adapters.natnet.fake_motive import FakeMotiveServer, FakeRigidBody
from adapters.natnet.frames import Registration
from apps.participant.operator import SimulatedOperator
from common.rotations import Quat, Vec3, quat_multiply
from protocol.state import StateMessage, decode_state

logger = logging.getLogger(__name__)

DEFAULT_RATE_HZ = 240.0  # a common Motive frame rate
DEFAULT_BODY_NAME = "thorax"
DEFAULT_BODY_ID = 1
SENT_POSES_KEPT = 2048  # frames whose pose in W is remembered (8 s at 240 Hz)


def world_pose_to_motive(
    position_in_world_m: object, quat_in_world_xyzw: object, registration: Registration
) -> tuple[Vec3, Quat]:
    """A pose in W -> the same pose as Motive streams it (Y up): the inverse of
    :func:`adapters.natnet.frames.motive_pose_in_world`.

    Undoes the registration (``p_zup = R^T (p_W - t)``, ``q_zup = conj(q_reg) * q_W``), then the
    axes (Z-up ``(x, y, z)`` -> Y-up ``(x, z, -y)``; quaternion ``(qx, qy, qz, qw)`` ->
    ``(qx, qz, -qy, qw)``, the exact component map). The identity registration is undone bit for bit.

    Args:
        position_in_world_m: position in W [m].
        quat_in_world_xyzw: orientation in W, unit quaternion (x, y, z, w).
        registration: the pose of the (Z-up) Motive frame in W, as the adapter applies it.

    Returns:
        Position [m] and quaternion (x, y, z, w) in Motive's Y-up frame.
    """
    position = np.asarray(position_in_world_m, dtype=np.float64).reshape(3)
    quat = np.asarray(quat_in_world_xyzw, dtype=np.float64).reshape(4)
    position_zup = registration.rotation.T @ (position - registration.position_m)
    qx, qy, qz, qw = registration.quat_xyzw
    quat_zup = quat_multiply(np.array([-qx, -qy, -qz, qw]), quat)
    x, y, z = position_zup
    ax, ay, az, aw = quat_zup
    return np.array([x, z, -y]), np.array([ax, az, -ay, aw])


class OperatorMotiveFeed:
    """Streams a simulated operator's thorax through a fake Motive server.

    The feed adds its rigid body to the server at once (untracked, so Motive's model definitions
    list it before the operator has arrived). Every frame period it hands the queued state messages
    to the operator, asks for the thorax pose at ``now_s()``, and sends one frame with that pose;
    while the operator has no pose yet (it arrives with the first state it sees) the body is sent
    with its tracking flag clear, as Motive sends an occluded body.

    Args:
        operator: the participant; only the feed thread uses it once :meth:`start` is called.
        server: a started fake Motive server (the caller starts and stops it).
        now_s: the daemon's clock [s]: the operator's time line is the one of the states it sees.
        registration: the ``motive_in_world`` the daemon's NatNet adapter is configured with.
        rate_hz: frames per second [Hz].
        rigid_body_id: streaming id of the thorax body.
        rigid_body_name: its asset name.
    """

    def __init__(
        self,
        operator: SimulatedOperator,
        server: FakeMotiveServer,
        now_s: Callable[[], float],
        registration: Registration | None = None,
        *,
        rate_hz: float = DEFAULT_RATE_HZ,
        rigid_body_id: int = DEFAULT_BODY_ID,
        rigid_body_name: str = DEFAULT_BODY_NAME,
    ) -> None:
        if rate_hz <= 0.0:
            raise ValueError("rate_hz must be > 0")
        self.operator = operator
        self.server = server
        self.registration = registration if registration is not None else Registration()
        self.rate_hz = rate_hz
        self.rigid_body_id = rigid_body_id
        self._now_s = now_s
        self._states: queue.SimpleQueue[StateMessage] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # Written by the feed thread only (and by observe_payload for the malformed count).
        self.frames_sent = 0
        self.frames_tracked = 0
        self.states_seen = 0
        self.states_malformed = 0
        self.send_errors = 0
        self.error: BaseException | None = None
        self._sent_lock = threading.Lock()
        self._sent_in_world: OrderedDict[int, tuple[Vec3, Quat]] = OrderedDict()
        server.set_body(FakeRigidBody(rigid_body_id, rigid_body_name, tracking_valid=False))

    @classmethod
    def for_config(
        cls,
        operator: SimulatedOperator,
        server: FakeMotiveServer,
        now_s: Callable[[], float],
        config: NatNetConfig,
        *,
        rate_hz: float = DEFAULT_RATE_HZ,
    ) -> OperatorMotiveFeed:
        """A feed that matches a NatNet adapter config: its body selector and its registration."""
        registration = Registration(config.motive_in_world.position_m, config.motive_in_world.quat_xyzw)
        return cls(
            operator,
            server,
            now_s,
            registration,
            rate_hz=rate_hz,
            rigid_body_id=config.rigid_body_id if config.rigid_body_id is not None else DEFAULT_BODY_ID,
            rigid_body_name=config.rigid_body_name or DEFAULT_BODY_NAME,
        )

    # -- what the participant sees (any thread) -------------------------------------------------

    def observe(self, state: StateMessage) -> None:
        """Queue one state message for the operator (a ``pipeline.displays`` callback)."""
        self._states.put(state)

    def observe_payload(self, payload: bytes) -> None:
        """Queue one ``<prefix>/state`` payload (JSON); a malformed one is counted and dropped."""
        try:
            state = decode_state(payload)
        except ValueError:  # pydantic's ValidationError is a ValueError
            self.states_malformed += 1
            return
        self._states.put(state)

    def pose_sent_in_world(self, frame_number: int) -> tuple[Vec3, Quat] | None:
        """The operator's thorax pose in W (position [m], quat_xyzw) that frame ``frame_number``
        carried, if it was tracked and is among the last :data:`SENT_POSES_KEPT` frames."""
        with self._sent_lock:
            return self._sent_in_world.get(frame_number)

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self) -> OperatorMotiveFeed:
        """Start streaming from a thread; returns self."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="operator-motive-feed", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop and join the thread (the server is left running)."""
        thread = self._thread
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout=2.0)
        if thread.is_alive():
            logger.warning("operator feed: thread did not stop in time")
        self._thread = None

    def __enter__(self) -> OperatorMotiveFeed:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- one frame (feed thread) ----------------------------------------------------------------

    def send_once(self) -> None:
        """Give the operator what it has seen, then send one frame with its thorax pose now.

        Called by the feed thread; a test may call it directly instead of :meth:`start`.
        """
        while True:
            try:
                state = self._states.get_nowait()
            except queue.Empty:
                break
            self.operator.observe(state)
            self.states_seen += 1
        sample = self.operator.body_pose(self._now_s())
        if sample is None:
            self.server.update_body(self.rigid_body_id, tracking_valid=False)
        else:
            position_yup, quat_yup = world_pose_to_motive(
                sample.position_in_world, sample.quat_xyzw, self.registration
            )
            self.server.update_body(
                self.rigid_body_id,
                position_m=(float(position_yup[0]), float(position_yup[1]), float(position_yup[2])),
                quat_xyzw=(float(quat_yup[0]), float(quat_yup[1]), float(quat_yup[2]), float(quat_yup[3])),
                tracking_valid=True,
            )
        try:
            frame = self.server.send_frame()
        except OSError as error:  # the server was stopped under us, or the network said no
            self.send_errors += 1
            logger.debug("operator feed: send failed: %s", error)
            return
        self.frames_sent += 1
        if sample is not None:
            self.frames_tracked += 1
            with self._sent_lock:
                self._sent_in_world[frame.frame_number] = (sample.position_in_world, sample.quat_xyzw)
                while len(self._sent_in_world) > SENT_POSES_KEPT:
                    self._sent_in_world.popitem(last=False)

    def _run(self) -> None:
        # Motive's cameras run on a fixed grid: absolute deadlines, no drift after a late frame.
        period_s = 1.0 / self.rate_hz
        next_s = time.monotonic()
        while not self._stop.wait(max(0.0, next_s - time.monotonic())):
            try:
                self.send_once()
            except Exception as error:  # a bug must not vanish with the thread: keep it for the caller
                logger.exception("operator feed: stopped by an error")
                self.error = error
                return
            next_s += period_s
            # After a long stall, restart the grid rather than bursting frames to catch up.
            next_s = max(next_s, time.monotonic() - period_s)
