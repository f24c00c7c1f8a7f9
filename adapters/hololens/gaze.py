"""The HoloLens 2 gaze source: the wearer's gaze rays from the headset app, received over Zenoh.

The adapter shares the daemon's Zenoh session (``context.zenoh_session()``) and subscribes to
``<prefix>/headset/gaze`` (``protocol.gaze``). Each payload is decoded, converted to right-handed
axes, registered into W (``headset_world_in_world``, the head pose's registration), its direction
normalised, stamped with ``context.now_s()`` on receipt and written to a :class:`LatestValue`. It runs
on a Zenoh thread, so nothing may raise: a bad payload is dropped, counted, logged at a bounded rate
and named in ``last_drop_reason``, as every Zenoh input is (:class:`adapters.zenoh_input.DropLog`).

A ray the app marks ``tracking: lost`` is counted in :attr:`HoloLensGazeSource.lost_rays` and not
stored, and :meth:`HoloLensGazeSource.health` says ``tracking_lost`` until a tracked ray comes: the
gesture then uses no ray, and a dwell under way starts again. Age is the daemon's to judge
(``control.attach.pointer_max_age_s``), on the receipt time.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from adapters.base import GazeSample, LatestValue
from adapters.hololens.config import HoloLensGazeConfig
from adapters.hololens.frames import position_unity_to_right_handed
from adapters.registry import AdapterContext
from adapters.zenoh_input import DropLog, declare_payload_subscriber, undeclare_quietly
from common.reasons import DropReason, Health
from common.rotations import RigidPose
from protocol.gaze import GazeCodecError, decode_headset_gaze
from protocol.keys import Keys

ADAPTER = "hololens gaze"


class HoloLensGazeSource:
    """A :class:`adapters.base.GazeSource` fed by the headset app's gaze rays.

    Args:
        config: the registration of the headset's world into W.
        context: the daemon's clock, key prefix and shared Zenoh session.
    """

    def __init__(self, config: HoloLensGazeConfig, context: AdapterContext) -> None:
        registration = config.headset_world_in_world
        self._headset_world_in_world = RigidPose.from_position_quat(
            registration.position_m, registration.quat_xyzw
        )
        self._context = context
        self._keys = Keys(context.key_prefix)
        self._rays: LatestValue[GazeSample] = LatestValue()
        self._drops = DropLog(ADAPTER, self._rays.count_dropped, context.now_s)
        self._lock = threading.Lock()  # guards the two below, written from Zenoh threads
        self._tracking_lost = False
        self._lost_rays = 0
        self._subscriber: Any = None

    def open(self) -> None:
        """Declare the gaze subscriber on the daemon's Zenoh session.

        Raises:
            AdapterUnavailable: the ``eclipse-zenoh`` package is missing.
            AdapterInitError: the run has no Zenoh session, or the declaration failed.
        """
        if self._subscriber is None:
            self._subscriber = declare_payload_subscriber(
                self._context, ADAPTER, self._keys.headset_gaze, self.handle_payload, self._drops
            )

    def close(self) -> None:
        """Undeclare the subscriber (the session is the daemon's: it stays open). Idempotent."""
        undeclare_quietly(self._subscriber)
        self._subscriber = None

    def latest(self, now_s: float) -> GazeSample | None:
        """The newest tracked gaze ray in W, or None before the first."""
        return self._rays.get()

    def health(self, now_s: float) -> str | None:
        """None, or ``tracking_lost`` while the newest ray said the eyes are not tracked."""
        with self._lock:
            return Health.TRACKING_LOST if self._tracking_lost else None

    @property
    def dropped(self) -> int:
        """Payloads rejected so far (malformed, oversized, non-finite, a zero direction)."""
        return self._rays.dropped

    @property
    def last_drop_reason(self) -> str | None:
        """Why the newest rejected payload was dropped, None before the first drop."""
        return self._drops.last_reason

    @property
    def lost_rays(self) -> int:
        """Valid messages not used because the headset said its eye tracking was lost."""
        with self._lock:
            return self._lost_rays

    def handle_payload(self, payload: bytes, receive_time_s: float) -> bool:
        """Decode, convert and store one gaze payload; drop and count it if it is bad.

        Returns:
            True if a ray was stored.
        """
        try:
            message = decode_headset_gaze(payload)
        except GazeCodecError as error:
            self._drops.drop(error.reason, str(error))
            return False
        with self._lock:
            self._tracking_lost = message.tracking == "lost"
            if self._tracking_lost:
                self._lost_rays += 1
                return False
        origin, direction = np.array(message.origin, dtype=np.float64), np.array(message.direction)
        if message.frame == "unity_left_handed":
            # A direction converts as a position does: the axis change is linear, with no offset.
            origin = position_unity_to_right_handed(origin)
            direction = position_unity_to_right_handed(direction)
        registration = self._headset_world_in_world
        origin_in_world = registration.rotation @ origin + registration.position
        direction_in_world = registration.rotation @ direction
        norm = float(np.linalg.norm(direction_in_world))
        if not (np.all(np.isfinite(origin_in_world)) and np.isfinite(norm) and norm > 0.0):
            self._drops.drop(DropReason.NON_FINITE, "the ray is not finite once registered into W")
            return False
        self._rays.put(
            GazeSample(origin_in_world, direction_in_world / norm, receive_time_s, message.t_device_s)
        )
        return True


def create(config: HoloLensGazeConfig, context: AdapterContext) -> HoloLensGazeSource:
    """Registry factory: the adapter, not yet opened (the daemon calls ``open()``)."""
    return HoloLensGazeSource(config, context)
