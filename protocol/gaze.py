"""The ``<prefix>/headset/gaze`` message: where the headset wearer looks (JSON, UTF-8).

A headset with eye tracking (HoloLens 2: ``CoreServices.InputSystem.EyeGazeProvider``, its
``GazeOrigin`` and ``GazeDirection``) publishes the gaze ray in its own world frame W_AR, about once
per rendered frame, in the same axis conventions as the head pose (``protocol.headset``). The
daemon registers it into W with the headset's registration and uses it for one thing: the attach
gesture, a dwell of the gaze on the effector (``control.attach``).

Example::

    {"schema_version": 1, "t_device_s": 1234.5678, "frame": "unity_left_handed",
     "origin": [0.1, 1.6, 0.3], "direction": [0.0, -0.2, 0.98], "tracking": "tracked"}

``direction`` need not be unit length (a single-precision vector from Unity rarely is), but it must be
finite and longer than :data:`MIN_DIRECTION_NORM`; the daemon normalises it. A ``tracking`` of
``lost`` (the eyes are not tracked: closed, out of view, calibration lost) says the ray means
nothing: it is never used, and a dwell under way starts again.

Like ``protocol.headset``, it needs only pydantic and ``protocol.codec``, so AR tooling can use it alone.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from common.reasons import DropReason
from protocol.codec import POSITION_LIMIT_M, CodecError, EmptyIsNone, ExactInt, InboundMessage, decode_bounded
from protocol.headset import HeadsetFrame, TrackingState, Vector3

SCHEMA_VERSION: Literal[1] = 1
MIN_DIRECTION_NORM = 1e-3
"""A shorter direction has no meaningful heading (a zeroed vector from a lost eye tracker)."""


class GazeCodecError(CodecError):
    """A gaze payload that is not a valid :class:`HeadsetGazeMessage`; ``reason`` says why."""


class HeadsetGazeMessage(InboundMessage):
    """One gaze ray of the headset wearer, in the headset's world frame W_AR."""

    schema_version: ExactInt[Literal[1]] = SCHEMA_VERSION
    t_device_s: float = Field(description="the headset's own stamp of this ray [s] (its clock)")
    frame: HeadsetFrame = Field(
        description="axis convention of origin and direction: unity_left_handed (X right, Y up, Z forward) "
        "or right_handed_z_up (x forward, y left, z up)"
    )
    origin: Vector3 = Field(description="where the ray starts (between the eyes) in W_AR [m]")
    direction: Vector3 = Field(
        description=f"where it points in W_AR, any length above {MIN_DIRECTION_NORM} (normalised on receipt)"
    )
    tracking: EmptyIsNone[TrackingState] = Field(
        default=None, description="eye tracking state; a 'lost' ray is not used; null or '': tracked"
    )
    frame_number: int | None = Field(default=None, ge=0, description="the app's frame counter")

    @model_validator(mode="after")
    def _geometry_is_sane(self) -> HeadsetGazeMessage:
        if any(abs(value) > POSITION_LIMIT_M for value in self.origin):
            raise PydanticCustomError(
                DropReason.OUT_OF_RANGE.value,
                "origin {origin} is beyond {limit_m} m",
                {"origin": list(self.origin), "limit_m": POSITION_LIMIT_M},
            )
        norm = math.sqrt(sum(value * value for value in self.direction))
        if not norm > MIN_DIRECTION_NORM:  # not > : NaN is refused too
            raise PydanticCustomError(
                DropReason.OUT_OF_RANGE.value,
                "direction {direction} is shorter than {minimum}",
                {"direction": list(self.direction), "minimum": MIN_DIRECTION_NORM},
            )
        return self


def encode_headset_gaze(message: HeadsetGazeMessage) -> bytes:
    """JSON bytes (UTF-8) of a gaze message."""
    return message.model_dump_json().encode()


def decode_headset_gaze(payload: bytes | bytearray | memoryview | str) -> HeadsetGazeMessage:
    """Parse and validate a gaze message.

    Raises:
        GazeCodecError: on any oversized, non-UTF-8, malformed or invalid payload (the only exception
            this function raises).
    """
    return decode_bounded(HeadsetGazeMessage, payload, GazeCodecError, "gaze ray")


def headset_gaze_schema() -> dict[str, Any]:
    """The JSON schema of :class:`HeadsetGazeMessage` (for ``bodylink schema`` and the headset app)."""
    return HeadsetGazeMessage.model_json_schema()
