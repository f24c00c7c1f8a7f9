"""One recording read into typed per-target arrays: what the metrics need, and nothing else.

The recording's ``bodylink/events`` give each target's t0 and tf (:mod:`apps.analysis.events`) and
its ``bodylink/state`` messages, one per tick, give between them the body pose E_H in W
(``body_pose_in_world``), the link x_{H->E*} (``link_in_body``) and the desired point x_{W->E*}
(``desired_position_in_world``). Every metric of the paper needs these at t0 and tf only, except
the control distribution of a target where two inputs act (dual and mixed modes), which is a curve
over normalised time: for it the states at :data:`CURVE_POINTS` instants evenly spread over [t0, tf]
are kept (the nearest tick to each). In mixed mode the link is re-shaped to the desired point every
tick, so the joystick's share is not the link's change: it is the joystick velocity each tick applied
(``joystick_velocity_in_world``, on the joystick's axes) times that tick's step, summed from t0,
for which every state of a mixed target is read (its one field, not the whole JSON). So of the ~200
states a second only a few per target are decoded (JSON), and no other
message is touched: the states' times and places come from the chunks' message indexes, a chunk's
worth at a time (:mod:`apps.analysis.mcap_scan`), so reading a recording costs far less than
iterating it with the ``mcap`` library.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from apps.analysis.events import AttemptSpan, EventReader, TargetSpan
from apps.analysis.mcap_scan import Chunk, McapScanError, scan_chunks
from common.errors import BodylinkError

STATE_TOPIC = "bodylink/state"
EVENTS_TOPIC = "bodylink/events"
RUN_TOPIC = "bodylink/run"
TOPICS = frozenset((STATE_TOPIC, EVENTS_TOPIC, RUN_TOPIC))
CURVE_POINTS = 101  # normalised time 0, 0.01, ..., 1 for the control-distribution curves
# An event's time and its tick's state time may differ in the last bits (rounded apart) [s].
SAME_TICK_S = 1e-6
TWO_INPUT_MODES = ("dual", "mixed")  # the modes whose control distribution is measured
_JOYSTICK_VELOCITY = re.compile(rb'"joystick_velocity_in_world":\s*\[([^\]]*)\]')
_NAN3 = (float("nan"),) * 3
_NAN4 = (float("nan"),) * 4


class RecordingReadError(BodylinkError, ValueError):
    """A recording the analysis cannot read (the message names the file and what to do)."""


@dataclass(frozen=True, slots=True)
class TargetSamples:
    """The states of one validated target, at t0, tf and (dual mode) instants between.

    Attributes:
        index: the target's index in its trial (0-based).
        t0_s, tf_s: its appearance and validation, daemon time [s].
        t_s: the times of the samples kept, shape (n,), ``t_s[0] == t0_s`` and ``t_s[-1] == tf_s``.
        body_position_in_world: E_H's origin in W [m], (n, 3); NaN where the state had no body pose.
        body_quat_xyzw: E_H's orientation in W, (n, 4); NaN likewise.
        link_in_body: x_{H->E*}, the link in E_H [m], (n, 3).
        desired_in_world: x_{W->E*}, the desired point in W [m], (n, 3).
        mode: the control mode of the states (the first one's).
        joystick_travel_in_world: mixed mode: the joystick's travel since t0 at each sample, the sum of
            every tick's applied joystick velocity times its step, (n, 3) [m]; None in other modes.
    """

    index: int
    t0_s: float
    tf_s: float
    t_s: NDArray[np.float64]
    body_position_in_world: NDArray[np.float64]
    body_quat_xyzw: NDArray[np.float64]
    link_in_body: NDArray[np.float64]
    desired_in_world: NDArray[np.float64]
    mode: str
    joystick_travel_in_world: NDArray[np.float64] | None = None


@dataclass(slots=True)
class AttemptRead:
    """One attempt at a trial in one recording: its targets' samples, and how long each of its missed
    targets was shown [s]."""

    trial_index: int
    trial_name: str
    mode: str
    complete: bool
    targets: list[TargetSamples] = field(default_factory=list)
    missed_s: list[float] = field(default_factory=list)


@dataclass(slots=True)
class FileRead:
    """What one recording holds for the analysis: its participant (None in a plain run), its attempts,
    its count of states, and whether its body input was the loopback's simulated participant (the
    run's configuration, ``bodylink/run``, says)."""

    path: str
    participant: str | None
    attempts: list[AttemptRead]
    states: int
    simulated: bool = False


# A run of one chunk's state messages: the chunk, their times [s] and their offsets in it.
_Part = tuple[Chunk, NDArray[np.float64], NDArray[np.uint64]]


@dataclass(slots=True)
class _Window:
    """A target being read: its states so far, as runs of one chunk's state messages."""

    span: TargetSpan | None  # None while the target is shown and not yet validated
    t0_s: float
    attempt: AttemptRead
    parts: list[_Part] = field(default_factory=list)

    @property
    def tf_s(self) -> float:
        return np.inf if self.span is None else self.span.tf_s

    def take(self, chunk: Chunk, times_s: NDArray[np.float64], offsets: NDArray[np.uint64]) -> None:
        """The states of ``chunk`` (their times [s], in order) with t0 <= t <= tf."""
        low = int(np.searchsorted(times_s, self.t0_s - SAME_TICK_S, side="left"))
        high = int(np.searchsorted(times_s, self.tf_s + SAME_TICK_S, side="right"))
        if high > low:
            self.parts.append((chunk, times_s[low:high], offsets[low:high]))


def _sample(
    payload: bytes,
) -> tuple[float, str, tuple[float, ...], tuple[float, ...], list[float], list[float]]:
    state = json.loads(payload)
    pose = state["body_pose_in_world"]
    position = _NAN3 if pose is None else tuple(pose["position"])
    quat = _NAN4 if pose is None else tuple(pose["quat_xyzw"])
    return (
        state["t"],
        state["mode"],
        position,
        quat,
        state["link_in_body"],
        state["desired_position_in_world"],
    )


def _samples(span: TargetSpan, parts: list[_Part]) -> TargetSamples:
    """Decode the states to keep of a target window (t0 <= t <= tf, in time order)."""
    times = np.concatenate([part[1] for part in parts])
    ends = np.cumsum([part[1].size for part in parts])

    def payload(k: int) -> bytes:
        part = int(np.searchsorted(ends, k, side="right"))
        chunk, _, offsets = parts[part]
        return chunk.payload(int(offsets[k - (int(ends[part - 1]) if part else 0)]))

    first = _sample(payload(0))
    picks = [0, len(times) - 1]
    if first[1] in TWO_INPUT_MODES and len(times) > 1:
        wanted = span.t0_s + np.linspace(0.0, 1.0, CURVE_POINTS) * (span.tf_s - span.t0_s)
        right = np.clip(np.searchsorted(times, wanted), 1, len(times) - 1)
        nearer_left = (wanted - times[right - 1]) <= (times[right] - wanted)
        picks = np.where(nearer_left, right - 1, right).tolist()
    decoded = [first if pick == 0 else _sample(payload(pick)) for pick in picks]
    travel = None
    if first[1] == "mixed":
        travel = _joystick_travel(times, [payload(k) for k in range(len(times))])[picks]
    return TargetSamples(
        index=span.index,
        t0_s=span.t0_s,
        tf_s=span.tf_s,
        t_s=np.array([row[0] for row in decoded], dtype=np.float64),
        body_position_in_world=np.array([row[2] for row in decoded], dtype=np.float64),
        body_quat_xyzw=np.array([row[3] for row in decoded], dtype=np.float64),
        link_in_body=np.array([row[4] for row in decoded], dtype=np.float64),
        desired_in_world=np.array([row[5] for row in decoded], dtype=np.float64),
        mode=first[1],
        joystick_travel_in_world=travel,
    )


def _joystick_velocity(payload: bytes) -> tuple[float, float, float]:
    """A state's ``joystick_velocity_in_world`` [m/s], by its one field (the whole JSON if the field
    is not written as the daemon writes it)."""
    match = _JOYSTICK_VELOCITY.search(payload)
    values = match[1].split(b",") if match else json.loads(payload)["joystick_velocity_in_world"]
    x, y, z = (float(value) for value in values)
    return x, y, z


def _joystick_travel(times_s: NDArray[np.float64], payloads: list[bytes]) -> NDArray[np.float64]:
    """The joystick's travel since the first state, at each state, (n, 3) [m]: a tick's velocity
    applies over its own step (the time since the tick before), as the link integrates it."""
    velocities = np.array([_joystick_velocity(p) for p in payloads], dtype=np.float64).reshape(-1, 3)
    steps = np.diff(times_s, prepend=times_s[0])
    return np.asarray(np.cumsum(velocities * steps[:, None], axis=0), dtype=np.float64)


def read_file(path: str | os.PathLike[str]) -> FileRead:
    """Read one recording (a complete MCAP file) into its attempts and targets.

    Chunk by chunk: its events first (they open, validate or drop target windows), then its states,
    which each live window takes by time (a tick's events are written before its state, so a window
    opened by an event takes that tick's state and later ones).

    Raises:
        RecordingReadError: the file is missing, not an MCAP file, or damaged (a killed run's file
            is read up to its last whole chunk).
    """
    events = EventReader()
    attempts: dict[int, AttemptRead] = {}  # id(AttemptSpan) -> its read
    open_window: _Window | None = None
    closing: list[_Window] = []  # validated, waiting for the states up to tf
    states = 0
    simulated = False

    def attempt_of(span: AttemptSpan) -> AttemptRead:
        read = attempts.get(id(span))
        if read is None:
            read = attempts[id(span)] = AttemptRead(span.trial_index, span.trial_name, span.mode, False)
        return read

    def finish(window: _Window) -> None:
        if window.span is not None and window.parts:
            window.attempt.targets.append(_samples(window.span, window.parts))

    try:
        for chunk in scan_chunks(path, TOPICS):
            for _, payload in chunk.payloads(RUN_TOPIC):
                body = json.loads(payload).get("config", {}).get("inputs", {}).get("body", {})
                simulated = body.get("kind") == "simulated"
            for _, payload in chunk.payloads(EVENTS_TOPIC):
                event = json.loads(payload)
                t_s = event["t"]
                validated = events.take(event["kind"], event["detail"], t_s)
                if validated is not None and open_window is not None:
                    open_window.span = validated
                    closing.append(open_window)
                    open_window = None
                current = events.current
                if event["kind"] == "target" and current is not None and event["detail"].startswith("shown"):
                    open_window = _Window(None, t_s, attempt_of(current))
                elif current is None:
                    open_window = None
            count = chunk.count(STATE_TOPIC)
            states += count
            if count == 0 or (open_window is None and not closing):
                continue  # outside every target: not even the states' times are read
            times_s = chunk.times_ns[STATE_TOPIC].astype(np.float64) / 1e9
            offsets = chunk.offsets[STATE_TOPIC]
            for window in closing:
                window.take(chunk, times_s, offsets)
            if open_window is not None:
                open_window.take(chunk, times_s, offsets)
            while closing and times_s[-1] > closing[0].tf_s + SAME_TICK_S:
                finish(closing.pop(0))  # its last state is in: later chunks are later in time
    except FileNotFoundError:
        raise RecordingReadError(f"{path}: no such recording") from None
    except (McapScanError, OSError, ValueError, KeyError) as error:
        raise RecordingReadError(f"{path}: not a readable recording: {error}") from error
    for window in closing:
        finish(window)
    for span in events.attempts:
        read = attempt_of(span)
        read.complete = span.complete
        read.missed_s = span.missed_s
        if not read.mode and read.targets:  # a plain run's trial: its mode is the states'
            read.mode = read.targets[0].mode
            read.trial_name = f"{read.mode.capitalize()} 1"
    attempts_read = [attempt_of(span) for span in events.attempts]
    return FileRead(str(path), events.participant, attempts_read, states, simulated)
