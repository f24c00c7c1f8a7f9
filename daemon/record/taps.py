"""Taps on the tick's doors to the outside: every value a tick reads goes to the recording.

The daemon wraps its body source, joystick and robot adapter in a tap when it records. A tap hands
the tick exactly what the adapter returned (an exception from the robot is raised again) and notes
it on the :class:`TickTape`; at the end of the tick (the recorder's display) the tape writes what
the tick read to the input channels (``daemon.record.channels``), tagged with the tick's index and
time. The pipeline's command and report observers feed the same tape. A replay
(``daemon.replay``) hands a new pipeline those values in the same order.

Adapters' values are noted as the tick used them: ``dropped`` as the non-negative count and
``last_drop_reason`` as printable text (``daemon.sense.input_frame`` reads them so), health as
short text; samples as they are (floats exact).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
from pydantic_core import to_json

from adapters.base import NO_ROTATION, GazeSample, JointFeedback, JoystickSample, PoseSample
from daemon.commands.queue import CommandReply, CommandRequest, Report
from daemon.record.channels import (
    BODY_TOPIC,
    CHANNELS,
    COMMANDS_TOPIC,
    FEEDBACK_TOPIC,
    GAZE_TOPIC,
    JOYSTICK_TOPIC,
    REPORTS_TOPIC,
    SEND_TOPIC,
    STOP_TOPIC,
    encode,
    number,
    numbers,
)
from daemon.record.writer import LOGGER, Recorder
from daemon.sense.input_frame import adapter_drop_reason, adapter_dropped
from protocol.state import StateMessage


def pose_record(sample: PoseSample | None) -> dict[str, Any] | None:
    if sample is None:
        return None
    device_time_s = sample.device_time_s
    return {
        "position_in_world": numbers(sample.position_in_world),
        "quat_xyzw": numbers(sample.quat_xyzw),
        "receive_time_s": number(sample.receive_time_s),
        "device_time_s": None if device_time_s is None else number(device_time_s),
        "frame_number": sample.frame_number,
    }


def joystick_record(sample: JoystickSample | None) -> dict[str, Any] | None:
    if sample is None:
        return None
    record = {
        "deflection": numbers(sample.deflection),
        "buttons": [bool(b) for b in sample.buttons],
        "receive_time_s": number(sample.receive_time_s),
    }
    rotation = sample.rotation_deflection
    if rotation is not NO_ROTATION and not _all_positive_zero(rotation):
        # Absent means +0.0 on every axis: a translation-only sample is recorded as before.
        record["rotation_deflection"] = numbers(rotation)
    return record


def _all_positive_zero(values: Any) -> bool:
    """Every value is +0.0 exactly (not -0.0, not NaN): what an absent rotation replays as."""
    return all(value == 0.0 and math.copysign(1.0, value) > 0.0 for value in np.asarray(values).tolist())


def gaze_record(sample: GazeSample | None) -> dict[str, Any] | None:
    if sample is None:
        return None
    device_time_s = sample.device_time_s
    return {
        "origin_in_world": numbers(sample.origin_in_world),
        "direction_in_world": numbers(sample.direction_in_world),
        "receive_time_s": number(sample.receive_time_s),
        "device_time_s": None if device_time_s is None else number(device_time_s),
    }


def feedback_record(feedback: JointFeedback) -> dict[str, Any]:
    return {
        "positions_rad": numbers(feedback.positions_rad),
        "velocities_rad_s": numbers(feedback.velocities_rad_s),
        "receive_time_s": number(feedback.receive_time_s),
        "fault": feedback.fault,
    }


class _SourceReads:
    """What one input source handed out in the current tick (and since: values hold)."""

    def __init__(self) -> None:
        self.sample: dict[str, Any] | None = None
        self.health: str | None = None
        self.dropped = 0
        self.last_drop_reason: str | None = None
        self.written: tuple[Any, ...] | None = None
        self._sample_json: tuple[object, bytes] = (None, b"null")  # (record, its JSON)

    def changed(self) -> bool:
        # The sample as JSON bytes: what would be written, so -0.0 and 0.0 differ (a replay needs both);
        # encoded once per record (the tap keeps the same record while the source hands out one sample).
        record, encoded = self._sample_json
        if record is not self.sample:
            encoded = to_json(self.sample)
            self._sample_json = (self.sample, encoded)
        key = (encoded, self.health, self.dropped, self.last_drop_reason)
        if key == self.written:
            return False
        self.written = key
        return True

    def document(self, tick: int, t_s: float) -> dict[str, Any]:
        return {
            "tick": tick,
            "t": number(t_s),
            "sample": self.sample,
            "health": self.health,
            "dropped": self.dropped,
            "last_drop_reason": self.last_drop_reason,
        }


class TickTape:
    """Collects what one tick read and writes it to ``recorder``'s input channels at its end.

    Args:
        recorder: the open recording (its channels are registered here).
    """

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder
        self._channels = {
            topic: recorder.channel(topic, f"bodylink.{model.__name__}", model) for topic, model in CHANNELS
        }
        self.body = _SourceReads()
        self.joystick = _SourceReads()
        self.gaze: _SourceReads | None = None  # with a gaze source only (inputs.gaze): tapped_gaze
        self._feedback: dict[str, Any] | None = None
        self._feedback_error: str | None = None
        self._send_error: str | None = None
        self._commands: list[dict[str, Any]] = []
        self._reports: list[Report] = []
        # Stops may come from other threads (the watchdog, a bounded call): under a lock.
        self._stops_lock = threading.Lock()
        self._stops: list[float] = []

    def channel(self, topic: str) -> int | None:
        return self._channels[topic]

    # Notes, during the tick -------------------------------------------------------------------
    def note_feedback(self, feedback: JointFeedback | None, error: str | None) -> None:
        self._feedback = None if feedback is None else feedback_record(feedback)
        self._feedback_error = error

    def note_send_error(self, error: str) -> None:
        self._send_error = error

    def note_stop(self, called_s: float) -> None:
        with self._stops_lock:
            self._stops.append(called_s)

    def note_command(self, request: CommandRequest, reply: CommandReply) -> None:
        self._commands.append(
            {
                "name": request.name,
                "argument": request.argument,
                "origin": request.origin,
                "accepted": reply.accepted,
                "reason": reply.reason,
                "status": reply.status,
            }
        )

    def note_reports(self, reports: list[Report], now_s: float) -> None:
        self._reports.extend(reports)

    # The end of the tick ----------------------------------------------------------------------
    def write_tick(self, state: StateMessage) -> None:
        """Write what the tick of ``state`` read (the recorder's display calls it before the state).
        Never raises: what cannot be encoded is counted as the recorder's encode error."""
        try:
            self._write_tick(state)
        except Exception as error:
            self.recorder.encode_errors += 1
            self.recorder.messages_dropped += 1
            if self.recorder.encode_errors == 1:
                LOGGER.exception("a tick's inputs could not be recorded: %s", error)

    def _write_tick(self, state: StateMessage) -> None:
        tick, t_s = state.seq, state.t
        write, recorder = self._channels, self.recorder
        head: dict[str, Any] = {"tick": tick, "t": number(t_s)}
        if self.body.changed():
            recorder.write(write[BODY_TOPIC], encode(self.body.document(tick, t_s)), t_s)
        if self.joystick.changed():
            recorder.write(write[JOYSTICK_TOPIC], encode(self.joystick.document(tick, t_s)), t_s)
        if self.gaze is not None and self.gaze.changed():
            recorder.write(write[GAZE_TOPIC], encode(self.gaze.document(tick, t_s)), t_s)
        feedback = {**head, "feedback": self._feedback, "error": self._feedback_error}
        recorder.write(write[FEEDBACK_TOPIC], encode(feedback), t_s)
        if self._send_error is not None:
            recorder.write(write[SEND_TOPIC], encode({**head, "error": self._send_error}), t_s)
            self._send_error = None
        for command in self._commands:
            recorder.write(write[COMMANDS_TOPIC], encode({**head, **command}), t_s)
        self._commands.clear()
        with self._stops_lock:
            stops, self._stops = self._stops, []
        for called_s in stops:
            recorder.write(write[STOP_TOPIC], encode({**head, "called_s": number(called_s)}), t_s)
        for kind, reason, immediate, stall_s in self._reports:
            report = {"kind": kind, "reason": reason, "immediate": immediate, "stall_s": number(stall_s)}
            recorder.write(write[REPORTS_TOPIC], encode({**head, **report}), t_s)
        self._reports.clear()


class _Tap:
    """Forwards everything it does not tap to the adapter (its counters, its device details)."""

    def __init__(self, inner: Any, tape: TickTape) -> None:
        self.inner = inner
        self._tape = tape

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()


class TappedSource(_Tap):
    """An input source (body or joystick) whose every read in the tick is noted on the tape.

    Args:
        inner: the source.
        tape: the tape.
        reads: the tape's record of this source (``tape.body`` or ``tape.joystick``).
        to_record: a sample as a JSON document (:func:`pose_record`, :func:`joystick_record`).
    """

    def __init__(
        self,
        inner: Any,
        tape: TickTape,
        reads: _SourceReads,
        to_record: Callable[[Any], dict[str, Any] | None],
    ) -> None:
        super().__init__(inner, tape)
        self._reads = reads
        self._to_record = to_record
        self._last_sample: Any = None

    def latest(self, now_s: float) -> Any:
        sample = self.inner.latest(now_s)
        if sample is not self._last_sample or self._reads.sample is None:
            # A source hands out the same (frozen) sample until a new one arrives: its record holds.
            self._reads.sample = self._to_record(sample)
            self._last_sample = sample
        return sample

    def health(self, now_s: float) -> str | None:
        health = self.inner.health(now_s)
        text = None if health is None else str(health)
        self._reads.health = text
        return text

    @property
    def dropped(self) -> int:
        count = adapter_dropped(self.inner)
        self._reads.dropped = count
        return count

    @property
    def last_drop_reason(self) -> str:
        reason = adapter_drop_reason(self.inner)
        self._reads.last_drop_reason = reason
        return reason


def tapped_body(body: Any, tape: TickTape) -> TappedSource:
    """The body source, tapped."""
    return TappedSource(body, tape, tape.body, pose_record)


def tapped_joystick(joystick: Any, tape: TickTape) -> TappedSource:
    """The joystick, tapped."""
    return TappedSource(joystick, tape, tape.joystick, joystick_record)


def tapped_gaze(gaze: Any, tape: TickTape) -> TappedSource:
    """The gaze source, tapped (from now on the tape writes the gaze channel)."""
    tape.gaze = _SourceReads()
    return TappedSource(gaze, tape, tape.gaze, gaze_record)


class TappedRobot(_Tap):
    """A robot adapter whose feedback reads, refused commands and stops are noted on the tape.

    Args:
        inner: the robot adapter.
        tape: the tape.
        now_s: the daemon clock (a stop's time is noted: a simulated arm stops at that instant).
    """

    def __init__(self, inner: Any, tape: TickTape, now_s: Callable[[], float]) -> None:
        super().__init__(inner, tape)
        self._now_s = now_s

    def read_feedback(self, now_s: float) -> JointFeedback:
        try:
            feedback: JointFeedback = self.inner.read_feedback(now_s)
        except Exception as error:
            self._tape.note_feedback(None, str(error))
            raise
        self._tape.note_feedback(feedback, None)
        return feedback

    def send_joint_velocities(self, velocities_rad_s: np.ndarray, now_s: float) -> None:
        try:
            self.inner.send_joint_velocities(velocities_rad_s, now_s)
        except Exception as error:
            self._tape.note_send_error(str(error))
            raise

    def stop(self) -> None:
        self._tape.note_stop(self._now_s())
        self.inner.stop()
