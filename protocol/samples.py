"""The ``<prefix>/input/{body,joystick}/<name>`` messages: input samples relayed by a bridge process.

An input adapter (NatNet toward the Motive PC, the SpaceMouse, ...) can run in a bridge process on
another machine (``bodylink bridge``). The bridge publishes each new sample of its adapter as one
JSON message (UTF-8); the daemon's ``zenoh`` input adapter (``adapters.bridge``) receives it.

- :class:`BodySampleMessage`: a body pose, already in the world frame W (the bridge's adapter has
  applied its device's axes and the registration from the bridge's config).
- :class:`JoystickSampleMessage`: a joystick deflection in the device's own axes (the daemon maps
  them to W with its ``inputs.joystick_mapping``), and optionally its rotations about those axes
  (``rotation_deflection``; absent or null: none, as from a bridge that predates them).

Time: ``t_sender_s`` is the bridge's monotonic clock when its adapter received the sample [s]. The
two machines' clocks are unrelated, so the daemon stamps every message on receipt and uses
``t_sender_s`` for latency figures only, never for the age of a sample.

Example::

    {"schema_version": 1, "t_sender_s": 5120.0134, "frame_number": 88412,
     "position_in_world": [0.9, -0.1, 1.3], "quat_xyzw": [0.0, 0.0, 0.5, 0.8660254], "health": null}

Strict, as every inbound message (``protocol.codec.InboundMessage``): ``"0.1"`` is not a number and
``1`` is not ``true``; ``""`` for ``health`` means "not given" (null), as a Unity sender writes it.

This module imports only pydantic (and the standard library), so a third-party bridge can use it alone.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, TypeVar

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from common.reasons import DropReason
from protocol.codec import (
    EMPTY_IS_NONE,
    QUAT_NORM_TOLERANCE,
    CodecError,
    ExactInt,
    InboundMessage,
    check_pose_geometry,
    decode_bounded,
)

SCHEMA_VERSION: Literal[1] = 1
DEFLECTION_LIMIT = 1.5
"""Largest accepted deflection per axis: nominally -1..1, a little headroom for devices that
overshoot (the daemon clips to -1..1); beyond is garbage."""
MAX_BUTTONS = 64
HEALTH_PATTERN = r"^[A-Za-z0-9_.:\-]+$"
HEALTH_MAX_LENGTH = 64

Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]
Health = Annotated[
    str | None,
    Field(
        min_length=1,
        max_length=HEALTH_MAX_LENGTH,
        pattern=HEALTH_PATTERN,
        description="the bridge adapter's own health reason (e.g. 'occluded'); null or '': it works",
    ),
    EMPTY_IS_NONE,  # last: the length and pattern apply to every other string
]


class SampleCodecError(CodecError):
    """A payload that is not a valid bridged sample (malformed, oversized, non-finite, ...);
    ``reason`` says why (``wrong_type:deflection``)."""


class BodySampleMessage(InboundMessage):
    """One body pose (the tracked frame E_H in W), as the bridge's adapter produced it."""

    schema_version: ExactInt[Literal[1]] = SCHEMA_VERSION
    t_sender_s: float = Field(
        description="the bridge's monotonic clock when its adapter received the sample [s] (latency only)"
    )
    frame_number: int | None = Field(
        default=None, ge=0, description="the device's frame counter (NatNet frame number); null: none"
    )
    position_in_world: Vector3 = Field(description="origin of E_H in W [m]")
    quat_xyzw: Quaternion = Field(
        description=f"orientation of E_H in W, (x, y, z, w), norm within {QUAT_NORM_TOLERANCE} of 1"
    )
    health: Health = None

    @model_validator(mode="after")
    def _geometry_is_sane(self) -> BodySampleMessage:
        check_pose_geometry("position_in_world", self.position_in_world, self.quat_xyzw)
        return self


class JoystickSampleMessage(InboundMessage):
    """One joystick reading in the device's own axes, as the bridge's adapter produced it."""

    schema_version: ExactInt[Literal[1]] = SCHEMA_VERSION
    t_sender_s: float = Field(
        description="the bridge's monotonic clock when its adapter received the reading [s] (latency only)"
    )
    deflection: Vector3 = Field(
        description=f"deflection per device axis, unitless, nominally -1..1, at most {DEFLECTION_LIMIT}"
    )
    buttons: tuple[bool, ...] = Field(
        default=(), max_length=MAX_BUTTONS, description="pressed state of each button, device order"
    )
    health: Health = None
    rotation_deflection: Vector3 | None = Field(
        default=None,
        description="right-handed rotation (twist) deflection about each device axis, unitless, nominally "
        f"-1..1, at most {DEFLECTION_LIMIT}; null: the device reports none (zeros)",
    )

    @model_validator(mode="after")
    def _deflection_is_sane(self) -> JoystickSampleMessage:
        vectors = (("deflection", self.deflection), ("rotation_deflection", self.rotation_deflection))
        for field, values in vectors:
            if values is not None and any(abs(value) > DEFLECTION_LIMIT for value in values):
                raise PydanticCustomError(
                    DropReason.OUT_OF_RANGE.value,
                    "{field} {deflection} is beyond {limit}",
                    {"field": field, "deflection": list(values), "limit": DEFLECTION_LIMIT},
                )
        return self


SampleMessage = BodySampleMessage | JoystickSampleMessage
M = TypeVar("M", BodySampleMessage, JoystickSampleMessage)


def encode_sample(message: SampleMessage) -> bytes:
    """JSON bytes (UTF-8) of a body or joystick sample message."""
    return message.model_dump_json().encode()


def _decode(model: type[M], payload: bytes | bytearray | memoryview | str) -> M:
    return decode_bounded(model, payload, SampleCodecError, model.__name__)


def decode_body_sample(payload: bytes | bytearray | memoryview | str) -> BodySampleMessage:
    """Parse and validate a body sample message.

    Args:
        payload: the JSON text, bytes or str, at most ``MAX_PAYLOAD_BYTES``.

    Returns:
        The validated message (its quaternion within ``QUAT_NORM_TOLERANCE`` of unit norm, not
        yet normalised).

    Raises:
        SampleCodecError: on any oversized, non-UTF-8, malformed or invalid payload (the only
            exception this function raises).
    """
    return _decode(BodySampleMessage, payload)


def decode_joystick_sample(payload: bytes | bytearray | memoryview | str) -> JoystickSampleMessage:
    """Parse and validate a joystick sample message.

    Args:
        payload: the JSON text, bytes or str, at most ``MAX_PAYLOAD_BYTES``.

    Returns:
        The validated message.

    Raises:
        SampleCodecError: on any oversized, non-UTF-8, malformed or invalid payload (the only
            exception this function raises).
    """
    return _decode(JoystickSampleMessage, payload)


def body_sample_schema() -> dict[str, Any]:
    """The JSON schema of :class:`BodySampleMessage` (for ``bodylink schema``)."""
    return BodySampleMessage.model_json_schema()


def joystick_sample_schema() -> dict[str, Any]:
    """The JSON schema of :class:`JoystickSampleMessage` (for ``bodylink schema``)."""
    return JoystickSampleMessage.model_json_schema()
