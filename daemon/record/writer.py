"""Crash-safe recording of the daemon's run: every state and event, appended to an MCAP file.

Layout of the file: the MCAP header, then one small zstd chunk per flush interval (each with a CRC of
its content and its message index), then, on :meth:`Recorder.close`, the summary and the footer. The
recorder flushes when it is called (no thread of its own): the first write at least ``flush_interval_s``
after the last flush writes the chunk and hands it to the operating system, so with a write every tick
a crash or ``kill -9`` loses at most the last interval (plus one tick); bytes the OS holds survive the
process (not a power cut: ``fsync`` per flush would stall the loop for milliseconds). ``close`` also
``fsync``s, so that a clean stop (SIGTERM) leaves a complete, durable file.

After a successful open the recorder never raises into the control loop: the first I/O error is logged,
counted in :attr:`Recorder.write_errors`, and recording stops (:attr:`Recorder.failed`); later writes
are counted in :attr:`Recorder.messages_dropped`.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
from collections.abc import Callable
from types import TracebackType
from typing import IO

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel, ConfigDict, Field

from common.errors import BodylinkError
from protocol.state import StateMessage, encode_state

LOGGER = logging.getLogger("bodylink.record")

STATE_TOPIC = "bodylink/state"
EVENTS_TOPIC = "bodylink/events"
LIBRARY = "bodylink"
PROFILE = ""
# A chunk is also closed when it grows past this, bounding the memory and the cost of one flush [bytes].
CHUNK_SIZE_BYTES = 256 * 1024

Opener = Callable[[str], IO[bytes]]


class EventMessage(BaseModel):
    """One event of the run: an operator command, a status change, or the reason of a stop."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    t: float = Field(description="daemon monotonic clock [s]")
    kind: str = Field(description="command | status | stop (or another short word)")
    detail: str = Field(description="what happened: the command and its reply, the new status, the reason")


def encode_event(event: EventMessage) -> bytes:
    """JSON bytes of an event (UTF-8)."""
    return event.model_dump_json().encode()


def decode_event(payload: bytes) -> EventMessage:
    """Parse and validate an event; raises ``pydantic.ValidationError`` on anything malformed."""
    return EventMessage.model_validate_json(payload)


class RecordingOpenError(BodylinkError, OSError):
    """The recording file cannot be created or its header cannot be written; the message names the path."""

    def __init__(self, errno: int | None, message: str, path: str = "") -> None:
        OSError.__init__(self, errno, message)  # an OSError as before: errno and strerror
        self.evidence = {"path": path, "errno": errno}


def _open_for_writing(path: str) -> IO[bytes]:
    return open(path, "wb")


def _nanoseconds(time_s: float) -> int:
    """MCAP log time [ns] of a daemon time [s]: MCAP times are unsigned, so a bad time becomes 0."""
    try:
        if not math.isfinite(time_s) or time_s <= 0.0:
            return 0
        return min(round(time_s * 1e9), 2**64 - 1)
    except TypeError:  # not a number at all: still never an exception into the control loop
        return 0


def new_writer(stream: IO[bytes]) -> Writer:
    """An MCAP writer with the recorder's settings (chunked, zstd, CRCs on chunks and on the data
    outside them, which the reader checks): the recorder's files and repaired ones alike."""
    return Writer(
        stream,
        chunk_size=CHUNK_SIZE_BYTES,
        compression=CompressionType.ZSTD,
        use_chunking=True,
        enable_crcs=True,
        # Covers the bytes outside the chunks too (message indexes): the reader checks it.
        enable_data_crcs=True,
    )


def sync_stream(stream: IO[bytes]) -> None:
    """``fsync`` a real file; a stream without a file descriptor has nothing to sync."""
    try:
        descriptor = stream.fileno()
    except (AttributeError, io.UnsupportedOperation):
        return
    os.fsync(descriptor)


def _register(writer: Writer, topic: str, schema_name: str, model: type[BaseModel]) -> int:
    """A JSON channel on ``topic`` whose schema is the model's JSON schema; returns the channel id."""
    schema = json.dumps(model.model_json_schema(), sort_keys=True).encode()
    schema_id = writer.register_schema(name=schema_name, encoding=SchemaEncoding.JSONSchema, data=schema)
    return writer.register_channel(topic=topic, message_encoding=MessageEncoding.JSON, schema_id=schema_id)


class Recorder:
    """Appends states and events to an MCAP file, flushing to the OS every ``flush_interval_s``.

    Args:
        path: the file to create (replaced if it exists).
        flush_interval_s: longest time a written message stays in this process's memory [s] (on the
            ``now_s`` clock).
        now_s: the daemon's monotonic clock [s]; it decides when a flush is due.
        opener: opens ``path`` for binary writing (tests pass a failing disk).

    Counters: ``messages_written`` (accepted; after a write error those since the last flush are lost
    with it), ``messages_dropped`` (refused: after a write error, or not encodable), ``write_errors``
    (0 or 1: the first stops the recording), ``encode_errors``, ``flushes``. Not thread-safe: call it
    from the control loop's thread only.

    Raises:
        RecordingOpenError: the file cannot be created or its header cannot be written.
        ValueError: ``flush_interval_s`` is not a positive number.
    """

    def __init__(
        self,
        path: str,
        flush_interval_s: float,
        now_s: Callable[[], float],
        *,
        opener: Opener = _open_for_writing,
    ) -> None:
        if not flush_interval_s > 0.0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self.path = str(path)
        self.flush_interval_s = flush_interval_s
        self._now_s = now_s
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._closed = False
        self.write_errors = 0
        self.encode_errors = 0
        self.messages_written = 0
        self.messages_dropped = 0
        self.flushes = 0
        self._event_sequence = 0
        self._sequences: dict[int, int] = {}
        try:
            self._stream = opener(self.path)
            self._writer = new_writer(self._stream)
            self._writer.start(profile=PROFILE, library=LIBRARY)
            self._state_channel = _register(self._writer, STATE_TOPIC, "bodylink.StateMessage", StateMessage)
            self._event_channel = _register(self._writer, EVENTS_TOPIC, "bodylink.EventMessage", EventMessage)
            # The header reaches the disk now: a path that cannot take data fails here, not mid-run.
            self._writer.flush()  # type: ignore[no-untyped-call]
        except OSError as error:
            self._discard_stream()
            raise RecordingOpenError(
                error.errno, f"cannot record to {self.path}: {error.strerror or error}", str(self.path)
            ) from error
        self._last_flush_s = now_s()

    @property
    def failed(self) -> bool:
        """True once an I/O error stopped the recording."""
        return self.write_errors > 0

    @property
    def closed(self) -> bool:
        return self._closed

    def write_state(self, state: StateMessage, log_time_s: float) -> None:
        """Record one state (encoded with :func:`protocol.state.encode_state`); never raises.

        Args:
            state: the message the daemon published this tick.
            log_time_s: when it was published, on the daemon clock [s].
        """
        try:
            payload = encode_state(state)
            sequence = int(state.seq) & 0xFFFFFFFF
        except Exception as error:  # a malformed model_construct'ed message: drop it, keep recording
            self._encode_failed(STATE_TOPIC, error)
            return
        self._add(self._state_channel, payload, log_time_s, sequence)

    def write_event(self, kind: str, detail: str, log_time_s: float, *, flush_now: bool = False) -> None:
        """Record one event on ``bodylink/events``; never raises.

        Args:
            kind: command | status | stop (a short word).
            detail: what happened, for a person reading the recording.
            log_time_s: when it happened, on the daemon clock [s].
            flush_now: hand it (and everything before it) to the OS at once: for a stop or a fault,
                whose reason must survive a crash that may follow.
        """
        try:
            payload = encode_event(EventMessage(t=log_time_s, kind=kind, detail=detail))
        except Exception as error:
            self._encode_failed(EVENTS_TOPIC, error)
            return
        self._event_sequence += 1
        self._add(self._event_channel, payload, log_time_s, self._event_sequence & 0xFFFFFFFF)
        if flush_now:
            self.flush()

    def channel(self, topic: str, schema_name: str, model: type[BaseModel]) -> int | None:
        """Register one more JSON channel (``model``'s JSON schema); returns its id for
        :meth:`write`, None once the recording has failed. Never raises."""
        writer = self._writer
        if writer is None:
            return None
        try:
            channel_id = _register(writer, topic, schema_name, model)
        except Exception as error:
            self._fail(error)
            return None
        self._sequences[channel_id] = 0
        return channel_id

    def write(self, channel_id: int | None, payload: bytes, log_time_s: float) -> None:
        """Append an encoded message to a channel of :meth:`channel`; never raises (a message for
        no channel, after a failure, is counted as dropped)."""
        if channel_id is None or channel_id not in self._sequences:
            self.messages_dropped += 1
            return
        sequence = self._sequences[channel_id] = self._sequences[channel_id] + 1
        self._add(channel_id, payload, log_time_s, sequence & 0xFFFFFFFF)

    def _add(self, channel_id: int, payload: bytes, log_time_s: float, sequence: int) -> None:
        writer = self._writer
        if writer is None:
            self.messages_dropped += 1
            return
        log_time_ns = _nanoseconds(log_time_s)
        accepted = False
        try:
            writer.add_message(
                channel_id=channel_id,
                log_time=log_time_ns,
                data=payload,
                publish_time=log_time_ns,
                sequence=sequence,
            )
            accepted = True
            self.messages_written += 1
            now_s = self._now_s()
            if now_s - self._last_flush_s >= self.flush_interval_s:
                self._last_flush_s = now_s
                self.flushes += 1
                writer.flush()  # type: ignore[no-untyped-call]
        except Exception as error:  # the writer's state is unknown after any error: stop recording
            self.messages_dropped += 0 if accepted else 1
            self._fail(error)

    def flush(self) -> None:
        """Write everything recorded so far and hand it to the OS now; never raises."""
        if self._writer is None:
            return
        try:
            self._last_flush_s = self._now_s()
            self.flushes += 1
            self._writer.flush()  # type: ignore[no-untyped-call]
        except Exception as error:
            self._fail(error)

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, ``fsync`` and close; never raises.

        After a write error the file is closed as it is (the reader reports where it ends).
        """
        if self._closed:
            return
        self._closed = True
        writer, stream = self._writer, self._stream
        self._writer = None
        if writer is not None and stream is not None:
            try:
                writer.finish()  # type: ignore[no-untyped-call]
                stream.flush()
                sync_stream(stream)
            except Exception as error:
                self._fail(error)
        self._discard_stream()
        if self.failed:
            LOGGER.warning(
                "recording %s is incomplete: %d messages written, %d dropped after a write error",
                self.path,
                self.messages_written,
                self.messages_dropped,
            )

    def _encode_failed(self, topic: str, error: Exception) -> None:
        self.encode_errors += 1
        self.messages_dropped += 1
        if self.encode_errors == 1:
            LOGGER.error("recording %s: a %s message cannot be encoded, dropped: %s", self.path, topic, error)

    def _fail(self, error: Exception) -> None:
        self.write_errors += 1
        self._writer = None
        LOGGER.error("recording %s stopped by a write error: %s", self.path, error)
        self._discard_stream()

    def _discard_stream(self) -> None:
        stream, self._stream = self._stream, None
        if stream is None:
            return
        try:
            stream.close()
        except Exception as error:  # a buffered flush that fails again on close: nothing more to save
            LOGGER.debug("recording %s: closing after an error: %s", self.path, error)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


__all__ = [
    "EVENTS_TOPIC",
    "STATE_TOPIC",
    "EventMessage",
    "Recorder",
    "RecordingOpenError",
    "decode_event",
    "encode_event",
]
