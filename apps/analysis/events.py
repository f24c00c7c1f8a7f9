"""The task's events of a recording (channel ``bodylink/events``), read as trials and targets.

A study session (:mod:`daemon.session.session_task`) writes, as ``kind: detail``::

    session: start: participant P07, 7 trials, 0 complete, recording run-001.mcap   (or resume: ...)
    trial:   start 4 Body 2 (body), trial 5/7, attempt 1[, redo]
    target:  shown 3 (Body 2)
    target:  validated 3 in 2.345 s (Body 2)
    target:  missed 3 after 20.000 s (Body 2)      (session.target_time_limit_s: given up)
    trial:   end 4 Body 2: 30 targets, complete  |  end 4 Body 2: 12 targets, 18 missed, complete
             |  abort 4 Body 2 after ...  |  interrupted 4 Body 2: ...

and a plain ``bodylink run`` trial (:mod:`daemon.task.task`) writes ``trial: start: 30 targets``,
``target: shown K``, ``target: reached K in X s`` and ``trial: done``. A target's t0 is the time of
its ``shown`` event and tf that of its ``validated`` (``reached``) event: the ticks that showed and
validated it; of a missed target, only how long it was shown. These are the only facts the analysis takes from
events; everything else comes from the state messages between t0 and tf.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from common.vocabulary import MODES

_SESSION = re.compile(r"^(?:start|resume): participant (?P<participant>[A-Za-z0-9_.\-]+),")
_TRIAL_START = re.compile(rf"^start (?P<index>\d+) (?P<name>.+) \((?P<mode>{'|'.join(MODES)})\), trial ")
_TRIAL_END = re.compile(r"^end (?P<index>\d+) .+: \d+ targets(?:, \d+ missed)?, complete$")
_MISSED = re.compile(r"^missed (?P<index>\d+) after ")
_TRIAL_CUT = re.compile(r"^(?:abort|interrupted) (?P<index>\d+) ")
_SHOWN = re.compile(r"^shown (?P<index>\d+)(?: \(.*\))?$")
_VALIDATED = re.compile(r"^(?:validated|reached) (?P<index>\d+) in ")
PLAIN_TRIAL_START = re.compile(r"^start: \d+ targets$")


@dataclass(slots=True)
class TargetSpan:
    """One validated target: its index in the trial and its daemon times [s]."""

    index: int
    t0_s: float
    tf_s: float


@dataclass(slots=True)
class AttemptSpan:
    """One attempt at a trial in one recording.

    Attributes:
        trial_index: the trial's place in the schedule (0 for a plain run).
        trial_name: "Body 2" (a plain run: its mode and 1, set from the states).
        mode: the trial's control mode ("" until known, for a plain run).
        complete: the attempt ended with every target validated or missed.
        targets: the validated targets, in order.
        missed_s: for each target missed (given up at the session's time limit), how long it was
            shown [s].
    """

    trial_index: int
    trial_name: str
    mode: str
    complete: bool = False
    targets: list[TargetSpan] = field(default_factory=list)
    missed_s: list[float] = field(default_factory=list)


class EventReader:
    """Takes the events of one recording in order and builds its attempts.

    Attributes:
        participant: named by the session's start or resume event (None in a plain run).
        attempts: every attempt begun, in order.
    """

    def __init__(self) -> None:
        self.participant: str | None = None
        self.attempts: list[AttemptSpan] = []
        self._current: AttemptSpan | None = None
        self._shown: tuple[int, float] | None = None

    @property
    def current(self) -> AttemptSpan | None:
        """The attempt under way (targets are being shown), if any."""
        return self._current

    def take(self, kind: str, detail: str, t_s: float) -> TargetSpan | None:
        """One event at daemon time ``t_s`` [s]; returns the target it validated, if it did."""
        if kind == "session":
            match = _SESSION.match(detail)
            if match:
                self.participant = match["participant"]
        elif kind == "trial":
            self._trial(detail)
        elif kind == "target" and self._current is not None:
            shown = _SHOWN.match(detail)
            if shown:
                self._shown = (int(shown["index"]), t_s)
                return None
            missed = _MISSED.match(detail)
            if missed and self._shown is not None and self._shown[0] == int(missed["index"]):
                self._current.missed_s.append(t_s - self._shown[1])
                self._shown = None
                return None
            validated = _VALIDATED.match(detail)
            if validated and self._shown is not None and self._shown[0] == int(validated["index"]):
                span = TargetSpan(self._shown[0], self._shown[1], t_s)
                self._current.targets.append(span)
                self._shown = None
                return span
        return None

    def _trial(self, detail: str) -> None:
        start = _TRIAL_START.match(detail)
        if start:
            self._begin(AttemptSpan(int(start["index"]), start["name"], start["mode"]))
        elif PLAIN_TRIAL_START.match(detail):
            self._begin(AttemptSpan(0, "", ""))
        elif self._current is not None and (detail == "done" or _TRIAL_END.match(detail)):
            self._current.complete = True
            self._current, self._shown = None, None
        elif _TRIAL_CUT.match(detail):
            self._current, self._shown = None, None

    def _begin(self, attempt: AttemptSpan) -> None:
        self.attempts.append(attempt)
        self._current, self._shown = attempt, None
