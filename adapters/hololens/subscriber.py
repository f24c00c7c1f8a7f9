"""The HoloLens 2 body-pose source: head poses from the headset app, received over Zenoh.

The adapter shares the daemon's Zenoh session (``context.zenoh_session()``) and declares two
subscribers on it:

- ``<prefix>/headset/pose``: each payload is decoded (``protocol.headset``), converted to the
  right-handed convention, registered into W and stamped with ``context.now_s()`` on receipt,
  then written to a :class:`LatestValue`. This runs on a Zenoh thread, so nothing may raise: a
  bad payload is dropped, counted, logged at a bounded rate and named in ``last_drop_reason``
  (:class:`adapters.zenoh_input.DropLog`).
- ``<prefix>/headset/alive`` (liveliness): whether a headset app is connected. Without a token
  :meth:`HoloLensBodySource.health` is ``"no_headset"``, so the daemon does not use the poses and
  refuses to arm on them. Its lease is 10 s, so a stop is decided on the age of the samples (the
  daemon's body timeout), never on this.

The headset's world W_AR moves when it re-localises; the app reports that (``world_anchor_id``,
``relocalization_count``) and :meth:`HoloLensBodySource.health` reports ``"relocalized"`` for
``relocalized_report_s``: the daemon decides whether to hold or re-anchor the link. The flag is
raised before the first sample in the new world is stored, so a loop that calls ``latest()`` and
then ``health()`` never uses a post-jump sample without also seeing the flag.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

from adapters.base import AdapterInitError, LatestValue, PoseSample
from adapters.hololens.config import HoloLensConfig
from adapters.hololens.frames import head_in_headset_world, tracked_frame_in_world
from adapters.registry import AdapterContext
from adapters.zenoh_input import DropLog, daemon_session, payload_callback, undeclare_quietly
from common.config_base import TransformConfig
from common.reasons import DropReason, Health
from common.rotations import RigidPose
from protocol.codec import MAX_PAYLOAD_BYTES
from protocol.headset import HeadsetCodecError, decode_headset_pose
from protocol.keys import Keys

ADAPTER = "hololens"


def _rigid_pose(transform: TransformConfig) -> RigidPose:
    return RigidPose.from_position_quat(transform.position_m, transform.quat_xyzw)


class HoloLensBodySource:
    """A :class:`adapters.base.BodyPoseSource` fed by the headset app's head pose.

    Args:
        config: registration and tracked-frame offset (see :class:`HoloLensConfig`).
        context: the daemon's clock, key prefix and shared Zenoh session.
    """

    def __init__(self, config: HoloLensConfig, context: AdapterContext) -> None:
        self._config = config
        self._context = context
        self._keys = Keys(context.key_prefix)
        self._headset_world_in_world = _rigid_pose(config.headset_world_in_world)
        self._tracked_frame_in_head = (
            None if config.tracked_frame_in_head is None else _rigid_pose(config.tracked_frame_in_head)
        )
        self._samples: LatestValue[PoseSample] = LatestValue()
        self._drops = DropLog(ADAPTER, self._samples.count_dropped, context.now_s)
        self._lock = threading.Lock()  # guards everything below, written from Zenoh threads
        self._alive_tokens: set[str] = set()
        self._tracking: str | None = None
        self._world_key: tuple[str | None, int | None] | None = None
        self._relocalized_time_s: float | None = None
        self._relocalizations = 0
        self._lost_poses = 0
        self._pose_subscriber: Any = None
        self._alive_subscriber: Any = None
        self._put_kind: Any = None

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self) -> None:
        """Declare the pose and liveliness subscribers on the daemon's Zenoh session.

        Raises:
            AdapterUnavailable: the ``eclipse-zenoh`` package is missing.
            AdapterInitError: the run has no Zenoh session, or a declaration failed.
        """
        if self._pose_subscriber is not None:
            return
        session, self._put_kind = daemon_session(self._context, ADAPTER, "the headset pose")
        on_pose = payload_callback(
            self._context.now_s,
            self._put_kind,
            MAX_PAYLOAD_BYTES,
            self.handle_payload,
            self._drops,
        )
        try:
            # history=True: a headset that connected before the daemon still counts as connected.
            self._alive_subscriber = session.liveliness().declare_subscriber(
                self._keys.headset_alive, self._on_alive, history=True
            )
            self._pose_subscriber = session.declare_subscriber(self._keys.headset_pose, on_pose)
        except Exception as error:  # zenoh.ZError and anything the binding raises
            self.close()
            raise AdapterInitError(ADAPTER, f"cannot subscribe to the headset: {error}") from error

    def close(self) -> None:
        """Undeclare the subscribers (the session is the daemon's: it stays open). Idempotent."""
        undeclare_quietly(self._pose_subscriber, self._alive_subscriber)
        self._pose_subscriber = None
        self._alive_subscriber = None

    # -- BodyPoseSource ----------------------------------------------------------------------

    def latest(self, now_s: float) -> PoseSample | None:
        """The newest valid head pose in W (E_H with the configured offset), or None before the first."""
        return self._samples.get()

    def health(self, now_s: float) -> str | None:
        """None, or ``"no_headset"``, ``"tracking_lost"`` or ``"relocalized"`` (in that precedence).

        Args:
            now_s: the daemon's monotonic time [s]; ``"relocalized"`` lasts ``relocalized_report_s``.
        """
        with self._lock:
            if not self._alive_tokens:
                return Health.NO_HEADSET
            if self._tracking == "lost":
                return Health.TRACKING_LOST
            if (
                self._relocalized_time_s is not None
                and now_s - self._relocalized_time_s < self._config.relocalized_report_s
            ):
                return Health.RELOCALIZED
            return None

    # -- status figures ------------------------------------------------------------------------

    @property
    def received(self) -> int:
        """Poses stored so far."""
        return self._samples.received

    @property
    def dropped(self) -> int:
        """Payloads rejected so far (malformed, oversized, non-finite, non-unit quaternion)."""
        return self._samples.dropped

    @property
    def last_drop_reason(self) -> str | None:
        """Why the newest rejected payload was dropped (``wrong_type:position``, ``invalid_json``,
        ``oversized``; see :class:`common.reasons.DropReason`), None before the first drop."""
        return self._drops.last_reason

    @property
    def lost_poses(self) -> int:
        """Valid messages not used because the headset said its tracking was lost."""
        with self._lock:
            return self._lost_poses

    @property
    def relocalizations(self) -> int:
        """Changes of the headset's world frame seen so far."""
        with self._lock:
            return self._relocalizations

    @property
    def headset_connected(self) -> bool:
        """Whether a headset app's liveliness token is present (status only, lease 10 s)."""
        with self._lock:
            return bool(self._alive_tokens)

    # -- receiving -----------------------------------------------------------------------------

    def handle_payload(self, payload: bytes, receive_time_s: float) -> bool:
        """Decode, convert and store one pose payload; drop and count it if it is bad.

        Args:
            payload: the message bytes as received.
            receive_time_s: daemon monotonic time of receipt [s].

        Returns:
            True if a sample was stored.
        """
        try:
            message = decode_headset_pose(payload)
        except HeadsetCodecError as error:
            self._drops.drop(error.reason, str(error))
            return False
        with self._lock:
            self._tracking = message.tracking
            world_key = (message.world_anchor_id, message.relocalization_count)
            # A message without either field says nothing about its world: keep the last one known.
            if world_key != (None, None):
                if self._world_key is not None and world_key != self._world_key:
                    self._relocalizations += 1
                    self._relocalized_time_s = receive_time_s
                self._world_key = world_key
            if message.tracking == "lost":
                self._lost_poses += 1
                return False
        pose_in_world = tracked_frame_in_world(
            head_in_headset_world(message.position, message.quat_xyzw, message.frame),
            self._headset_world_in_world,
            self._tracked_frame_in_head,
        )
        # Composed as rotations, the pose's quaternion is unit; the sample keeps the headset's own norm,
        # so the body guard judges it by the one rule every pose source goes through.
        quat_xyzw = pose_in_world.quat_xyzw * math.sqrt(sum(value * value for value in message.quat_xyzw))
        if not (np.all(np.isfinite(pose_in_world.position)) and np.all(np.isfinite(quat_xyzw))):
            self._drops.drop(DropReason.NON_FINITE, "the pose is not finite once registered into W")
            return False
        self._samples.put(
            PoseSample(
                position_in_world=pose_in_world.position,
                quat_xyzw=quat_xyzw,
                receive_time_s=receive_time_s,
                device_time_s=message.t_device_s,
                frame_number=message.frame_number,
            )
        )
        return True

    def _on_alive(self, sample: Any) -> None:
        # Runs on a Zenoh thread. One app per key is the supported case; a set keeps repeated
        # reports of the same token (history and live) idempotent.
        try:
            key = str(sample.key_expr)
            with self._lock:
                if sample.kind == self._put_kind:
                    self._alive_tokens.add(key)
                else:
                    self._alive_tokens.discard(key)
        except Exception:
            pass  # status only; never raise in a Zenoh thread


def create(config: HoloLensConfig, context: AdapterContext) -> HoloLensBodySource:
    """Registry factory: the adapter, not yet opened (the daemon calls ``open()``)."""
    return HoloLensBodySource(config, context)
