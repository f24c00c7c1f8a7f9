"""Limits and the bounded JSON decoder shared by every message bodylink accepts from a peer.

Imports only pydantic and the standard library, like the rest of ``protocol/``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

from pydantic import BaseModel, ValidationError

MAX_PAYLOAD_BYTES = 64 * 1024
"""Larger payloads are rejected before parsing: a pose or sample message is about 200 bytes."""
QUAT_NORM_TOLERANCE = 0.01
"""A quaternion whose norm is further than this from 1 is rejected, not normalised: it is corrupt."""
POSITION_LIMIT_M = 1000.0
"""Largest accepted coordinate [m]: no tracked body or headset in a lab is further from the origin."""

M = TypeVar("M", bound=BaseModel)


def check_pose_geometry(field: str, position: Sequence[float], quat_xyzw: Sequence[float]) -> None:
    """Raise ``ValueError`` for a coordinate beyond ``POSITION_LIMIT_M`` or a quaternion norm
    further than ``QUAT_NORM_TOLERANCE`` from 1 (for use in a model validator)."""
    if any(abs(value) > POSITION_LIMIT_M for value in position):
        raise ValueError(f"{field} {list(position)} is beyond {POSITION_LIMIT_M} m")
    norm = math.sqrt(sum(value * value for value in quat_xyzw))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise ValueError(f"quat_xyzw norm {norm:.4f} is not within {QUAT_NORM_TOLERANCE} of 1")


def decode_bounded(
    model: type[M], payload: bytes | bytearray | memoryview | str, error: type[ValueError], what: str
) -> M:
    """Parse and validate ``payload`` as ``model``; every failure raises ``error`` and nothing else.

    Args:
        model: the message model.
        payload: the JSON text, bytes or str, at most ``MAX_PAYLOAD_BYTES``.
        error: the codec's own error type.
        what: the message's name in error texts (``"head pose"``).
    """
    size = len(payload.encode()) if isinstance(payload, str) else len(payload)
    if size > MAX_PAYLOAD_BYTES:
        raise error(f"payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        data = payload if isinstance(payload, str) else bytes(payload)
        return model.model_validate_json(data)
    except ValidationError as invalid:
        raise error(f"invalid {what}: {invalid.errors(include_url=False)}") from invalid
    except (ValueError, TypeError, RecursionError) as undecodable:  # defensive: one error type
        raise error(f"undecodable {what}: {undecodable}") from undecodable
