"""A recording played back as the live view's scene: the recorded states on a timeline.

The file is read with the daemon's own reader (:func:`daemon.record.read_recording`: a killed or
damaged recording up to its first bad record, the states and events decoded by the protocol's
models); the ``bodylink/run`` message gives the configuration the run had (its robot, base pose and
boxes), the ``bodylink/session`` channel a session's messages. The :class:`Playhead` is the timeline's
time on the recording's daemon clock, moved by the wall clock it is given (play, pause, speed, seek),
so tests drive it with a fake clock.
"""

from __future__ import annotations

import bisect
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pydantic_core
from mcap.records import Channel, Message

from apps.session_cli import SESSION_TOPIC
from daemon.config import Config, ConfigError, parse_config
from daemon.record import EventMessage, read_recording
from daemon.record.channels import RUN_TOPIC
from protocol.session import SessionCodecError, SessionMessage, decode_session
from protocol.state import StateMessage


class RecordingError(ValueError):
    """The file cannot be played: no state in it, or a recorded configuration this version refuses."""


@dataclass(frozen=True)
class Recording:
    """What the player shows of one file.

    Attributes:
        path: the file.
        config: the run's configuration (the defaults if the file holds no ``bodylink/run``).
        states: the states, in time order.
        times_s: each state's daemon time ``t`` [s], for the timeline.
        events: the run's events (commands, status changes, the session's trial and target events).
        sessions: a session's messages with their times [s], in order (none outside a session).
        complete: the file was read to its footer; else ``note`` says where it stopped.
    """

    path: str
    config: Config
    states: tuple[StateMessage, ...]
    times_s: tuple[float, ...]
    events: tuple[EventMessage, ...]
    sessions: tuple[tuple[float, SessionMessage], ...]
    complete: bool
    note: str | None

    @property
    def start_s(self) -> float:
        return self.times_s[0]

    @property
    def end_s(self) -> float:
        return self.times_s[-1]

    def index_at(self, t_s: float) -> int:
        """The last state at or before ``t_s`` [s] (the first one before the start)."""
        return max(0, bisect.bisect_right(self.times_s, t_s) - 1)

    def session_at(self, t_s: float) -> SessionMessage | None:
        """The session message in force at ``t_s`` [s] (None before the first, or outside a session)."""
        index = bisect.bisect_right(self.sessions, t_s, key=lambda entry: entry[0]) - 1
        return None if index < 0 else self.sessions[index][1]

    def event_label(self, event: EventMessage) -> str:
        return f"{event.t - self.start_s:8.3f} s  {event.kind}: {event.detail}"


class _Extras:
    """Takes the reader's records: the run message and the session messages (states and events are
    the reader's own)."""

    def __init__(self) -> None:
        self.topics: dict[int, str] = {}
        self.run: dict[str, Any] | None = None
        self.sessions: list[tuple[float, SessionMessage]] = []

    def __call__(self, record: Any) -> None:
        if isinstance(record, Channel):
            self.topics[record.id] = record.topic
        elif isinstance(record, Message):
            topic = self.topics.get(record.channel_id)
            if topic == RUN_TOPIC and self.run is None:
                self.run = pydantic_core.from_json(record.data)
            elif topic == SESSION_TOPIC:
                try:
                    message = decode_session(record.data)
                except SessionCodecError:
                    return  # an intact record this version refuses: skipped, as the reader skips states
                self.sessions.append((message.t, message))


def load_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a recording for playing.

    Raises:
        RecordingError: no state could be read, or the recorded configuration is refused.
    """
    extras = _Extras()
    read = read_recording(path, on_record=extras)
    if not read.states:
        raise RecordingError(f"{os.fspath(path)}: no state to show ({read.error or 'the file holds none'})")
    try:
        config = (
            Config() if extras.run is None else parse_config(extras.run["config"], f"{path} (bodylink/run)")
        )
    except ConfigError as error:
        raise RecordingError(str(error)) from None
    states = tuple(sorted(read.states, key=lambda state: state.t))
    return Recording(
        path=os.fspath(path),
        config=config,
        states=states,
        times_s=tuple(state.t for state in states),
        events=read.events,
        sessions=tuple(extras.sessions),
        complete=read.complete,
        note=None if read.complete else read.error,
    )


class Playhead:
    """The timeline's time [s, daemon clock of the recording], moved by a wall clock while playing.

    Args:
        start_s: the recording's first time [s].
        end_s: its last [s]; playing stops there.
        now_s: the wall clock [s] (``time.monotonic`` in the viewer).
    """

    def __init__(self, start_s: float, end_s: float, now_s: Callable[[], float]) -> None:
        self.start_s = start_s
        self.end_s = end_s
        self._now_s = now_s
        self._at_s = start_s  # the time when playing began or last changed speed, or the paused time
        self._since_wall_s: float | None = None  # the wall time of that moment; None while paused
        self._speed = 1.0

    @property
    def playing(self) -> bool:
        return self._since_wall_s is not None

    @property
    def speed(self) -> float:
        return self._speed

    def time_s(self) -> float:
        """The timeline's time now; playing past the end stops at the end."""
        if self._since_wall_s is None:
            return self._at_s
        t_s = self._at_s + (self._now_s() - self._since_wall_s) * self._speed
        if t_s >= self.end_s:
            self._at_s, self._since_wall_s = self.end_s, None
            return self.end_s
        return t_s

    def play(self) -> None:
        """Play from the current time (from the start again when at the end)."""
        if self.playing:
            return
        if self._at_s >= self.end_s:
            self._at_s = self.start_s
        self._since_wall_s = self._now_s()

    def pause(self) -> None:
        self._at_s = self.time_s()
        self._since_wall_s = None

    def seek(self, t_s: float) -> None:
        """Jump to ``t_s`` [s] (within the recording); playing goes on from there."""
        self._at_s = min(max(t_s, self.start_s), self.end_s)
        if self._since_wall_s is not None:
            self._since_wall_s = self._now_s()

    def set_speed(self, speed: float) -> None:
        """Play ``speed`` times the recorded pace from now on (> 0)."""
        if not speed > 0.0:
            raise ValueError(f"speed {speed} must be > 0")
        self._at_s = self.time_s()
        if self._since_wall_s is not None:
            self._since_wall_s = self._now_s()
        self._speed = speed
