"""Recording to MCAP (safety.md modes 16 and 19): round trip, truncation, corruption, crash, I/O errors.

The reader must never raise for a damaged file and must return a prefix of what was recorded, stopping
at the first bad record; a crash (the file as the OS holds it, without ``close``) must keep every state
older than one flush interval.
"""

from __future__ import annotations

import errno
import io
import json
import logging
import math
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.well_known import MessageEncoding
from mcap.writer import Writer
from pydantic import ValidationError
from test_protocol_state import state_document

from daemon.clock import SimulatedClock
from daemon.config.record import RecordConfig
from daemon.record import STATE_TOPIC, Recorder, RecordingOpenError, describe, read_recording
from protocol.state import StateMessage

# The wire-format test's valid document, without the schema version (the recorder writes its own).
STATE_DOCUMENT: dict[str, Any] = {k: v for k, v in state_document().items() if k != "schema_version"}
TICK_S = 0.005  # 200 Hz


def make_state(seq: int, t: float | None = None) -> StateMessage:
    """A valid state of tick ``seq``; every tick differs (time, joints, condition number)."""
    document = json.loads(json.dumps(STATE_DOCUMENT))
    document.update(seq=seq, t=seq * TICK_S if t is None else t, condition_number=4.0 + 0.01 * seq)
    document["joint_positions"][0] = 0.001 * seq
    return StateMessage.model_validate(document)


def record(path: Path, count: int, flush_interval_s: float, events: bool = True) -> list[StateMessage]:
    """A closed recording of ``count`` ticks at 200 Hz on a fake clock; returns the states written."""
    clock = SimulatedClock()
    states = [make_state(seq) for seq in range(count)]
    with Recorder(str(path), flush_interval_s, clock.now) as recorder:
        for state in states:
            clock.advance_to(state.t)
            recorder.write_state(state, state.t)
            if events and state.seq % 5 == 2:
                recorder.write_event("status", f"tick {state.seq}", state.t)
    assert not recorder.failed
    return states


@dataclass(frozen=True)
class ChunkSpan:
    start: int  # byte offset of the chunk record
    data_start: int  # first byte of its compressed data (CRC-covered)
    end: int  # one past its last byte
    states_through: int  # states in this chunk and all before it


def chunk_spans(path: Path) -> list[ChunkSpan]:
    """Where each chunk of a clean recording lies, and how many states the file holds through it."""
    with path.open("rb") as file:
        summary = make_reader(file).get_summary()
        assert summary is not None
        indexes = sorted(summary.chunk_indexes, key=lambda index: index.chunk_start_offset)
    with path.open("rb") as file:
        chunks = [
            record for record in StreamReader(file, emit_chunks=True).records if isinstance(record, Chunk)
        ]
    topics: dict[int, str] = {}
    total = 0
    spans = []
    for index, chunk in zip(indexes, chunks, strict=True):
        for inner in breakup_chunk(chunk):
            if isinstance(inner, Channel):
                topics[inner.id] = inner.topic
            elif isinstance(inner, Message) and topics[inner.channel_id] == STATE_TOPIC:
                total += 1
        end = index.chunk_start_offset + index.chunk_length
        spans.append(ChunkSpan(index.chunk_start_offset, end - index.compressed_size, end, total))
    return spans


def states_before(spans: list[ChunkSpan], offset: int) -> int:
    """States in the chunks that end at or before ``offset``."""
    return max((span.states_through for span in spans if span.end <= offset), default=0)


class Small:
    """A small closed recording in several chunks: its bytes, its states and its chunk layout."""

    def __init__(self, data: bytes, states: list[StateMessage], spans: list[ChunkSpan]) -> None:
        self.data, self.states, self.spans = data, states, spans

    def __repr__(self) -> str:  # hypothesis prints the arguments of a failing example
        return f"Small({len(self.data)} bytes, {len(self.states)} states, {self.spans})"


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Small:
    path = tmp_path_factory.mktemp("small") / "small.mcap"
    states = record(path, 16, flush_interval_s=0.02)
    spans = chunk_spans(path)
    assert len(spans) >= 3
    return Small(path.read_bytes(), states, spans)


def read_bytes(tmp_path: Path, data: bytes, name: str = "damaged.mcap") -> Any:
    path = tmp_path / name
    path.write_bytes(data)
    return read_recording(path)


def test_round_trip_is_lossless_and_complete(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    states = record(path, 300, flush_interval_s=0.1)
    read = read_recording(path)
    assert read.complete and read.error is None and read.error_offset is None
    assert list(read.states) == states
    assert [(event.kind, event.detail) for event in read.events] == [
        ("status", f"tick {seq}") for seq in range(300) if seq % 5 == 2
    ]
    assert read.message_counts == {"bodylink/state": 300, "bodylink/events": 60}
    assert read.start_time_s == 0.0 and read.end_time_s == pytest.approx(299 * TICK_S)
    text = describe(path)
    assert "complete" in text and "300 on bodylink/state" in text and "1.495 s" in text


def test_the_file_is_standard_mcap(tmp_path: Path) -> None:
    """Other tools (Foxglove, the mcap CLI) read it through the summary: schemas, channels, statistics."""
    path = tmp_path / "run.mcap"
    record(path, 50, flush_interval_s=0.05)
    with path.open("rb") as file:
        reader = make_reader(file)
        assert reader.get_header().library == "bodylink" and reader.get_header().profile == ""
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 60
        schemas = {schema.name: schema for schema in summary.schemas.values()}
        assert json.loads(schemas["bodylink.StateMessage"].data) == StateMessage.model_json_schema()
        assert {channel.message_encoding for channel in summary.channels.values()} == {"json"}
        assert sum(1 for _ in reader.iter_messages(topics=[STATE_TOPIC])) == 50


def test_truncation_at_every_record_boundary(tmp_path: Path, small: Small) -> None:
    data, states, spans = small.data, small.states, small.spans
    interesting = {0, 1, 7, 8, 9, 20, len(data) - 9, len(data) - 8, len(data) - 1}
    for span in spans:
        for offset in (span.start, span.data_start, span.end):
            interesting.update(range(offset - 2, offset + 3))
    for length in sorted(offset for offset in interesting if 0 <= offset < len(data)):
        check_truncated(tmp_path, data, states, spans, length)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(0.0, 1.0, exclude_max=True))
def test_truncation_anywhere(tmp_path: Path, small: Small, fraction: float) -> None:
    data, states, spans = small.data, small.states, small.spans
    check_truncated(tmp_path, data, states, spans, int(fraction * len(data)))


def check_truncated(
    tmp_path: Path, data: bytes, states: list[StateMessage], spans: list[ChunkSpan], length: int
) -> None:
    read = read_bytes(tmp_path, data[:length])
    assert not read.complete and read.error is not None, length
    assert read.error_offset is not None and 0 <= read.error_offset <= length
    # Exactly the chunks that the cut spares, no more and no fewer.
    assert list(read.states) == states[: states_before(spans, length)], length


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_flipped_byte_stops_the_read_at_the_bad_record(
    tmp_path: Path, small: Small, data: st.DataObject
) -> None:
    clean, states, spans = small.data, small.states, small.spans
    offset = data.draw(st.integers(0, len(clean) - 1), label="offset")
    mask = data.draw(st.integers(1, 255), label="mask")
    damaged = bytearray(clean)
    damaged[offset] ^= mask
    read = read_bytes(tmp_path, bytes(damaged))
    count = len(read.states)
    assert list(read.states) == states[:count], "a damaged file yields a prefix, never a wrong state"
    if read.complete:  # only a damaged checksum field with its content intact can pass (CRC 0 = none)
        assert count == len(states)
        return
    assert read.error is not None and read.error_offset is not None
    assert count >= states_before(spans, offset), "records before the damage are all read"
    for span in spans:
        if span.data_start <= offset < span.end:  # inside a chunk's compressed, CRC-protected data
            if read.error_offset == span.start:  # the chunk's content changed: nothing of it is used
                assert count == states_before(spans, span.start)
            else:  # a flip zstd ignores leaves the content (and its CRC) intact; the data CRC notices
                assert count >= span.states_through and "data section fails its CRC" in read.error


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(start=st.integers(0, 12_000), garbage=st.binary(min_size=1, max_size=64))
def test_overwritten_bytes_never_raise(tmp_path: Path, small: Small, start: int, garbage: bytes) -> None:
    clean, states, spans = small.data, small.states, small.spans
    start = min(start, len(clean) - 1)
    damaged = (clean[:start] + garbage + clean[start + len(garbage) :])[: len(clean)]
    read = read_bytes(tmp_path, damaged)
    assert list(read.states) == states[: len(read.states)]
    if damaged != clean:
        assert len(read.states) >= states_before(spans, start)


@pytest.mark.slow
def test_a_crash_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    """The file as the OS holds it after every write, never closed: a kill -9 at that moment."""
    path = tmp_path / "crash.mcap"
    interval_s = 0.1
    clock = SimulatedClock()
    recorder = Recorder(str(path), interval_s, clock.now)
    states = [make_state(seq) for seq in range(200)]
    missed_newest = 0
    for state in states:
        clock.advance_to(state.t)
        recorder.write_state(state, state.t)
        if state.seq % 7:
            continue
        read = read_bytes(tmp_path, path.read_bytes(), "copy.mcap")
        assert not read.complete
        assert list(read.states) == states[: len(read.states)]
        old_enough = [s for s in states[: state.seq + 1] if s.t <= clock.now() - interval_s]
        assert len(read.states) >= len(old_enough), f"at t={clock.now()}"
        missed_newest += len(read.states) <= state.seq
    assert missed_newest > 0, "the recorder buffers between flushes (else this test shows nothing)"
    assert recorder.flushes <= 200 * TICK_S / interval_s + 1
    recorder.close()
    assert read_recording(path).complete


@pytest.mark.realtime  # a child process on the real clock, killed
@pytest.mark.slow
def test_kill_9_keeps_everything_older_than_one_interval(tmp_path: Path) -> None:
    """A real process killed with SIGKILL while it records on the real monotonic clock.

    The bound is one flush interval plus a slack for the scheduler: the recorder flushes when it is
    called, so a process preempted between two states holds its buffer a little longer.
    """
    path = tmp_path / "killed.mcap"
    interval_s, slack_s = 0.05, 0.1
    child = (
        "import json, sys, time\n"
        "from daemon.record import Recorder\n"
        "from protocol.state import StateMessage\n"
        "document = json.loads(sys.argv[1])\n"
        f"recorder = Recorder(sys.argv[2], {interval_s}, time.monotonic)\n"
        "for seq in range(200_000):\n"
        "    t = time.monotonic()\n"
        "    recorder.write_state(StateMessage.model_validate({**document, 'seq': seq, 't': t}), t)\n"
        "    print(seq, t, flush=True)\n"
    )
    process = subprocess.Popen(
        [sys.executable, "-c", child, json.dumps(STATE_DOCUMENT), str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert process.stdout is not None and process.stderr is not None
    last_seq, first_t, last_t = -1, None, 0.0
    try:
        for line in process.stdout:
            last_seq, last_t = int(line.split()[0]), float(line.split()[1])
            first_t = last_t if first_t is None else first_t
            if last_t - first_t > 8 * interval_s:
                break
    finally:
        process.send_signal(signal.SIGKILL)
        _, errors = process.communicate(timeout=10)
    assert process.returncode == -signal.SIGKILL and last_seq > 0, errors
    read = read_recording(path)
    assert not read.complete and read.error is not None
    assert [state.seq for state in read.states] == list(range(len(read.states)))
    assert read.states, "nothing of the run reached the disk"
    lost_s = last_t - read.states[-1].t
    assert lost_s <= interval_s + slack_s, f"lost the last {lost_s:.3f} s"


def test_an_unwritable_path_is_a_clear_open_error(tmp_path: Path) -> None:
    missing = tmp_path / "no" / "such" / "folder" / "run.mcap"
    with pytest.raises(RecordingOpenError, match=r"cannot record to .*run\.mcap") as error:
        Recorder(str(missing), 0.5, SimulatedClock().now)
    assert isinstance(error.value, OSError) and error.value.errno == errno.ENOENT
    with pytest.raises(RecordingOpenError, match=str(tmp_path)):
        Recorder(str(tmp_path), 0.5, SimulatedClock().now)  # a folder
    if os.path.exists("/dev/full"):  # opens, but the header cannot be written: still an open error
        with pytest.raises(RecordingOpenError, match="/dev/full") as full:
            Recorder("/dev/full", 0.5, SimulatedClock().now)
        assert full.value.errno == errno.ENOSPC


class FillingDisk(io.BytesIO):
    """A file on a disk that fills up: writes past ``capacity`` bytes fail with ENOSPC."""

    def __init__(self, capacity: int) -> None:
        super().__init__()
        self.capacity = capacity
        self.kept = b""

    def write(self, data: Any) -> int:
        if self.tell() + len(data) > self.capacity:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(data)

    def close(self) -> None:
        self.kept = self.getvalue()
        super().close()


def test_a_write_error_after_open_is_counted_and_never_raises(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    disk = FillingDisk(capacity=6000)
    clock = SimulatedClock()
    recorder = Recorder("full.mcap", 0.02, clock.now, opener=lambda _: disk)
    states = [make_state(seq) for seq in range(200)]
    with caplog.at_level(logging.ERROR, logger="bodylink.record"):
        for state in states:
            clock.advance_to(state.t)
            recorder.write_state(state, state.t)
            recorder.write_event("status", "armed", state.t)
        recorder.close()
        recorder.close()
    assert recorder.failed and recorder.write_errors == 1
    assert recorder.messages_written + recorder.messages_dropped == 400 and recorder.messages_dropped > 0
    assert [r.message for r in caplog.records if "write error" in r.message] == [
        "recording full.mcap stopped by a write error: [Errno 28] No space left on device"
    ]
    read = read_bytes(tmp_path, disk.kept)  # what reached the disk is still readable
    assert not read.complete and 0 < len(read.states) < 200
    assert list(read.states) == states[: len(read.states)]


def test_a_stop_event_can_reach_the_disk_at_once(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    recorder = Recorder(str(path), 10.0, SimulatedClock().now)
    recorder.write_state(make_state(0), 0.0)
    recorder.write_event("stop", "body_stale", 0.0, flush_now=True)
    read = read_bytes(tmp_path, path.read_bytes(), "copy.mcap")  # as a crash right now would leave it
    assert [state.seq for state in read.states] == [0] and read.events[0].detail == "body_stale"
    recorder.close()


def test_an_unencodable_state_is_dropped_and_recording_goes_on(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(str(path), 0.5, SimulatedClock().now) as recorder:
        recorder.write_state(make_state(0), 0.0)
        recorder.write_state(make_state(1).model_copy(update={"t": object()}), 0.005)
        recorder.write_state(make_state(1).model_copy(update={"seq": None}), 0.005)
        recorder.write_event("status", "no time", None)  # type: ignore[arg-type]
        recorder.write_state(make_state(2), 0.01)
    assert recorder.encode_errors == 3 and not recorder.failed
    assert [state.seq for state in read_recording(path).states] == [0, 2]


def test_an_intact_state_that_does_not_validate_is_skipped_not_fatal(tmp_path: Path) -> None:
    """An infinite condition number (at a singularity) is encoded as null, which the schema refuses."""
    path = tmp_path / "run.mcap"
    with Recorder(str(path), 0.5, SimulatedClock().now) as recorder:
        recorder.write_state(make_state(0), 0.0)
        recorder.write_state(make_state(1).model_copy(update={"condition_number": math.inf}), 0.005)
        recorder.write_state(make_state(2), 0.01)
    read = read_recording(path)
    assert read.complete and read.undecodable == 1 and [state.seq for state in read.states] == [0, 2]
    assert "1 intact messages did not validate" in describe(path, read)


def test_missing_and_foreign_files_are_reported_not_raised(tmp_path: Path) -> None:
    missing = read_recording(tmp_path / "absent.mcap")
    assert not missing.complete and missing.error_offset is None and "cannot open" in (missing.error or "")
    assert "cannot open" in describe(tmp_path / "absent.mcap")
    (tmp_path / "notes.txt").write_text("hello")
    foreign = read_recording(tmp_path / "notes.txt")
    assert foreign.error_offset == 0 and "not an MCAP file" in (foreign.error or "")
    (tmp_path / "empty.mcap").write_bytes(b"")
    assert read_recording(tmp_path / "empty.mcap").error_offset == 0


def test_describe_names_the_first_bad_offset(tmp_path: Path, small: Small) -> None:
    data, spans = small.data, small.spans
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: spans[1].end - 1])
    text = describe(path)
    assert "INCOMPLETE" in text and f"byte {spans[1].start}" in text and "cut off" in text
    assert f"`bodylink record-info --repair {path}`" in text, (
        "an incomplete file with messages can be repaired"
    )
    path.write_bytes(data[: spans[1].end])
    assert "without a footer" in describe(path)
    path.write_bytes(data[: spans[0].end - 1])
    assert "--repair" not in describe(path), "no message to keep: nothing to repair"


@pytest.mark.parametrize("chunked", [True, False])
def test_a_channel_naming_an_unknown_schema_is_a_bad_record(tmp_path: Path, chunked: bool) -> None:
    """mcap's own readers refuse such a channel (no schema to decode it with): so does this reader."""
    path = tmp_path / "orphan.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream, use_chunking=chunked, enable_crcs=True, enable_data_crcs=True)
        writer.start(profile="", library="bodylink")
        good = writer.register_channel("bodylink/events", MessageEncoding.JSON, 0)
        writer.add_message(good, 1, b"{}", 1, 0)
        writer.flush()
        orphan = writer.register_channel(STATE_TOPIC, MessageEncoding.JSON, 7)
        writer.add_message(orphan, 2, b"{}", 2, 0)
        writer.finish()
    read = read_recording(path, decode=False)
    assert not read.complete and "names unknown schema 7" in (read.error or ""), read.error
    assert read.message_counts == {"bodylink/events": 1}


def test_times_a_mcap_log_time_cannot_hold_are_clamped(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(str(path), 0.5, SimulatedClock().now) as recorder:
        for seq, time_s in enumerate((-1.0, math.nan, math.inf, 2.0)):
            recorder.write_event("status", str(seq), time_s)
    read = read_recording(path)
    assert not recorder.failed and read.complete
    assert recorder.encode_errors == 2, "an event at a NaN or infinite time is refused, not recorded"
    assert [(event.t, event.detail) for event in read.events] == [(-1.0, "0"), (2.0, "3")]
    assert read.start_time_s == 0.0, "MCAP log times are unsigned: a negative time is recorded as 0"


def test_record_config_bounds() -> None:
    assert RecordConfig() == RecordConfig(path=None, flush_interval_s=0.5)
    for bad in ({"flush_interval_s": 0.0}, {"flush_interval_s": 11.0}, {"path": ""}, {"colour": 1}):
        with pytest.raises(ValidationError):
            RecordConfig.model_validate(bad)
    with pytest.raises(ValidationError):
        RecordConfig(flush_interval_s=math.nan)
