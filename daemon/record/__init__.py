"""Recording of the daemon's run to MCAP (crash-safe writer) and a reader that survives damaged files."""

from daemon.record.reader import RecordingRead, describe, read_recording
from daemon.record.writer import (
    EVENTS_TOPIC,
    STATE_TOPIC,
    EventMessage,
    Recorder,
    RecordingOpenError,
)

__all__ = [
    "EVENTS_TOPIC",
    "STATE_TOPIC",
    "EventMessage",
    "Recorder",
    "RecordingOpenError",
    "RecordingRead",
    "describe",
    "read_recording",
]
