"""The recording's input channels: what every tick read from outside, exactly as it was delivered.

One message per change (body, joystick) or per tick (robot feedback), each tagged with the tick's
index and daemon time, so that a replay can hand every tick the very values it read:

============================  ==================================================================
topic                         message (one JSON object; schema: the model of the same name)
============================  ==================================================================
``bodylink/run``              :class:`RunMessage`, once, first: configuration, calibration, robot
                              model, task, software versions
``bodylink/input/body``       :class:`BodyInputMessage`, when what the body source hands out changes
``bodylink/input/joystick``   :class:`JoystickInputMessage`, when the joystick's reading changes
``bodylink/robot/feedback``   :class:`FeedbackMessage`, every tick (a read that raised: its error)
``bodylink/robot/send``       :class:`SendErrorMessage`, a command the robot adapter refused
``bodylink/robot/stop``       :class:`StopCallMessage`, a ``stop()`` of the robot and when it was called
``bodylink/commands``         :class:`CommandMessage`, every command executed, with origin and reply
``bodylink/reports``          :class:`ReportMessage`, faults, stops and stalls of other threads
============================  ==================================================================

Floats are written with Python's shortest round-trip form, so every value reads back bit for bit;
a non-finite float (a lying device) is the string ``"NaN"``, ``"Infinity"`` or ``"-Infinity"``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pydantic_core
from pydantic import BaseModel, ConfigDict, Field

RUN_TOPIC = "bodylink/run"
BODY_TOPIC = "bodylink/input/body"
JOYSTICK_TOPIC = "bodylink/input/joystick"
FEEDBACK_TOPIC = "bodylink/robot/feedback"
SEND_TOPIC = "bodylink/robot/send"
STOP_TOPIC = "bodylink/robot/stop"
COMMANDS_TOPIC = "bodylink/commands"
REPORTS_TOPIC = "bodylink/reports"
GAZE_TOPIC = "bodylink/input/gaze"

Number = float | str
"""A float, or ``"NaN"`` / ``"Infinity"`` / ``"-Infinity"`` for a non-finite one."""

_NON_FINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


class _Record(BaseModel):
    """A recorded document: strict (no unknown key) and immutable, as every model here."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class _Channel(_Record):
    """A recorded message: documentation and JSON schema (encoding is :func:`encode` for speed)."""

    tick: int = Field(description="index of the tick that read it")
    t: Number = Field(description="daemon time of that tick [s]")


class PoseSampleRecord(_Record):
    """A body pose as the source delivered it (``adapters.base.PoseSample``)."""

    position_in_world: list[Number] = Field(description="E_H origin in W [m]")
    quat_xyzw: list[Number] = Field(description="E_H orientation in W, as delivered (x, y, z, w)")
    receive_time_s: Number = Field(description="daemon time of receipt [s]")
    device_time_s: Number | None = Field(description="the sender's own stamp [s]")
    frame_number: int | None = Field(description="the sender's frame counter")


class _SourceInput(_Channel):
    """What an input source handed out this tick, besides its sample (held until the next message)."""

    health: str | None = Field(description="health(): the source's own problem report (tracking flag)")
    dropped: int = Field(description="messages the adapter dropped so far")
    last_drop_reason: str | None = Field(description="why its latest dropped message was dropped")


class BodyInputMessage(_SourceInput):
    """What the body source handed out this tick (held until the next message)."""

    sample: PoseSampleRecord | None = Field(description="latest(): null before the first sample")


class JoystickSampleRecord(_Record):
    """A joystick reading as delivered (``adapters.base.JoystickSample``), in device axes."""

    deflection: list[Number] = Field(description="translation deflection per device axis [-1..1]")
    buttons: list[bool] = Field(description="pressed state of each button, device order")
    receive_time_s: Number = Field(description="daemon time of the report [s]")
    rotation_deflection: list[Number] | None = Field(
        None,
        description="rotation deflection about each device axis [-1..1]; absent: all +0.0 (no rotation, "
        "or a recording made before rotations were read)",
    )


class JoystickInputMessage(_SourceInput):
    """What the joystick handed out this tick (held until the next message)."""

    sample: JoystickSampleRecord | None = Field(description="latest(): null before the first report")


class GazeSampleRecord(_Record):
    """A gaze ray as the source delivered it (``adapters.base.GazeSample``)."""

    origin_in_world: list[Number] = Field(description="where the ray starts, in W [m]")
    direction_in_world: list[Number] = Field(description="where it points, in W (unit)")
    receive_time_s: Number = Field(description="daemon time of receipt [s]")
    device_time_s: Number | None = Field(description="the sender's own stamp [s]")


class GazeInputMessage(_SourceInput):
    """What the gaze source handed out this tick (held until the next message; inputs.gaze only)."""

    sample: GazeSampleRecord | None = Field(description="latest(): null before the first ray")


class JointFeedbackRecord(_Record):
    """The arm's joint state as read (``adapters.base.JointFeedback``)."""

    positions_rad: list[Number] = Field(description="joint angles, joint_1 first [rad]")
    velocities_rad_s: list[Number] = Field(description="joint velocities [rad/s]")
    receive_time_s: Number = Field(description="daemon time of the reading [s]")
    fault: str | None = Field(description="the robot's own fault report")


class FeedbackMessage(_Channel):
    """The tick's robot feedback read: a reading, or the error the read raised."""

    feedback: JointFeedbackRecord | None = Field(description="null when the read raised")
    error: str | None = Field(description="the read's exception text, null when it returned")


class SendErrorMessage(_Channel):
    """The robot adapter raised on this tick's joint velocity command."""

    error: str = Field(description="the exception text")


class StopCallMessage(_Channel):
    """The robot adapter's ``stop()`` was called (by the tick that ended a stop, by the watchdog, at
    a shutdown), at ``called_s``: a simulated arm stops at that instant, so a replay needs it."""

    called_s: Number = Field(description="daemon time of the call [s] (at or after the tick's own)")


class CommandMessage(_Channel):
    """One command executed this tick, in execution order."""

    name: str = Field(description="arm, disarm, stop, reattach, mode, or a task's command")
    argument: str | None = Field(description="the command's argument (a mode name, ...)")
    origin: str = Field(description="who sent it: zenoh, cli, button, simulated_operator, ...")
    accepted: bool = Field(description="the reply")
    reason: str | None = Field(description="why it was refused")
    status: str = Field(description="the safety status after it")


class ReportMessage(_Channel):
    """A report of another thread, applied at the start of this tick."""

    kind: str = Field(description="fault | stop | stall | stall_end")
    reason: str = Field(description="the fault's or stop's reason")
    immediate: bool = Field(description="a fault that stops at once")
    stall_s: Number = Field(description="a stall's duration [s]")


class RunMessage(_Record):
    """Once per file, first: what the run was made of."""

    t: float = Field(description="daemon time when the recording opened [s]")
    clock: str = Field(description="real | sim")
    software: dict[str, str] = Field(description="bodylink's version and its libraries'")
    machine: dict[str, str] = Field(
        default_factory=dict, description="the processor and numpy's SIMD features (floats depend on them)"
    )
    config: dict[str, Any] = Field(description="the effective configuration (bodylink check-config)")
    calibration: dict[str, Any] = Field(description="the frame registrations in use, per source")
    robot_model: dict[str, Any] = Field(description="the arm's model: name, joints, limits, start pose")
    task: dict[str, Any] = Field(description="the task at the start of the run (replay rebuilds it)")


CHANNELS: tuple[tuple[str, type[BaseModel]], ...] = (
    (RUN_TOPIC, RunMessage),
    (BODY_TOPIC, BodyInputMessage),
    (JOYSTICK_TOPIC, JoystickInputMessage),
    (FEEDBACK_TOPIC, FeedbackMessage),
    (SEND_TOPIC, SendErrorMessage),
    (STOP_TOPIC, StopCallMessage),
    (COMMANDS_TOPIC, CommandMessage),
    (REPORTS_TOPIC, ReportMessage),
    (GAZE_TOPIC, GazeInputMessage),
)


def number(value: float) -> Number:
    """A float for JSON: itself when finite, else its name (JSON has no NaN or infinity)."""
    if math.isfinite(value):
        return value
    return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")


def numbers(values: Any) -> list[Number]:
    """A float sequence (or array) for JSON, element by element (:func:`number`)."""
    floats = values.tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]
    return [v if math.isfinite(v) else number(v) for v in floats]


def to_float(value: Number) -> float:
    """The float a :data:`Number` stands for (exact: JSON floats round-trip)."""
    if isinstance(value, str):
        return _NON_FINITE[value]
    return float(value)


def encode(document: dict[str, Any]) -> bytes:
    """Compact JSON bytes (pydantic-core's serializer: ten times the standard library's speed, and
    the same shortest round-trip floats); every float must have gone through :func:`number`."""
    return pydantic_core.to_json(document)
