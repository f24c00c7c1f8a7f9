"""Failure mode 19, continued: a killed recording made whole with ``bodylink record-info --repair``.

A recording whose process was SIGKILLed has no summary and no footer. mcap's default reader
(``make_reader(file).iter_messages()``, which seeks to the footer) fails on it: with mcap 1.6 it
raises ``McapError`` (``RecordLengthLimitExceeded``: the tail of the last message index is read as a
footer); only a streaming read recovers the chunks written before the kill. The repair writes those
records again with mcap's own Writer as a complete file, which the default reader reads whole.

Mapping (case: test -- injection -> what is checked).

19 killed recording: test_fm19_a_killed_run_is_repaired_for_the_default_reader
   -- a real ``bodylink run`` (loopback, the default 0.5 s flush interval) SIGKILLed while moving ->
   the default reader fails on it; after ``record-info --repair`` it reads every message, the summary
   counts them, they are exactly (bytes, times, order) what a streaming read recovers from the killed
   file, the last within one flush interval of the kill; the killed file is untouched.
   test_fm19_repair_at_every_truncation_point
   -- a small recording cut at every byte -> exit 0 with a complete file of exactly the messages a
   streaming read recovers, or exit 1 with nothing written (no message readable); the whole file:
   "already complete", nothing written.
   test_fm19_a_damaged_byte_is_repaired_to_a_prefix
   -- one byte changed anywhere -> never an exception, a complete file of a prefix of the messages.
   test_fm19_repair_in_place_and_refusals
   -- ``--in-place`` (atomic rename, mode kept, no temporary left), the input as ``--out``, an
   existing output, an unwritable folder, a non-MCAP file, arguments that do not go together.
"""

from __future__ import annotations

import io
import os
import shutil
import signal
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from test_failure_modes_system import FIRST_STATE_S, moving, start_daemon, wait_for_state

from apps.cli import EXIT_CONFIG, EXIT_FAILURE, main
from daemon.config.record import RecordConfig
from daemon.record import STATE_TOPIC, read_recording
from daemon.record.repair import REPAIR_METADATA, RepairError, RepairResult, repair_recording, repaired_path
from daemon.record.writer import CHUNK_SIZE_BYTES
from protocol.state import decode_state

pytestmark = pytest.mark.slow  # recorded runs, repaired at every truncation point

# A tick, and what a loaded machine may take within it, between the last state seen and its write [s].
WRITE_SLACK_S = 0.1

# (topic, log time [ns], publish time [ns], sequence, payload): a message as every reader must give it.
Kept = tuple[str, int, int, int, bytes]


def streaming_recovery(data: bytes) -> list[Kept]:
    """The messages mcap's streaming reader yields, in file order, before it meets the damage."""
    kept: list[Kept] = []
    try:
        for _, channel, message in NonSeekingReader(io.BytesIO(data)).iter_messages(log_time_order=False):
            kept.append(
                (channel.topic, message.log_time, message.publish_time, message.sequence, bytes(message.data))
            )
    except (McapError, struct.error):  # mcap's way of meeting a damaged or cut record (struct: < 8 bytes)
        pass
    return kept


@dataclass
class DefaultRead:
    """What mcap's default (seeking) reader gives for a file."""

    in_log_time_order: list[Kept]  # ``iter_messages()`` as called with no argument
    in_file_order: list[Kept] | None  # ``iter_messages(log_time_order=False)``, if asked for
    summary: Summary | None
    metadata: dict[str, dict[str, str]]


def default_read(path: Path, file_order: bool = True) -> DefaultRead:
    with path.open("rb") as file:
        reader = make_reader(file)
        orders: list[list[Kept]] = []
        for by_log_time in (True, False) if file_order else (True,):
            orders.append(
                [
                    (c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                    for _, c, m in reader.iter_messages(log_time_order=by_log_time)
                ]
            )
        metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
        return DefaultRead(orders[0], orders[1] if file_order else None, reader.get_summary(), metadata)


def assert_whole(path: Path, expected: list[Kept], thorough: bool = True) -> DefaultRead:
    """``path`` is a complete recording: the default reader gives ``expected``, the summary counts it.

    ``thorough``: also in file order, and by this package's own reader (the loop over every cut asks
    for them once per outcome: they cost as much as the repair).
    """
    read = default_read(path, file_order=thorough)
    if thorough:
        assert read.in_file_order == expected
        assert read_recording(path, decode=False).complete
    # The default order is by log time; equal times keep the file's order.
    assert read.in_log_time_order == sorted(expected, key=lambda kept: kept[1])
    summary = read.summary
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(expected)
    counts_by_topic = {
        summary.channels[channel_id].topic: count
        for channel_id, count in summary.statistics.channel_message_counts.items()
    }
    assert counts_by_topic == {
        topic: sum(k[0] == topic for k in expected) for topic in {k[0] for k in expected}
    }
    assert len(summary.chunk_indexes) >= 1
    return read


# -- a real process, killed --------------------------------------------------------------------------------


@dataclass
class KilledRun:
    recording: Path
    last_state_seen_t_s: float  # daemon clock (the machine's monotonic clock) [s]
    killed_at_s: float  # time.monotonic() just before SIGKILL [s]
    flush_interval_s: float


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory: pytest.TempPathFactory) -> KilledRun:
    """``bodylink run`` with the default flush interval, armed by the participant, moving for at least
    three flush intervals, then SIGKILL."""
    folder = tmp_path_factory.mktemp("fm19_repair")
    flush_s = RecordConfig().flush_interval_s
    live = start_daemon(folder, "killed", record={"flush_interval_s": flush_s})
    try:
        first = wait_for_state(live.config, lambda s: True, "the first state", live.daemon, FIRST_STATE_S)
        wait_for_state(live.config, moving, "the arm moving", live.daemon)
        last = wait_for_state(
            live.config, lambda s: s.t >= first.t + 3 * flush_s, "three flush intervals", live.daemon
        )
        killed_at_s = time.monotonic()
        live.daemon.process.send_signal(signal.SIGKILL)
        assert live.daemon.wait() == -signal.SIGKILL
    finally:
        live.daemon.stop()
    copy = folder / "run.mcap"
    shutil.copyfile(live.record_path, copy)
    return KilledRun(copy, last.t, killed_at_s, flush_s)


@pytest.mark.realtime  # a bodylink process on the real clock, killed
def test_fm19_a_killed_run_is_repaired_for_the_default_reader(
    killed_run: KilledRun, capsys: pytest.CaptureFixture[str]
) -> None:
    killed = killed_run.recording
    killed_bytes = killed.read_bytes()
    # The default reader: it looks for the footer that the kill never wrote.
    failure: Exception | None = None
    messages: list[Any] = []
    try:
        with killed.open("rb") as file:
            messages = list(make_reader(file).iter_messages())
    except Exception as error:
        failure = error
    assert failure is not None or not messages, "the default reader read a killed recording"
    recovered = streaming_recovery(killed_bytes)

    code = main(["record-info", "--repair", str(killed)])
    out = capsys.readouterr().out
    assert code == 0, out
    repaired = Path(repaired_path(killed))
    assert killed.read_bytes() == killed_bytes, "the input is never changed"
    read = assert_whole(repaired, recovered)
    assert read.metadata[REPAIR_METADATA]["damage_offset"] == str(len(killed_bytes))

    # What it says: messages per channel, the time span, where the damage began.
    for topic in {topic for topic, *_ in recovered}:
        assert f"{sum(k[0] == topic for k in recovered)} on {topic}" in out, out
    first_s, last_s = recovered[0][1] * 1e-9, max(k[1] for k in recovered) * 1e-9
    assert f"Time span: {first_s:.3f} s to {last_s:.3f} s" in out, out
    assert f"The damage began at byte {len(killed_bytes)}" in out, out

    # At most one flush interval lost: the kill came after the last state seen over Zenoh.
    states = [decode_state(k[4]) for k in recovered if k[0] == STATE_TOPIC]
    assert [s.seq for s in states] == list(range(states[0].seq, states[0].seq + len(states)))
    assert any(s.status == "armed" for s in states)
    assert last_s - first_s >= 2 * killed_run.flush_interval_s - WRITE_SLACK_S, "several chunks"
    assert last_s <= killed_run.killed_at_s
    assert last_s >= killed_run.last_state_seen_t_s - killed_run.flush_interval_s - WRITE_SLACK_S

    # Repairing the repaired file: it is complete, so nothing is written.
    assert main(["record-info", "--repair", str(repaired)]) == 0
    assert "already complete" in capsys.readouterr().out
    assert not Path(repaired_path(repaired)).exists()


# -- a small recording, cut and damaged everywhere ---------------------------------------------------------


def small_recording(path: Path) -> list[Kept]:
    """A complete recording written as the recorder writes (mcap's Writer: zstd chunks, CRCs, data CRC),
    small enough to cut at every byte: two chunks, a channel with a schema and one without (defined in
    the second chunk), a metadata record and an attachment. Returns its messages in file order."""
    kept: list[Kept] = []
    with path.open("wb") as stream:
        writer = Writer(
            stream,
            chunk_size=CHUNK_SIZE_BYTES,
            compression=CompressionType.ZSTD,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        writer.start(profile="", library="bodylink")
        schema = writer.register_schema("tiny", SchemaEncoding.JSONSchema, b'{"type": "object"}')
        channels = {STATE_TOPIC: writer.register_channel(STATE_TOPIC, MessageEncoding.JSON, schema)}
        writer.add_metadata("trial", {"participant": "p01"})

        def add(topic: str, sequence: int) -> None:
            time_ns = 1_000_000_000 + 5_000_000 * sequence
            payload = f'{{"seq": {sequence}}}'.encode()
            writer.add_message(channels[topic], time_ns, payload, time_ns, sequence)
            kept.append((topic, time_ns, time_ns, sequence, payload))

        add(STATE_TOPIC, 0)
        add(STATE_TOPIC, 1)
        writer.flush()
        channels["bodylink/events"] = writer.register_channel("bodylink/events", MessageEncoding.JSON, 0)
        add(STATE_TOPIC, 2)
        add("bodylink/events", 2)
        writer.flush()
        writer.add_attachment(0, 1_010_000_000, "note.txt", "text/plain", b"the stick was loose")
        writer.finish()
    return kept


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[Kept]]:
    path = tmp_path_factory.mktemp("small_repair") / "small.mcap"
    messages = small_recording(path)
    assert_whole(path, messages)
    assert streaming_recovery(path.read_bytes()) == messages
    return path.read_bytes(), messages


@pytest.fixture
def no_fsync(monkeypatch: pytest.MonkeyPatch) -> None:
    """Durability is not what the loops test: two ``fsync`` per repair would make them wait on the disk."""
    monkeypatch.setattr(os, "fsync", lambda descriptor: None)


def repair_bytes(folder: Path, data: bytes) -> RepairResult | RepairError:
    """:func:`repair_recording` of ``data`` (the file ``cut.mcap``) into ``out.mcap`` of an empty folder.

    Returns the result, or the refusal (what ``record-info --repair`` exits 1 for). No temporary file is
    ever left, and an output only when a repair was written.
    """
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    source, output = folder / "cut.mcap", folder / "out.mcap"
    source.write_bytes(data)
    outcome: RepairResult | RepairError
    try:
        outcome = repair_recording(source, output)
    except RepairError as refusal:
        outcome = refusal
    written = isinstance(outcome, RepairResult) and outcome.output == str(output)
    assert sorted(p.name for p in folder.iterdir()) == ["cut.mcap", "out.mcap"] if written else ["cut.mcap"]
    assert source.read_bytes() == data
    return outcome


def test_fm19_repair_at_every_truncation_point(
    tmp_path: Path, small: tuple[bytes, list[Kept]], no_fsync: None, capsys: pytest.CaptureFixture[str]
) -> None:
    data, messages = small
    shortest_cut: dict[str, int] = {}  # outcome -> the shortest cut that gives it
    kept_before = 0
    for cut in range(len(data) + 1):
        outcome = repair_bytes(tmp_path / "cut", data[:cut])
        recovered = streaming_recovery(data[:cut])
        assert recovered == messages[: len(recovered)]
        assert len(recovered) >= kept_before, "a longer prefix never keeps less"
        kept_before = len(recovered)
        if cut == len(data):
            assert isinstance(outcome, RepairResult) and outcome.already_complete, outcome
            kind = "complete"
        elif isinstance(outcome, RepairError):
            assert not recovered, (cut, outcome)
            assert "nothing written" in str(outcome)
            kind = "refused"
        else:
            assert outcome.output is not None and outcome.messages == len(recovered) > 0, (cut, outcome)
            assert outcome.damage_offset is not None and outcome.damage_offset <= cut
            kind = f"repaired {len(recovered)}"
            read = assert_whole(Path(outcome.output), recovered, thorough=kind not in shortest_cut)
            assert read.metadata[REPAIR_METADATA]["messages_kept"] == str(len(recovered))
            assert ("trial" in read.metadata) == (cut > data.index(b"p01")), "the original's metadata kept"
        shortest_cut.setdefault(kind, cut)
    assert {"complete", "refused", f"repaired {len(messages)}"} <= set(shortest_cut)
    # The command says the same: exit 1 when nothing is readable, else 0.
    for kind, cut in shortest_cut.items():
        source, output = tmp_path / f"cli_{cut}.mcap", tmp_path / f"cli_{cut}.repaired.mcap"
        source.write_bytes(data[:cut])
        code = main(["record-info", "--repair", str(source)])
        said = capsys.readouterr()
        assert code == (EXIT_FAILURE if kind == "refused" else 0), (kind, said)
        assert output.exists() == kind.startswith("repaired"), (kind, said)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(draw=st.data())
def test_fm19_a_damaged_byte_is_repaired_to_a_prefix(
    tmp_path: Path, small: tuple[bytes, list[Kept]], no_fsync: None, draw: Any
) -> None:
    data, messages = small
    position = draw.draw(st.integers(0, len(data) - 1), label="position")
    flip = draw.draw(st.integers(1, 255), label="xor")
    damaged = data[:position] + bytes([data[position] ^ flip]) + data[position + 1 :]
    outcome = repair_bytes(tmp_path / "flip", damaged)
    if isinstance(outcome, RepairResult) and outcome.output is not None:
        kept = default_read(Path(outcome.output)).in_file_order
        assert len(kept) == outcome.messages
        assert kept == messages[: len(kept)], "a prefix of what was recorded, never a wrong message"
        assert read_recording(outcome.output, decode=False).complete


def test_fm19_repair_in_place_and_refusals(
    tmp_path: Path, small: tuple[bytes, list[Kept]], capsys: pytest.CaptureFixture[str]
) -> None:
    data, messages = small
    killed = tmp_path / "killed.mcap"
    cut = next(
        data[:end]
        for end in range(0, len(data), 16)
        if 0 < len(streaming_recovery(data[:end])) < len(messages)
    )
    killed.write_bytes(cut)
    killed.chmod(0o640)
    recovered = streaming_recovery(cut)

    # The input as the output: refused without --in-place; an existing output is never replaced.
    assert main(["record-info", "--repair", str(killed), "--out", str(killed)]) == EXIT_FAILURE
    assert "--in-place" in capsys.readouterr().err
    other = tmp_path / "other.mcap"
    other.write_bytes(b"someone's file")
    assert main(["record-info", "--repair", str(killed), "--out", str(other)]) == EXIT_FAILURE
    assert "exists" in capsys.readouterr().err and other.read_bytes() == b"someone's file"
    # A folder that cannot be written, a file that is not MCAP: nothing written, exit 1.
    missing = tmp_path / "no_such_folder" / "out.mcap"
    assert main(["record-info", "--repair", str(killed), "--out", str(missing)]) == EXIT_FAILURE
    assert "cannot write" in capsys.readouterr().err
    text = tmp_path / "notes.mcap"
    text.write_bytes(b"not a recording at all")
    assert main(["record-info", "--repair", str(text)]) == EXIT_FAILURE
    assert "not an MCAP file" in capsys.readouterr().err
    assert not Path(repaired_path(text)).exists()
    # Arguments that do not go together.
    assert main(["record-info", str(killed), "--out", str(other)]) == EXIT_CONFIG
    with pytest.raises(SystemExit) as usage:
        main(["record-info", "--repair", str(killed), "--out", str(other), "--in-place"])
    assert usage.value.code == EXIT_CONFIG
    capsys.readouterr()
    assert killed.read_bytes() == cut

    # In place: a rename over the input, its mode kept, no temporary file left.
    inode = killed.stat().st_ino
    assert main(["record-info", "--repair", "--in-place", str(killed)]) == 0
    assert f"into {killed} (complete)" in capsys.readouterr().out
    assert killed.stat().st_ino != inode, "a new file renamed into place, not the input rewritten"
    assert (killed.stat().st_mode & 0o777) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["killed.mcap", "notes.mcap", "other.mcap"]
    assert_whole(killed, recovered)
    assert main(["record-info", "--repair", "--in-place", str(killed)]) == 0
    assert "already complete" in capsys.readouterr().out
    assert main(["record-info", str(killed)]) == 0
    capsys.readouterr()
