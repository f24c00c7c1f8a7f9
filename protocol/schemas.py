"""JSON schemas of every message bodylink puts on or takes from Zenoh, for client authors (Unity, web).

``bodylink schema`` prints them; ``bodylink schema --out DIR`` writes one file per message.
"""

from __future__ import annotations

from typing import Any

from protocol.headset import HeadsetPoseMessage
from protocol.keys import Keys
from protocol.samples import BodySampleMessage, JoystickSampleMessage
from protocol.state import StateMessage


def message_schemas(prefix: str = "bodylink") -> dict[str, dict[str, Any]]:
    """Message name -> {"key": key expression, "direction": ..., "schema": JSON schema}."""
    keys = Keys(prefix)
    return {
        "state": {
            "key": keys.state,
            "direction": "daemon -> headset, viewers",
            "schema": StateMessage.model_json_schema(),
        },
        "headset_pose": {
            "key": keys.headset_pose,
            "direction": "headset -> daemon",
            "schema": HeadsetPoseMessage.model_json_schema(),
        },
        "body_sample": {
            "key": keys.bridged_input("body", "*"),
            "direction": "bridge -> daemon",
            "schema": BodySampleMessage.model_json_schema(),
        },
        "joystick_sample": {
            "key": keys.bridged_input("joystick", "*"),
            "direction": "bridge -> daemon",
            "schema": JoystickSampleMessage.model_json_schema(),
        },
    }
