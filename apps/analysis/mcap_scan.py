"""The messages of a few topics of an MCAP recording, found without parsing every other record.

The ``mcap`` library's reader builds a Python object for every record of every chunk (four per
tick in a bodylink recording: inputs, feedback, state), which costs more than everything the
analysis does with the few it needs. This scan walks the file's records by their opcode and length
(the MCAP format: ``opcode u8, length u64``, little-endian, then the content), decompresses each chunk
(zstd, as the recorder writes, or none) and checks its CRC, learns the channels' topics from their
Channel records, and hands out only the messages of the topics asked for, as ``(topic, log time
[ns], payload)``, in file order (the recorder writes in time order). Summary records after DataEnd
are not read, so a file cut by a killed run yields every whole chunk before the cut.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 0x04, 0x05, 0x06, 0x0F
_RECORD = struct.Struct("<BQ")  # opcode, content length
_CHUNK = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed CRC
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


class McapScanError(ValueError):
    """The file is not an MCAP file, or a record or chunk in it is damaged (the message says where)."""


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


def scan_messages(path: str | os.PathLike[str], topics: frozenset[str]) -> Iterator[tuple[str, int, bytes]]:
    """The messages of ``topics`` in ``path``: ``(topic, log_time_ns, payload)`` in file order.

    Raises:
        McapScanError: not an MCAP file, a chunk whose CRC or compression is wrong.
    """
    data = Path(path).read_bytes()
    if not data.startswith(MAGIC):
        raise McapScanError(f"{path}: not an MCAP file (no MCAP magic)")
    channels: dict[int, str] = {}
    decompressor = zstandard.ZstdDecompressor()
    for opcode, start, end in _records(data, len(MAGIC), len(data)):
        if opcode == OP_CHUNK:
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
            yield from _messages(chunk, 0, len(chunk), channels, topics)
        elif opcode in (OP_CHANNEL, OP_MESSAGE):
            yield from _messages(data, start - _RECORD.size, end, channels, topics)


def _messages(
    buffer: bytes, start: int, end: int, channels: dict[int, str], topics: frozenset[str]
) -> Iterator[tuple[str, int, bytes]]:
    for opcode, content, content_end in _records(buffer, start, end):
        if opcode == OP_MESSAGE:
            channel_id, _, log_time, _ = _MESSAGE.unpack_from(buffer, content)
            topic = channels.get(channel_id)
            if topic is not None:
                yield topic, log_time, buffer[content + _MESSAGE.size : content_end]
        elif opcode == OP_CHANNEL:
            (channel_id,) = _U16.unpack_from(buffer, content)
            (topic_length,) = _U32.unpack_from(buffer, content + 4)
            topic = buffer[content + 8 : content + 8 + topic_length].decode()
            if topic in topics:
                channels[channel_id] = topic
