"""JSON schemas of every message bodylink puts on or takes from Zenoh, for client authors (Unity, web).

``bodylink schema`` prints them; ``bodylink schema --out DIR`` writes one file per message.
"""

from __future__ import annotations

from typing import Any

from protocol.commands import CommandReplyMessage, CommandRequestMessage
from protocol.gaze import HeadsetGazeMessage
from protocol.headset import HeadsetPoseMessage
from protocol.keys import COMMANDS, Keys
from protocol.samples import BodySampleMessage, JoystickSampleMessage
from protocol.session import SessionMessage
from protocol.state import StateMessage


def _any_command_key(keys: Keys) -> str:
    """``<prefix>/cmd/*``, derived from a real command key so the layout stays defined in keys.py."""
    return keys.command(COMMANDS[0]).rsplit("/", 1)[0] + "/*"


def message_schemas(prefix: str = "bodylink") -> dict[str, dict[str, Any]]:
    """Message name -> {"key": key expression, "direction": ..., "schema": JSON schema}."""
    keys = Keys(prefix)
    return {
        "state": {
            "key": keys.state,
            "direction": "daemon -> headset, viewers",
            "schema": StateMessage.model_json_schema(),
        },
        "state_display": {
            "key": keys.state_display,
            "direction": "daemon -> viewers (the state at zenoh.display_rate_hz)",
            "schema": StateMessage.model_json_schema(),
        },
        "session": {
            "key": keys.session,
            "direction": "daemon -> headset, experimenter (a study session: at every change)",
            "schema": SessionMessage.model_json_schema(),
        },
        "headset_pose": {
            "key": keys.headset_pose,
            "direction": "headset -> daemon",
            "schema": HeadsetPoseMessage.model_json_schema(),
        },
        "headset_gaze": {
            "key": keys.headset_gaze,
            "direction": "headset -> daemon (eye tracking; the attach gesture, control.attach)",
            "schema": HeadsetGazeMessage.model_json_schema(),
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
        "command_request": {
            "key": _any_command_key(keys),
            "direction": f"operator -> daemon, query payload (empty: no argument); * is one of "
            f"{', '.join(COMMANDS)}",
            "schema": CommandRequestMessage.model_json_schema(),
        },
        "command_reply": {
            "key": _any_command_key(keys),
            "direction": "daemon -> operator, one reply per command query",
            "schema": CommandReplyMessage.model_json_schema(),
        },
    }
