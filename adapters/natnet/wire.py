"""Byte-level primitives of the NatNet codec: a bounds-checked reader, a writer, the version type.

NatNet is little-endian throughout. Every read is checked against the end of the buffer and every
count against the bytes left, so that a truncated or garbage packet raises
:class:`NatNetDecodeError` (and only that) instead of an ``IndexError`` or a loop over 2**31
phantom records.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple


class NatNetDecodeError(ValueError):
    """A packet that is not valid NatNet for the version it is decoded with (truncated, garbage)."""


class NatNetVersion(NamedTuple):
    """A NatNet protocol version; tuple order gives version order (``NatNetVersion(4, 1) > (4, 0)``)."""

    major: int
    minor: int
    build: int = 0
    revision: int = 0

    @staticmethod
    def parse(text: str) -> NatNetVersion:
        """``"4.1"`` or ``"4.1.0.0"`` -> ``NatNetVersion(4, 1, 0, 0)``; raise ``ValueError`` otherwise."""
        parts = [int(part) for part in text.split(".")]
        if not 2 <= len(parts) <= 4 or any(not 0 <= part <= 255 for part in parts):
            raise ValueError(f"{text!r} is not a NatNet version like 4.1")
        return NatNetVersion(*parts)

    @property
    def has_section_sizes(self) -> bool:
        """4.1 added a byte size after every section count (frame data and model definitions)."""
        return (self.major, self.minor) >= (4, 1)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.build}.{self.revision}"


#: The oldest protocol this codec reads: Motive 2.0 (NatNet 3.0) moved rigid-body markers into the
#: model definitions, which gives the fixed 38-byte rigid-body record.
OLDEST_SUPPORTED = NatNetVersion(3, 0)

_U8 = struct.Struct("<B")
_U16 = struct.Struct("<H")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")


class Reader:
    """Sequential little-endian reads from ``data[offset:end]``, each checked against ``end``."""

    __slots__ = ("_data", "_end", "offset")

    def __init__(self, data: bytes, offset: int = 0, end: int | None = None) -> None:
        self._data = data
        self.offset = offset
        self._end = len(data) if end is None else end

    @property
    def remaining(self) -> int:
        return self._end - self.offset

    def _need(self, size: int, what: str) -> None:
        if size < 0 or size > self.remaining:
            raise NatNetDecodeError(
                f"{what}: needs {size} bytes, {self.remaining} left at offset {self.offset}"
            )

    def unpack(self, layout: struct.Struct, what: str = "record") -> tuple[Any, ...]:
        self._need(layout.size, what)
        values = layout.unpack_from(self._data, self.offset)
        self.offset += layout.size
        return values

    def _scalar(self, layout: struct.Struct, what: str) -> Any:
        return self.unpack(layout, what)[0]

    def u8(self, what: str = "u8") -> int:
        return int(self._scalar(_U8, what))

    def u16(self, what: str = "u16") -> int:
        return int(self._scalar(_U16, what))

    def i32(self, what: str = "i32") -> int:
        return int(self._scalar(_I32, what))

    def u32(self, what: str = "u32") -> int:
        return int(self._scalar(_U32, what))

    def u64(self, what: str = "u64") -> int:
        return int(self._scalar(_U64, what))

    def f32(self, what: str = "f32") -> float:
        return float(self._scalar(_F32, what))

    def f64(self, what: str = "f64") -> float:
        return float(self._scalar(_F64, what))

    def take(self, size: int, what: str = "bytes") -> bytes:
        self._need(size, what)
        chunk = self._data[self.offset : self.offset + size]
        self.offset += size
        return chunk

    def cstring(self, what: str = "string") -> str:
        """A NUL-terminated UTF-8 string (undecodable bytes replaced, never an error)."""
        nul = self._data.find(b"\0", self.offset, self._end)
        if nul < 0:
            raise NatNetDecodeError(f"{what}: no terminating NUL before offset {self._end}")
        text = self._data[self.offset : nul].decode("utf-8", errors="replace")
        self.offset = nul + 1
        return text

    def count(self, min_record_bytes: int, what: str) -> int:
        """An i32 record count, checked to be >= 0 and to fit in the bytes left.

        Args:
            min_record_bytes: the smallest size one record can have [bytes]; 1 for variable records.
            what: what is counted, for the error message.
        """
        number = self.i32(f"{what} count")
        if number < 0 or number * max(min_record_bytes, 1) > self.remaining:
            raise NatNetDecodeError(f"{what} count {number} does not fit in {self.remaining} bytes")
        return number

    def section(self, version: NatNetVersion, min_record_bytes: int, what: str) -> tuple[int, int | None]:
        """A section's record count and, from 4.1 on, the end offset its byte size announces."""
        number = self.count(min_record_bytes, what)
        if not version.has_section_sizes:
            return number, None
        size = self.i32(f"{what} byte size")
        self._need(size, f"{what} section")
        return number, self.offset + size

    def end_section(self, end: int | None, what: str) -> None:
        """Check that a 4.1 section ended exactly where its byte size said."""
        if end is not None and end != self.offset:
            raise NatNetDecodeError(
                f"{what}: byte size says the section ends at {end}, it ended at {self.offset}"
            )


class Writer:
    """Builds a little-endian payload; the inverse of :class:`Reader`."""

    __slots__ = ("_buffer",)

    def __init__(self) -> None:
        self._buffer = bytearray()

    def getvalue(self) -> bytes:
        return bytes(self._buffer)

    def pack(self, layout: struct.Struct, *values: object) -> None:
        self._buffer += layout.pack(*values)

    def u8(self, value: int) -> None:
        self.pack(_U8, value)

    def u16(self, value: int) -> None:
        self.pack(_U16, value)

    def i32(self, value: int) -> None:
        self.pack(_I32, value)

    def u32(self, value: int) -> None:
        self.pack(_U32, value)

    def u64(self, value: int) -> None:
        self.pack(_U64, value)

    def f32(self, value: float) -> None:
        self.pack(_F32, value)

    def f64(self, value: float) -> None:
        self.pack(_F64, value)

    def raw(self, data: bytes) -> None:
        self._buffer += data

    def cstring(self, text: str) -> None:
        encoded = text.encode("utf-8")
        if b"\0" in encoded:
            raise ValueError(f"{text!r}: a NatNet string cannot contain NUL")
        self._buffer += encoded + b"\0"

    def section(self, version: NatNetVersion, count: int, body: Writer) -> None:
        """A section: its count, from 4.1 on its byte size, then its records."""
        self.i32(count)
        data = body.getvalue()
        if version.has_section_sizes:
            self.i32(len(data))
        self._buffer += data
