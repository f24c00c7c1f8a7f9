"""A recording read back as the sequence of its ticks: what each tick read, in order.

Reads (with pydantic-core's JSON parser: five times the standard library's speed, the same floats)
the input channels of ``daemon.record.channels`` (a damaged or killed file up to its first bad
record, as ``daemon.record.reader`` does) and groups them by tick: the robot feedback message
defines a tick (one per tick); body and joystick messages hold until the next one; commands,
reports and refused sends belong to the tick that executed them. The recorded states give the
joint velocity command of each tick, for the comparison of a replay.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pydantic_core
from mcap.records import Channel, Message

from adapters.base import NO_ROTATION, GazeSample, JointFeedback, JoystickSample, PoseSample
from common.errors import BodylinkError
from daemon.commands.queue import Report
from daemon.record.channels import (
    BODY_TOPIC,
    COMMANDS_TOPIC,
    FEEDBACK_TOPIC,
    GAZE_TOPIC,
    JOYSTICK_TOPIC,
    REPORTS_TOPIC,
    RUN_TOPIC,
    SEND_TOPIC,
    STOP_TOPIC,
    to_float,
)
from daemon.record.reader import RecordingRead, read_recording
from daemon.record.writer import STATE_TOPIC

_INPUT_TOPICS = (
    BODY_TOPIC,
    GAZE_TOPIC,
    JOYSTICK_TOPIC,
    FEEDBACK_TOPIC,
    SEND_TOPIC,
    STOP_TOPIC,
    COMMANDS_TOPIC,
    REPORTS_TOPIC,
)


class TapeError(BodylinkError, ValueError):
    """The file cannot be replayed (not a bodylink recording with inputs); the message says why."""


@dataclass(frozen=True, slots=True)
class SourceReading:
    """What an input source handed out in one tick."""

    sample: Any
    health: str | None
    dropped: int
    last_drop_reason: str | None


@dataclass(slots=True)
class TickReads:
    """Everything one recorded tick read from outside.

    Attributes:
        tick: the tick's index in the recorded run.
        t_s: its daemon time [s].
        body / joystick: what the sources handed out (held from earlier ticks).
        gaze: what the gaze source handed out (``inputs.gaze``; nothing in a run without one).
        feedback: the robot's reading, None when the read raised ``feedback_error``.
        send_error: the robot adapter's refusal of this tick's command, None if it took it.
        commands: ``(name, argument, origin)`` of the queued commands executed (not the buttons').
        reports: ``(kind, reason, immediate, stall_s)`` applied at the start of the tick.
        stops: when the robot's ``stop()`` was called [s]: before ``t_s`` by another thread (the
            watchdog) since the tick before, at or after it by this tick.
    """

    tick: int
    t_s: float
    body: SourceReading
    joystick: SourceReading
    feedback: JointFeedback | None
    feedback_error: str | None
    send_error: str | None = None
    commands: list[tuple[str, str | None, str]] = field(default_factory=list)
    reports: list[Report] = field(default_factory=list)
    stops: list[float] = field(default_factory=list)
    gaze: SourceReading = field(default_factory=lambda: SourceReading(None, None, 0, None))


@dataclass(frozen=True)
class Tape:
    """A recording ready for replay.

    Attributes:
        path: the file.
        run: the ``bodylink/run`` message (configuration, task, model, versions).
        ticks: every recorded tick, in order.
        commands_sent: the recorded joint velocity command of each tick [rad/s], by tick index.
        recording: what the reader found (completeness, where a damaged file stops).
    """

    path: str
    run: dict[str, Any]
    ticks: list[TickReads]
    commands_sent: dict[int, tuple[float, ...]]
    recording: RecordingRead


def _array(values: list[Any]) -> np.ndarray:
    return np.array([to_float(v) for v in values], dtype=np.float64)


def _gaze(record: dict[str, Any] | None) -> GazeSample | None:
    if record is None:
        return None
    device_time = record["device_time_s"]
    return GazeSample(
        _array(record["origin_in_world"]),
        _array(record["direction_in_world"]),
        to_float(record["receive_time_s"]),
        None if device_time is None else to_float(device_time),
    )


def _pose(record: dict[str, Any] | None) -> PoseSample | None:
    if record is None:
        return None
    device_time = record["device_time_s"]
    return PoseSample(
        _array(record["position_in_world"]),
        _array(record["quat_xyzw"]),
        to_float(record["receive_time_s"]),
        None if device_time is None else to_float(device_time),
        record["frame_number"],
    )


def _joystick(record: dict[str, Any] | None) -> JoystickSample | None:
    if record is None:
        return None
    rotation = record.get("rotation_deflection")  # absent: none (and every recording before them)
    return JoystickSample(
        _array(record["deflection"]),
        tuple(bool(b) for b in record["buttons"]),
        to_float(record["receive_time_s"]),
        NO_ROTATION if rotation is None else _array(rotation),
    )


def _feedback(record: dict[str, Any] | None) -> JointFeedback | None:
    if record is None:
        return None
    return JointFeedback(
        _array(record["positions_rad"]),
        _array(record["velocities_rad_s"]),
        to_float(record["receive_time_s"]),
        record["fault"],
    )


def _reading(record: dict[str, Any], decode: Any) -> SourceReading:
    return SourceReading(
        decode(record["sample"]), record["health"], record["dropped"], record["last_drop_reason"]
    )


_NOTHING = SourceReading(None, None, 0, None)


class _Collector:
    """Takes the reader's records in file order and builds the ticks."""

    def __init__(self) -> None:
        self.topics: dict[int, str] = {}
        self.run: dict[str, Any] | None = None
        self.ticks: list[TickReads] = []
        self.commands_sent: dict[int, tuple[float, ...]] = {}
        self._body = _NOTHING
        self._joystick = _NOTHING
        self._gaze = _NOTHING
        self._pending: dict[int, TickReads] = {}

    def __call__(self, record: Any) -> None:
        if isinstance(record, Channel):
            self.topics[record.id] = record.topic
        elif isinstance(record, Message):
            topic = self.topics.get(record.channel_id)
            if topic == STATE_TOPIC:
                state = pydantic_core.from_json(record.data)
                self.commands_sent[int(state["seq"])] = tuple(state["joint_velocity_command"])
            elif topic == RUN_TOPIC:
                self.run = pydantic_core.from_json(record.data)
            elif topic in _INPUT_TOPICS:
                self._take(topic, pydantic_core.from_json(record.data))

    def _take(self, topic: str, message: dict[str, Any]) -> None:
        tick = int(message["tick"])
        if topic == BODY_TOPIC:
            self._body = _reading(message, _pose)
        elif topic == JOYSTICK_TOPIC:
            self._joystick = _reading(message, _joystick)
        elif topic == GAZE_TOPIC:
            self._gaze = _reading(message, _gaze)
        elif topic == FEEDBACK_TOPIC:
            # Within a tick the body and joystick come first, then the feedback: the tick is whole.
            reads = TickReads(
                tick, to_float(message["t"]), self._body, self._joystick, _feedback(message["feedback"]),
                message["error"],
            )  # fmt: skip
            reads.gaze = self._gaze
            self.ticks.append(reads)
            self._pending = {tick: reads}
        elif tick in self._pending:
            reads = self._pending[tick]
            if topic == SEND_TOPIC:
                reads.send_error = message["error"]
            elif topic == STOP_TOPIC:
                reads.stops.append(to_float(message["called_s"]))
            elif topic == COMMANDS_TOPIC:
                if message["origin"] != "button":  # the replayed pipeline presses those itself
                    reads.commands.append((message["name"], message["argument"], message["origin"]))
            elif topic == REPORTS_TOPIC:
                reads.reports.append(
                    (
                        message["kind"],
                        message["reason"],
                        bool(message["immediate"]),
                        to_float(message["stall_s"]),
                    )
                )


def read_tape(path: str | os.PathLike[str]) -> Tape:
    """Read a recording for replay.

    Raises:
        TapeError: the file holds no ``bodylink/run`` message or no recorded tick (a recording
            made before inputs were recorded, or not a bodylink recording).
    """
    collector = _Collector()
    recording = read_recording(path, decode=False, on_record=collector)
    if collector.run is None:
        reason = recording.error or "it holds no bodylink/run message (recorded before inputs were)"
        raise TapeError(f"{os.fspath(path)}: cannot replay: {reason}")
    # A killed run's last tick may have lost its state (or its commands) with the last chunk: the
    # replay ends with the last tick recorded whole.
    ticks = collector.ticks
    while ticks and ticks[-1].tick not in collector.commands_sent:
        ticks.pop()
    if not ticks:
        raise TapeError(f"{os.fspath(path)}: cannot replay: no tick was recorded")
    return Tape(os.fspath(path), collector.run, ticks, collector.commands_sent, recording)
