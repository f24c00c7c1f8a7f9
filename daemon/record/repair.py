"""Making a killed or damaged recording whole: a new, complete MCAP file of everything readable.

A recording whose process was killed has no summary and no footer. mcap's default reader
(``make_reader(file).iter_messages()``) starts from the footer and raises on such a file, although a
streaming read still recovers every chunk written before the kill. :func:`repair_recording` reads the
file with :func:`daemon.record.reader.read_recording` (the same checks, so the same first bad record)
and hands every record it passed to mcap's own :class:`~mcap.writer.Writer`, set up as the recorder
sets it up: the header (the original's profile and library), the schemas, the channels, every message
in file order (payload, log and publish times and sequence number unchanged), attachments and metadata,
then the chunk indexes, statistics, summary and footer. A metadata record named ``bodylink.repair``
says what the original was and where its damage began. Schema and channel ids are those the writer
assigns, in the order the original defined them (the recorder's own ids, for the recorder's files).

The new file is written to a temporary file next to its target, synced, then renamed over it: no
reader ever sees half a repaired file, and a crash during the repair leaves the input as it was. The
input is replaced only when asked (``in_place``); an existing output is never replaced. A file that is
already complete is left alone and nothing is written: it already opens in every MCAP reader.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from dataclasses import dataclass
from typing import IO

from mcap.records import Attachment, Channel, Header, McapRecord, Message, Metadata, Schema
from mcap.writer import Writer

from common.errors import BodylinkError
from daemon.record.reader import RecordingRead, read_recording
from daemon.record.writer import new_writer, sync_stream

REPAIRED_SUFFIX = ".repaired.mcap"
REPAIR_METADATA = "bodylink.repair"


class RepairError(BodylinkError):
    """Nothing was written: the input holds no readable message, or the output cannot be written."""


@dataclass(frozen=True)
class ChannelCount:
    """Messages kept on one channel of the repaired file."""

    topic: str
    channel_id: int
    messages: int


@dataclass(frozen=True)
class RepairResult:
    """What a repair kept, and where the original's damage began.

    Attributes:
        source: the file repaired.
        output: the complete file written; None when the source was already complete.
        channels: messages kept per channel, in the order the channels were defined.
        start_time_s: earliest log time kept [s]; None if none.
        end_time_s: latest log time kept [s]; None if none.
        damage_offset: byte offset of the source's first bad record (or its end when it was cut off);
            None when it was complete.
        damage: why reading the source stopped there; None when it was complete.
    """

    source: str
    output: str | None
    channels: tuple[ChannelCount, ...]
    start_time_s: float | None
    end_time_s: float | None
    damage_offset: int | None
    damage: str | None

    @property
    def already_complete(self) -> bool:
        return self.output is None

    @property
    def messages(self) -> int:
        return sum(channel.messages for channel in self.channels)


def repaired_path(path: str | os.PathLike[str]) -> str:
    """The default output of a repair: ``run.mcap`` gives ``run.repaired.mcap``; other names get it added."""
    name = os.fspath(path)
    stem = name[: -len(".mcap")] if name.endswith(".mcap") else name
    return stem + REPAIRED_SUFFIX


class _Copy:
    """Writes each record the reader passed into a new file, with the recorder's writer settings."""

    def __init__(self, stream: IO[bytes]) -> None:
        self._stream = stream
        self.writer: Writer | None = None
        self._schema_ids: dict[int, int] = {}  # source id -> id in the new file
        self._channel_ids: dict[int, int] = {}
        self.topics: dict[int, str] = {}  # new channel id -> topic
        self.counts: dict[int, int] = {}  # new channel id -> messages written

    def __call__(self, record: McapRecord) -> None:
        if isinstance(record, Header):  # the reader passes the header first, and once
            self.writer = new_writer(self._stream)
            self.writer.start(profile=record.profile, library=record.library)
            return
        writer = self.writer
        assert writer is not None, "the reader passes no record before the header"
        if isinstance(record, Message):
            channel_id = self._channel_ids[record.channel_id]  # the reader checked the channel
            writer.add_message(
                channel_id=channel_id,
                log_time=record.log_time,
                data=record.data,
                publish_time=record.publish_time,
                sequence=record.sequence,
            )
            self.counts[channel_id] += 1
        elif isinstance(record, Schema) and record.id not in self._schema_ids:
            self._schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in self._channel_ids:
            schema_id = 0 if record.schema_id == 0 else self._schema_ids[record.schema_id]
            channel_id = writer.register_channel(
                record.topic, record.message_encoding, schema_id, dict(record.metadata)
            )
            self._channel_ids[record.id] = channel_id
            self.topics[channel_id], self.counts[channel_id] = record.topic, 0
        elif isinstance(record, Attachment):
            writer.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, dict(record.metadata))

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def finish(self, source: str, read: RecordingRead) -> None:
        """The repair's own metadata record, then the last chunk, indexes, summary and footer."""
        assert self.writer is not None, "finish only a copy that read a header"
        provenance = {
            "source": os.path.basename(source),
            "damage_offset": str(read.error_offset),
            "damage": str(read.error),
            "messages_kept": str(self.messages),
        }
        self.writer.add_metadata(REPAIR_METADATA, provenance)
        self.writer.finish()  # type: ignore[no-untyped-call]

    def channels(self) -> tuple[ChannelCount, ...]:
        return tuple(ChannelCount(self.topics[i], i, self.counts[i]) for i in self.topics)


def _refusal(source: str, read: RecordingRead, copy: _Copy) -> str | None:
    """Why nothing can be written from this read, or None when there is something to keep."""
    if copy.writer is None and read.error_offset is None:  # the reason names the file already
        return f"{read.error}; nothing written"
    if copy.writer is None:
        return f"{source}: {read.error or 'no MCAP header'}; nothing written"
    if copy.messages == 0 and not read.complete:
        return (
            f"{source}: no message is readable before byte {read.error_offset} ({read.error}); "
            "nothing written"
        )
    return None


def _check_target(source: str, target: str) -> None:
    if not os.path.lexists(target):
        return
    with contextlib.suppress(OSError):
        if os.path.samefile(source, target):
            raise RepairError(f"{target} is the input: pass --in-place to replace it")
    raise RepairError(f"{target} exists and is not replaced: remove it or choose another output")


def _sync_folder(folder: str) -> None:
    """Make the rename itself durable (POSIX); where a folder cannot be opened there is nothing to sync."""
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(descriptor)
    finally:
        os.close(descriptor)


def repair_recording(
    path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *, in_place: bool = False
) -> RepairResult:
    """Write a complete copy of every message of ``path`` readable before its first damaged record.

    Args:
        path: the recording (typically one whose process was killed).
        out: the file to write (default :func:`repaired_path`); it must not exist.
        in_place: replace ``path`` itself (atomically, by a rename); excludes ``out``.

    Returns:
        What was kept; ``output`` is None (and nothing written) when ``path`` was already complete.

    Raises:
        RepairError: nothing readable (not an MCAP file, no message before the damage), or the output
            exists or cannot be written. Nothing is written then.
        ValueError: both ``out`` and ``in_place``.
    """
    source = os.fspath(path)
    if in_place and out is not None:
        raise ValueError("a repair either goes to another file or replaces the input, not both")
    # In place through a symbolic link: the link stays and names the repaired file.
    target = (
        os.path.realpath(source) if in_place else os.fspath(out) if out is not None else repaired_path(source)
    )
    if not in_place:
        _check_target(source, target)
    folder = os.path.dirname(os.path.abspath(target))
    try:
        descriptor, temporary = tempfile.mkstemp(
            prefix=f".{os.path.basename(target)}.", suffix=".tmp", dir=folder
        )
    except OSError as error:
        raise RepairError(f"cannot write {target}: {error.strerror or error}") from error
    try:
        with os.fdopen(descriptor, "wb") as stream:
            copy = _Copy(stream)
            read = read_recording(source, decode=False, on_record=copy)
            refusal = _refusal(source, read, copy)
            if refusal is not None:
                raise RepairError(refusal)
            result = RepairResult(
                source=source,
                output=None if read.complete else source if in_place else target,
                channels=copy.channels(),
                start_time_s=read.start_time_s,
                end_time_s=read.end_time_s,
                damage_offset=read.error_offset,
                damage=read.error,
            )
            if read.complete:
                return result
            copy.finish(source, read)
            stream.flush()
            sync_stream(stream)
        os.chmod(temporary, stat.S_IMODE(os.stat(source).st_mode))
        os.replace(temporary, target)
        _sync_folder(folder)
        return result
    except OSError as error:
        raise RepairError(f"cannot repair {source} into {target}: {error.strerror or error}") from error
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)


def describe_repair(result: RepairResult) -> str:
    """One paragraph: the file written, messages kept per channel, time span, where the damage began."""
    if result.output is None:
        return f"{result.source} is already complete: nothing to repair, no file written."
    kept = ", ".join(f"{c.messages} on {c.topic} (channel {c.channel_id})" for c in result.channels)
    parts = [
        f"Repaired {result.source} into {result.output} (complete).",
        f"Kept {result.messages} messages: {kept}.",
    ]
    if result.start_time_s is not None and result.end_time_s is not None:
        parts.append(
            f"Time span: {result.start_time_s:.3f} s to {result.end_time_s:.3f} s "
            f"({result.end_time_s - result.start_time_s:.3f} s)."
        )
    parts.append(
        f"The damage began at byte {result.damage_offset}: {result.damage}; nothing from there on was kept."
    )
    return " ".join(parts)
