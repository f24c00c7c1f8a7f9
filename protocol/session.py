"""The ``<prefix>/session`` message: where a study session is, for the AR headset and the experimenter.

The daemon publishes it at every change of the session (phase, trial, target, gain) and repeats the
latest once a second for a headset that joins late; the session's recording holds every one of them
(channel ``bodylink/session``). One target at a time: the headset draws ``target_position_in_world``
with ``target_radius_m`` (the same target as the state message's ``target``) and may show
``prompt`` and the trial's name.

Example::

    {"schema_version": 1, "t": 312.5, "participant": "P07", "phase": "trial", "trial_index": 4,
     "trial_name": "Body 2", "trial_mode": "body", "trial_count": 7, "trials_complete": 4,
     "attempt": 1, "target_index": 3, "target_count": 30,
     "target_position_in_world": [0.61, 0.05, 0.43], "target_radius_m": 0.02,
     "gain_m_s": 0.2, "gains_m_s": [0.1, 0.15, 0.2, 0.3, 0.4], "gain_kept": true,
     "prompt": "Body 2: reach the target"}

Frames and units as in :mod:`protocol.state`: W, metres, seconds. Imports only pydantic.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from common.errors import BodylinkError
from common.vocabulary import ControlMode
from protocol.codec import decode_bounded

SCHEMA_VERSION: Literal[1] = 1

Phase = Literal["familiarisation", "rest", "trial", "done"]
Vector3 = tuple[float, float, float]


class SessionCodecError(BodylinkError, ValueError):
    """A payload that is not a valid :class:`SessionMessage` (malformed, oversized, non-finite, ...)."""


class SessionMessage(BaseModel):
    """The state of the study session (published at every change)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    schema_version: Literal[1] = SCHEMA_VERSION
    t: float = Field(description="daemon monotonic clock at the change [s]")
    participant: str = Field(description="the participant's id")
    phase: Phase = Field(
        description="familiarisation (joystick practice, the gain is chosen) | rest (between trials: "
        "the experimenter starts the next one) | trial (the targets, one at a time; none shown until "
        "the participant arms) | done (every trial complete)"
    )
    trial_index: int | None = Field(
        description="the trial under way, or the next one to run in rest (0-based); null when none is left"
    )
    trial_name: str | None = Field(description='its name, such as "Body 2"')
    trial_mode: ControlMode | None = Field(description="its control mode")
    trial_count: int = Field(ge=1, description="trials in the schedule")
    trials_complete: int = Field(ge=0, description="trials completed so far")
    attempt: int | None = Field(description="attempt number of the trial under way (1 first); null otherwise")
    target_index: int | None = Field(description="the target shown (0-based); null when none is shown")
    target_count: int | None = Field(description="targets in the trial; null outside a trial")
    target_position_in_world: Vector3 | None = Field(description="the target's centre in W [m]; null if none")
    target_radius_m: float | None = Field(description="the tolerance sphere's radius [m]; null if none")
    gain_m_s: float = Field(description="the joystick gain in use [m/s at full deflection]")
    gains_m_s: tuple[float, ...] = Field(description="the gains offered in the familiarisation [m/s]")
    gain_kept: bool = Field(description="true once the participant kept a gain (it serves the session)")
    prompt: str = Field(max_length=128, description="a short instruction the headset may show")


def encode_session(message: SessionMessage) -> bytes:
    """JSON bytes of a session message (UTF-8)."""
    return message.model_dump_json().encode()


def decode_session(payload: bytes | bytearray | memoryview | str) -> SessionMessage:
    """Parse and validate a session message (at most 64 KiB); raises :class:`SessionCodecError` on
    anything malformed."""
    return decode_bounded(SessionMessage, payload, SessionCodecError, "session")
