"""The messages of a few topics of an MCAP recording, chunk by chunk, found by the chunks' own indexes.

The ``mcap`` library's reader builds a Python object for every record of every chunk (four per
tick in a bodylink recording: inputs, feedback, state), which costs more than everything the
analysis does with the few it needs. This scan walks the file's top-level records by their opcode
and length (the MCAP format: ``opcode u8, length u64``, little-endian, then the content):

- every chunk is decompressed (zstd, as the recorder writes, or none) and its CRC checked, so a
  damaged file is refused wherever the damage is;
- the MessageIndex records that follow a chunk give, per channel, every message's log time and
  offset in the chunk as one array (:class:`Chunk`): nothing per message is done in Python, and a
  payload is sliced only when the analysis asks for it;
- a chunk with no index after it (a writer that writes none, or a killed run's last chunk, whose
  indexes were cut) is walked record by record instead, which gives the same arrays;
- the channels' topics come from the Channel records, which the writer puts in the chunk before the
  first message of the channel.

Summary records after DataEnd are not read, so a file cut by a killed run yields every whole chunk
before the cut.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zstandard
from numpy.typing import NDArray

MAGIC = b"\x89MCAP0\r\n"
OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_DATA_END = 0x04, 0x05, 0x06, 0x07, 0x0F
_RECORD = struct.Struct("<BQ")  # opcode, content length
_CHUNK = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed CRC
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_PAYLOAD_AT = _RECORD.size + _MESSAGE.size  # a message record's payload, from the record's start
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])  # one MessageIndex entry
_EMPTY = np.zeros(0, dtype=np.uint64)


class McapScanError(ValueError):
    """The file is not an MCAP file, or a record or chunk in it is damaged (the message says where)."""


@dataclass(frozen=True, slots=True)
class Chunk:
    """The messages of the asked-for topics in one chunk (or in the file's unchunked records).

    Attributes:
        buffer: the chunk's uncompressed records (or the whole file, for unchunked records).
        times_ns: per topic, the messages' log times [ns], in file order.
        offsets: per topic, the byte offset of each message record in ``buffer``, in the same order.
    """

    buffer: bytes
    times_ns: dict[str, NDArray[np.uint64]]
    offsets: dict[str, NDArray[np.uint64]]

    def count(self, topic: str) -> int:
        return int(self.times_ns.get(topic, _EMPTY).size)

    def payload(self, offset: int) -> bytes:
        """The payload of the message record at ``offset``."""
        (length,) = _U64.unpack_from(self.buffer, offset + 1)
        return self.buffer[offset + _PAYLOAD_AT : offset + _RECORD.size + length]

    def payloads(self, topic: str) -> Iterator[tuple[int, bytes]]:
        """``(log_time_ns, payload)`` of every message of ``topic`` here, in file order."""
        times, offsets = self.times_ns.get(topic, _EMPTY), self.offsets.get(topic, _EMPTY)
        for time_ns, offset in zip(times.tolist(), offsets.tolist(), strict=True):
            yield time_ns, self.payload(offset)


def _records(buffer: bytes, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """``(opcode, content start, content end)`` of the records in ``buffer[start:end]``; stops at a
    record cut short (a killed run's last one) or at DataEnd."""
    position = start
    header = _RECORD.size
    while position + header <= end:
        opcode, length = _RECORD.unpack_from(buffer, position)
        content = position + header
        if content + length > end or opcode == OP_DATA_END:
            return
        yield opcode, content, content + length
        position = content + length


class _Channels:
    """The channels seen so far: their topics, where they are among the asked-for ones."""

    def __init__(self, topics: frozenset[str]) -> None:
        self._topics = topics
        self.asked: dict[int, str] = {}  # channel id -> topic, for the asked-for topics
        self.seen: set[int] = set()  # every channel id whose Channel record was read (or given up on)

    def read(self, buffer: bytes, content: int) -> None:
        """Take the Channel record whose content starts at ``content``."""
        (channel_id,) = _U16.unpack_from(buffer, content)
        (topic_length,) = _U32.unpack_from(buffer, content + 4)
        topic = buffer[content + 8 : content + 8 + topic_length].decode()
        self.seen.add(channel_id)
        if topic in self._topics:
            self.asked[channel_id] = topic


def scan_chunks(path: str | os.PathLike[str], topics: frozenset[str]) -> Iterator[Chunk]:
    """The chunks of ``path`` in file order, each with the messages of ``topics`` it holds.

    Raises:
        McapScanError: not an MCAP file, a chunk whose CRC or compression is wrong, or an index that
            points outside its chunk.
    """
    data = Path(path).read_bytes()
    if not data.startswith(MAGIC):
        raise McapScanError(f"{path}: not an MCAP file (no MCAP magic)")
    channels = _Channels(topics)
    decompressor = zstandard.ZstdDecompressor()
    pending: tuple[bytes, int] | None = None  # the last chunk read, waiting for its indexes
    indexes: dict[int, NDArray[np.void]] = {}
    loose: list[tuple[int, int, int]] = []  # unchunked Channel and Message records
    for opcode, start, end in _records(data, len(MAGIC), len(data)):
        if opcode == OP_MESSAGE_INDEX and pending is not None:
            (channel_id,) = _U16.unpack_from(data, start)
            (length,) = _U32.unpack_from(data, start + 2)
            if length % _ENTRY.itemsize or start + 6 + length > end:
                raise McapScanError(f"{path}: byte {start}: message index damaged")
            indexes[channel_id] = np.frombuffer(data, _ENTRY, length // _ENTRY.itemsize, start + 6)
            continue
        if pending is not None:
            yield _indexed(path, *pending, indexes, channels)
            pending, indexes = None, {}
        if opcode in (OP_CHANNEL, OP_MESSAGE):
            loose.append((opcode, start, end))
            continue
        if loose:
            yield _arrays(data, iter(loose), channels)
            loose = []
        if opcode == OP_CHUNK:
            pending = (_decompressed(path, data, start, decompressor), start)
    if pending is not None:
        # The last chunk of a file cut by a killed run may have lost some of its indexes: walk it.
        yield _walked(pending[0], channels)
    if loose:
        yield _arrays(data, iter(loose), channels)


def _decompressed(
    path: str | os.PathLike[str], data: bytes, start: int, decompressor: zstandard.ZstdDecompressor
) -> bytes:
    _, _, size, crc = _CHUNK.unpack_from(data, start)
    at = start + _CHUNK.size
    (name_length,) = _U32.unpack_from(data, at)
    compression = data[at + 4 : at + 4 + name_length].decode()
    at += 4 + name_length
    (records_length,) = _U64.unpack_from(data, at)
    compressed = data[at + 8 : at + 8 + records_length]
    if compression == "zstd":
        try:
            chunk = decompressor.decompress(compressed, max_output_size=size)
        except zstandard.ZstdError as error:
            raise McapScanError(f"{path}: byte {start}: chunk not decompressed ({error})") from None
    elif compression == "":
        chunk = compressed
    else:
        raise McapScanError(f"{path}: byte {start}: chunk compression {compression!r} not supported")
    if crc != 0 and zlib.crc32(chunk) != crc:
        raise McapScanError(f"{path}: byte {start}: chunk CRC mismatch (damaged)")
    return chunk


def _indexed(
    path: str | os.PathLike[str],
    chunk: bytes,
    start: int,
    indexes: dict[int, NDArray[np.void]],
    channels: _Channels,
) -> Chunk:
    if not indexes:
        return _walked(chunk, channels)  # a writer that writes no index
    if not channels.seen.issuperset(indexes):
        for opcode, content, _ in _records(chunk, 0, len(chunk)):  # a channel's first chunk
            if opcode == OP_CHANNEL:
                channels.read(chunk, content)
        # A channel whose record is in no chunk (the writer put it in the summary only) is none of
        # the asked-for topics' as far as this scan can tell: not looked for again.
        channels.seen.update(indexes)
    times, offsets = {}, {}
    for channel_id, entries in indexes.items():
        topic = channels.asked.get(channel_id)
        if topic is None:
            continue
        at = entries["offset"]
        if at.size and int(at.max()) + _PAYLOAD_AT > len(chunk):
            raise McapScanError(f"{path}: byte {start}: message index points outside its chunk")
        times[topic], offsets[topic] = entries["log_time"], at
    return Chunk(chunk, times, offsets)


def _walked(chunk: bytes, channels: _Channels) -> Chunk:
    """A chunk's arrays from its records themselves (no index to read them from)."""
    return _arrays(chunk, _records(chunk, 0, len(chunk)), channels)


def _arrays(buffer: bytes, records: Iterator[tuple[int, int, int]], channels: _Channels) -> Chunk:
    times: dict[str, list[int]] = {}
    offsets: dict[str, list[int]] = {}
    for opcode, content, _ in records:
        if opcode == OP_MESSAGE:
            channel_id, _, log_time, _ = _MESSAGE.unpack_from(buffer, content)
            topic = channels.asked.get(channel_id)
            if topic is not None:
                times.setdefault(topic, []).append(log_time)
                offsets.setdefault(topic, []).append(content - _RECORD.size)
        elif opcode == OP_CHANNEL:
            channels.read(buffer, content)
    return Chunk(
        buffer,
        {topic: np.array(values, dtype=np.uint64) for topic, values in times.items()},
        {topic: np.array(values, dtype=np.uint64) for topic, values in offsets.items()},
    )
