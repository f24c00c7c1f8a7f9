"""Recording configuration: where the daemon's run is recorded (MCAP) and how often it reaches the disk."""

from __future__ import annotations

from pydantic import Field

from common.config_base import StrictModel


class RecordConfig(StrictModel):
    """Recording of every published state and every event to an MCAP file.

    Attributes:
        path: the MCAP file to write (an existing file is replaced); ``{start}`` in it becomes the
            start time (UTC, ``YYYYmmdd-HHMMSS``), so that a restart never overwrites the recording
            of the run before it; null: no recording.
        flush_interval_s: the recorder hands its buffer to the operating system at least this often, so
            a crash or ``kill -9`` loses at most this much of the end of the run [s].
    """

    path: str | None = Field(None, min_length=1, description="MCAP file to record to; null: no recording")
    flush_interval_s: float = Field(
        0.5,
        ge=0.05,
        le=10.0,
        description="longest time recorded data stays in the daemon's memory before it is written [s]",
    )
