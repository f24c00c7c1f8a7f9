"""What ``bodylink analyze PATH...`` reads: session folders and recordings, as participants' trials.

A PATH is a session folder (its ``run-*.mcap`` recordings, in run order; a replay's or a repaired
copy is not a run) or one recording. Each recording is read on its own (so many of them use every
core), then the recordings of one participant are merged: for each trial of the schedule the last
complete attempt counts, whichever run holds it (as the session's manifest says: a resumed session
redoes an interrupted trial in the next run). A plain ``bodylink run`` recording is one trial, and
counts even if its run ended before the last target.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from apps.analysis.recording import FileRead, RecordingReadError, TargetSamples

_RUN = re.compile(r"^run-\d+\.mcap$")


@dataclass(frozen=True, slots=True)
class Source:
    """One PATH: its recordings in order, and the participant name to use without a session's."""

    path: Path
    recordings: tuple[Path, ...]
    fallback_participant: str


@dataclass(slots=True)
class TrialData:
    """One trial of one participant: the targets of its attempt that counts (validated), and for each
    of its targets missed (given up at the session's time limit) how long it was shown [s]."""

    trial_index: int
    trial_name: str
    mode: str
    targets: list[TargetSamples]
    missed_s: list[float] = field(default_factory=list)


@dataclass(slots=True)
class ParticipantData:
    """Attributes:
    participant: the session's participant (or the recording's or folder's name).
    source: the PATH it came from.
    trials: its trials, in schedule order.
    simulated: its recordings' body input was the loopback's simulated participant.
    """

    participant: str
    source: str
    trials: list[TrialData] = field(default_factory=list)
    simulated: bool = False


def expand(paths: list[str]) -> list[Source]:
    """The recordings of each PATH, in order.

    Raises:
        RecordingReadError: a PATH that does not exist, or a folder without recordings.
    """
    sources = []
    for text in paths:
        path = Path(text)
        if path.is_dir():
            runs = tuple(sorted(child for child in path.iterdir() if _RUN.match(child.name)))
            if not runs:
                raise RecordingReadError(f"{path}: no run-*.mcap recording in this folder")
            sources.append(Source(path, runs, path.name))
        elif path.is_file():
            sources.append(Source(path, (path,), path.stem))
        else:
            raise RecordingReadError(f"{path}: no such session folder or recording")
    return sources


def merge(source: Source, reads: list[FileRead]) -> ParticipantData:
    """One participant from the reads of a source's recordings (in the source's order)."""
    named = [read.participant for read in reads if read.participant is not None]
    participant = named[0] if named else source.fallback_participant
    counted: dict[int, TrialData] = {}
    for read in reads:
        plain = read.participant is None
        for attempt in read.attempts:
            if (attempt.complete or plain) and (attempt.targets or attempt.missed_s):
                counted[attempt.trial_index] = TrialData(
                    attempt.trial_index, attempt.trial_name, attempt.mode, attempt.targets, attempt.missed_s
                )
    data = ParticipantData(participant, str(source.path), simulated=any(read.simulated for read in reads))
    data.trials = [counted[index] for index in sorted(counted)]
    return data
