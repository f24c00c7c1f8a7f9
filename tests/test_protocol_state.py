"""The ``bodylink/state`` wire format: JSON round trip, strictness, and a schema snapshot.

The snapshot makes every change of the wire format visible in review. After an intended change,
regenerate it with ``BODYLINK_UPDATE_SNAPSHOTS=1 pytest tests/test_protocol_state.py`` and bump
``schema_version`` if old clients cannot read the new messages.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from protocol.keys import Keys
from protocol.state import (
    SCHEMA_VERSION,
    PoseMessage,
    SourceMessage,
    SourcesMessage,
    StateCodecError,
    StateMessage,
    TargetMessage,
    decode_state,
    encode_state,
)

SNAPSHOT = Path(__file__).parent / "snapshots" / "state_schema.json"


def state_document(**overrides: Any) -> dict[str, Any]:
    """A valid state message as the JSON a client receives."""
    document: dict[str, Any] = {
        "schema_version": 2,
        "t": 12.345,
        "seq": 2469,
        "mode": "dual",
        "status": "armed",
        "reasons": ["cartesian_speed_capped"],
        "stop_reason": None,
        "sources": {
            "body": {
                "state": "fresh",
                "age_s": 0.004,
                "frame_number": 1481,
                "dropped": 0,
                "health": None,
                "last_drop_reason": None,
            },
            "joystick": {
                "state": "at_rest",
                "age_s": 2.5,
                "frame_number": None,
                "dropped": 1,
                "health": None,
                "last_drop_reason": "non_finite",
            },
        },
        "condition_number": 8.9,
        "body_pose_in_world": {"position": [1.1, 0.2, 1.3], "quat_xyzw": [0.0, 0.0, 0.3826834, 0.9238795]},
        "link_in_body": [-0.6, 0.1, -0.8],
        "joystick_velocity_in_world": [0.05, 0.0, -0.01],
        "desired_position_in_world": [0.55, 0.0, 0.43],
        "effector_position_in_world": [0.56, 0.001, 0.431],
        "joint_positions": [0.0, 0.26, 3.14, -2.27, 0.0, 0.96, 1.57],
        "joint_velocity_command": [0.01, -0.02, 0.0, 0.03, 0.0, 0.0, -0.01],
        "target": {"index": 3, "position_in_world": [0.6, 0.1, 0.5], "radius": 0.02},
        "bubble": {
            "turn_deg": 12.5,
            "displacement_m": 0.01,
            "zone_deg": 10.0,
            "zone_m": 0.03,
            "past_zone": True,
        },
        "orientation": {
            "source": "joystick",
            "desired_quat_xyzw": [0.0, 0.7071068, 0.0, 0.7071068],
            "angular_velocity_in_world": [0.0, 0.0, 0.6],
            "lead_limited": False,
        },
        "attach": {
            "attached": False,
            "pointer": "gaze",
            "on_effector": True,
            "progress": 0.4,
            "angle_deg": 2.5,
        },
        "keep_out": {
            "boxes": [
                {
                    "kind": "fixed",
                    "index": 0,
                    "center_in_world": [0.5, 0.3, 0.4],
                    "quat_xyzw": [0.0, 0.0, 0.0, 1.0],
                    "half_extents_m": [0.1, 0.05, 0.2],
                },
                {
                    "kind": "body",
                    "index": 0,
                    "center_in_world": [0.9, 0.2, 1.0],
                    "quat_xyzw": [0.0, 0.0, 0.3826834, 0.9238795],
                    "half_extents_m": [0.2, 0.25, 0.3],
                },
            ],
            "arm_points": [
                {"frame": "end_effector_link", "position_in_world": [0.56, 0.001, 0.431], "radius_m": 0.05}
            ],
            "armed_ticks": 1200,
            "limiter_keep_out_ticks": 3,
        },
    }
    document.update(overrides)
    return document


def test_json_round_trip_is_lossless() -> None:
    message = StateMessage.model_validate(state_document())
    payload = encode_state(message)
    assert isinstance(payload, bytes)
    decoded = decode_state(payload)
    assert decoded == message
    assert json.loads(payload) == json.loads(json.dumps(state_document()))


def test_a_message_without_the_last_drop_reason_still_decodes() -> None:
    """``last_drop_reason`` was added to schema 2 with a default: messages (and recordings) written
    before it still decode, with null."""
    document = state_document()
    for source in document["sources"].values():
        del source["last_drop_reason"]
    decoded = decode_state(json.dumps(document).encode())
    assert decoded.sources.body.last_drop_reason is None
    assert decoded.sources.joystick.last_drop_reason is None


def test_a_message_without_keep_out_still_decodes() -> None:
    """``keep_out`` was added to schema 2 with a default (null: the pseudo-inverse, or a daemon from
    before it): such messages and recordings still decode."""
    document = state_document()
    del document["keep_out"]
    assert decode_state(json.dumps(document).encode()).keep_out is None


def test_a_keep_out_without_its_tallies_still_decodes_with_zero_counts() -> None:
    """The limiter's tallies were added to ``keep_out`` with defaults: earlier messages decode."""
    document = state_document()
    keep_out = document["keep_out"]
    assert isinstance(keep_out, dict)
    del keep_out["armed_ticks"], keep_out["limiter_keep_out_ticks"]
    decoded = decode_state(json.dumps(document).encode()).keep_out
    assert decoded is not None and (decoded.armed_ticks, decoded.limiter_keep_out_ticks) == (0, 0)


def test_round_trip_keeps_every_float_exactly() -> None:
    awkward = (0.1 + 0.2, 1e-300, -123456.789012345678)
    message = StateMessage.model_validate(state_document(desired_position_in_world=list(awkward)))
    assert decode_state(encode_state(message)).desired_position_in_world == awkward


def test_null_body_and_target_round_trip() -> None:
    message = StateMessage.model_validate(
        state_document(body_pose_in_world=None, target=None, status="stopping", reasons=["body_missing"])
    )
    decoded = decode_state(encode_state(message))
    assert decoded.body_pose_in_world is None and decoded.target is None
    assert decoded.reasons == ("body_missing",)


def test_a_message_built_without_validation_encodes_to_a_valid_one() -> None:
    """The pipeline builds messages with ``model_construct``; what it sends must still validate."""
    constructed = StateMessage.model_construct(
        schema_version=SCHEMA_VERSION,
        t=1.0,
        seq=200,
        mode="body",
        status="armed",
        reasons=(),
        stop_reason=None,
        sources=SourcesMessage.model_construct(
            body=SourceMessage.model_construct(
                state="fresh", age_s=0.0, frame_number=None, dropped=2, health=None, last_drop_reason="jump"
            ),
            joystick=SourceMessage.model_construct(
                state="missing", age_s=None, frame_number=None, dropped=0, health=None, last_drop_reason=None
            ),
        ),
        condition_number=9.0,
        body_pose_in_world=PoseMessage.model_construct(
            position=(1.0, 0.0, 1.2), quat_xyzw=(0.0, 0.0, 0.0, 1.0)
        ),
        link_in_body=(-0.4, 0.0, -0.7),
        joystick_velocity_in_world=(0.0, 0.0, 0.0),
        desired_position_in_world=(0.6, 0.0, 0.5),
        effector_position_in_world=(0.6, 0.0, 0.5),
        joint_positions=(0.0,) * 6,
        joint_velocity_command=(0.0,) * 6,
        target=TargetMessage.model_construct(index=0, position_in_world=(0.7, 0.0, 0.5), radius=0.02),
    )
    decoded = decode_state(encode_state(constructed))
    assert decoded.model_dump() == constructed.model_dump()


@pytest.mark.parametrize(
    ("path", "where"),
    [((), "top level"), (("body_pose_in_world",), "body pose"), (("target",), "target")],
)
def test_extra_fields_are_rejected(path: tuple[str, ...], where: str) -> None:
    document = state_document()
    section = document
    for key in path:
        section = section[key]
    section["colour"] = "blue"
    with pytest.raises(StateCodecError, match="colour") as error:
        decode_state(json.dumps(document).encode())
    assert "extra_forbidden" in str(error.value), where


@pytest.mark.parametrize(
    "overrides",
    [
        {"schema_version": 1},
        {"mode": "telepathy"},
        {"seq": -1},
        {"link_in_body": [0.0, 1.0]},
        {"body_pose_in_world": {"position": [0.0, 0.0, 0.0], "quat_xyzw": [0.0, 0.0, 1.0]}},
        {"target": {"index": 0, "position_in_world": [0.0, 0.0, 0.0], "radius": 0.0}},
        {"t": "soon"},
    ],
    ids=lambda overrides: next(iter(overrides)),
)
def test_malformed_messages_are_rejected(overrides: dict[str, Any]) -> None:
    with pytest.raises(StateCodecError):
        decode_state(json.dumps(state_document(**overrides)).encode())


@pytest.mark.parametrize("missing", ["t", "seq", "body_pose_in_world", "target", "joint_positions"])
def test_required_fields_must_be_present(missing: str) -> None:
    document = state_document()
    del document[missing]
    with pytest.raises(StateCodecError, match=missing):
        decode_state(json.dumps(document).encode())


def test_garbage_is_a_codec_error() -> None:
    for payload in (b"", b"not json", b"[1, 2, 3]", b"\xff\xfe", b"{" * 70_000):
        with pytest.raises(StateCodecError):
            decode_state(payload)


def test_non_finite_numbers_are_rejected() -> None:
    """JSON has no NaN, but Python's JSON does: a peer's NaN or Infinity is an invalid message."""
    for literal in ("NaN", "Infinity", "-Infinity"):
        text = json.dumps(state_document()).replace('"t": 12.345', f'"t": {literal}')
        with pytest.raises(StateCodecError, match="finite"):
            decode_state(text.encode())


def test_messages_are_frozen() -> None:
    message = StateMessage.model_validate(state_document())
    with pytest.raises(ValidationError):
        message.seq = 0  # type: ignore[misc]


def test_state_key_is_under_the_prefix() -> None:
    assert Keys().state == "bodylink/state"
    assert Keys("lab2/bodylink").state == "lab2/bodylink/state"


def test_json_schema_matches_the_snapshot() -> None:
    schema = StateMessage.model_json_schema()
    rendered = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    if os.environ.get("BODYLINK_UPDATE_SNAPSHOTS") == "1":
        SNAPSHOT.write_text(rendered, encoding="utf-8")
    stored = json.loads(SNAPSHOT.read_text(encoding="utf-8"))
    assert schema == stored, (
        "the bodylink/state wire format changed: review the change, bump schema_version if clients "
        "break, and regenerate tests/snapshots/state_schema.json with BODYLINK_UPDATE_SNAPSHOTS=1"
    )
    assert schema["additionalProperties"] is False
    assert schema["properties"]["schema_version"]["const"] == SCHEMA_VERSION
