"""bodylink session from its entry point: a simulated session leaves its folder and readable recordings
(with a stdout that fails), a folder with a session, a config or a daemon running on it is refused,
kill -9 in a trial then a resume completes every trial, and a real-clock session driven by the
experimenter's Zenoh commands ends with the same layout. The experimenter's lines are queued inside
the tick and printed between ticks, without waiting for a full stdout.

Short sessions (2-3 trials x 2 targets on a 4 cm sphere, short rests, a 100 Hz loop) keep each test
to seconds.
"""

from __future__ import annotations

import argparse
import fcntl
import io
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml
from kit.realtime import REAL_CLOCK_WATCHDOG_TIMEOUT_S, free_port, wait_until
from kit.zenoh_loopback import hermetic_config
from mcap.reader import make_reader

from apps.cli import main
from apps.commands.client import send_command
from apps.session_cli import _Outputs, _Printer, run
from daemon.config import load_config
from daemon.config.session import PAPER_SCHEDULE, SessionConfig
from daemon.record import read_recording
from daemon.session.manifest import MANIFEST_NAME, new_manifest, read_manifest, write_manifest
from protocol.session import SessionMessage, decode_session

pytestmark = pytest.mark.slow  # bodylink processes over Zenoh

REPO = Path(__file__).resolve().parent.parent
BODYLINK = Path(sys.executable).parent / "bodylink"  # the installed console script, as a lab runs it
SHORT = {
    "loop": {"rate_hz": 100.0},
    "control": {"gain_per_s": 2.0},
    "task": {"sphere_targets": 1, "sphere_radius_m": 0.04, "dwell_s": 0.3},
    "session": {"simulated_familiarisation_s": 1.0, "simulated_rest_s": 0.3},
}


# For the sessions on the real clock: a busy test machine must not trip the loop watchdog (not what
# these tests are about), as in the other real-clock tests.
RELAXED_SAFETY = {"watchdog_timeout_s": REAL_CLOCK_WATCHDOG_TIMEOUT_S}
REPLY_S = 5.0  # bound on one command's reply over Zenoh (the daemon answers within 1 s)


def _config_file(
    folder: Path, schedule: list[str], zenoh: dict[str, Any] | None = None, *, real_clock: bool = False
) -> Path:
    document = json.loads(json.dumps(SHORT))
    document["session"]["schedule"] = schedule
    document["zenoh"] = zenoh if zenoh is not None else {"enabled": False}
    if real_clock:
        document["safety"] = dict(RELAXED_SAFETY)
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def _start(config_path: Path, out: Path, participant: str = "P01") -> int:
    args = argparse.Namespace(
        session_command="start", out=str(out), participant=participant, clock="sim", config=str(config_path)
    )
    return run(load_config(config_path), args)


def _resume(folder: Path) -> int:
    return run(
        load_config(None), argparse.Namespace(session_command="resume", folder=str(folder), clock="sim")
    )


class BrokenStdout(io.TextIOBase):
    """A stdout whose reader is gone: every write fails as a closed pipe's does."""

    def __init__(self) -> None:
        self.writes = 0

    def write(self, text: str) -> int:
        self.writes += 1
        raise BrokenPipeError(32, "Broken pipe")


def _messages(path: Path) -> tuple[dict[str, tuple[str, bytes]], list[tuple[str, Any]]]:
    """The recording's channels (topic -> schema name, schema) and every message, decoded from JSON."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        channels = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            channels[channel.topic] = (schema.name, schema.data)
        messages = [(channel.topic, json.loads(m.data)) for _, channel, m in reader.iter_messages()]
    return channels, messages


def test_a_simulated_session_leaves_its_folder_and_recordings_with_a_broken_stdout(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config_path = _config_file(tmp_path, ["joystick", "body", "dual"])
    out = tmp_path / "P01"
    broken = BrokenStdout()
    with monkeypatch.context() as patch:
        # Printed inside the tick, the first line would end the session at its first tick.
        patch.setattr(sys, "stdout", broken)
        assert _start(config_path, out) == 0
    assert broken.writes == 1  # given up at the first failure
    assert sorted(p.name for p in out.iterdir()) == ["config.yaml", "run-001.mcap", MANIFEST_NAME]
    manifest = read_manifest(out)
    assert manifest.done and [t.name for t in manifest.trials] == ["Joystick 1", "Body 1", "Dual 1"]
    assert manifest.gain_m_s in manifest.gains_m_s and manifest.familiarisation.status == "complete"
    assert [run.file for run in manifest.runs] == ["run-001.mcap"]
    assert load_config(out / "config.yaml").session.schedule == ("joystick", "body", "dual")

    channels, messages = _messages(out / "run-001.mcap")
    name, schema = channels["bodylink/session"]
    assert name == "bodylink.SessionMessage"
    assert json.loads(schema) == SessionMessage.model_json_schema()
    assert {"bodylink/state", "bodylink/events", "bodylink/session"} <= set(channels)
    events = [(m["kind"], m["detail"]) for topic, m in messages if topic == "bodylink/events"]
    kinds = Counter(kind for kind, _ in events)
    assert kinds["session"] == 2 and kinds["familiarisation"] == 2
    assert ("gain", f"kept {manifest.gain_m_s:g} m/s") in events
    trial_events = [detail for kind, detail in events if kind == "trial"]
    for entry in manifest.trials:
        assert any(d.startswith(f"start {entry.index} {entry.name}") for d in trial_events)
        assert f"end {entry.index} {entry.name}: 2 targets, complete" in trial_events
        attempt = entry.attempts[-1]
        assert attempt.file == "run-001.mcap" and attempt.end_s is not None
        assert attempt.end_s > attempt.start_s
    targets = [detail for kind, detail in events if kind == "target"]
    assert sum(d.startswith("shown") for d in targets) == 6
    assert sum(d.startswith("validated") for d in targets) == 6
    sessions = [SessionMessage.model_validate(m) for topic, m in messages if topic == "bodylink/session"]
    assert sessions[0].phase == "familiarisation" and sessions[-1].phase == "done"
    assert {s.trial_name for s in sessions if s.phase == "trial"} == {"Joystick 1", "Body 1", "Dual 1"}
    assert any(s.target_position_in_world is not None for s in sessions)
    commands = [m for topic, m in messages if topic == "bodylink/events" and m["kind"] == "command"]
    assert any("next from simulated_experimenter: accepted" in m["detail"] for m in commands)
    assert any("keep from simulated_operator: accepted" in m["detail"] for m in commands)
    # The recording's run description: the configuration and the task as the run started.
    (run_message,) = [m for topic, m in messages if topic == "bodylink/run"]
    assert run_message["config"]["session"]["schedule"] == ["joystick", "body", "dual"]
    assert run_message["task"]["kind"] == "session"
    assert {"bodylink/input/body", "bodylink/input/joystick", "bodylink/robot/feedback"} <= set(channels)
    # Replayed as recorded, through the same tick code (the session task rebuilt from the recording),
    # the session gives every joint velocity command again, bit for bit.
    assert main(["replay", str(out), "--check", "--out", str(tmp_path / "replayed")]) == 0


@pytest.mark.realtime  # a bound in wall time
def test_the_tick_only_queues_the_lines_and_a_full_stdout_is_not_waited_for(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)
    try:
        while True:  # fill the pipe: a write now would block
            os.write(write_end, b"x" * 65536)
    except BlockingIOError:
        pass
    os.set_blocking(write_end, True)
    stream = os.fdopen(write_end, "w")
    monkeypatch.setattr(sys, "stdout", stream)
    try:
        outputs = _Outputs(_Printer(limit=2))
        for index in range(3):
            outputs.event("trial", f"start {index}", float(index))  # as inside the tick
        outputs.event("target", "shown 0", 3.0)  # recorded, not printed
        assert outputs.printer.dropped == 1  # the oldest line: the queue holds two
        started_s = time.monotonic()
        outputs.printer.drain()  # between ticks: returns at once, the lines stay queued
        assert time.monotonic() - started_s < 0.5
        os.set_blocking(read_end, False)
        while True:
            try:
                if not os.read(read_end, 1 << 20):
                    break
            except BlockingIOError:
                break
        outputs.printer.drain()  # room again: both lines go out
        assert os.read(read_end, 4096) == b"[     1.00 s] trial start 1\n[     2.00 s] trial start 2\n"
        # A stdout that fails is given up: the lines are counted, nothing raises.
        monkeypatch.setattr(sys, "stdout", BrokenStdout())
        outputs.event("trial", "start 3", 4.0)
        outputs.printer.drain()
        outputs.event("trial", "start 4", 5.0)
        outputs.printer.say("the summary")
        assert outputs.printer.broken and outputs.printer.dropped == 4
    finally:
        monkeypatch.undo()
        stream.close()
        os.close(read_end)


def test_a_folder_with_a_session_or_a_config_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config_path = _config_file(tmp_path, ["joystick"])
    out = tmp_path / "P01"
    out.mkdir()
    write_manifest(out, new_manifest("P00", SessionConfig(), "now"))
    before = (out / MANIFEST_NAME).read_bytes()
    assert _start(config_path, out) == 1
    assert "holds a session already (session.json of participant P00)" in capsys.readouterr().err
    assert (out / MANIFEST_NAME).read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST_NAME]
    assert _resume(tmp_path) == 2 and "no session manifest" in capsys.readouterr().err
    # A config.yaml alone: the start would write its own over it.
    configured = tmp_path / "P02"
    configured.mkdir()
    mine = _config_file(configured, ["body"])
    before = mine.read_bytes()
    assert _start(mine, configured) == 1
    assert f"{configured} holds a config.yaml already" in capsys.readouterr().err
    assert mine.read_bytes() == before and [p.name for p in configured.iterdir()] == ["config.yaml"]


def test_a_folder_in_use_is_refused_and_left_as_it_is(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "P01"
    out.mkdir()
    config_path = _config_file(out, ["joystick"])
    manifest = new_manifest("P01", load_config(config_path).session, "now")
    manifest.trials[0].status = "complete"  # done: a resume that gets past the lock returns at once
    write_manifest(out, manifest)
    empty = tmp_path / "P02"
    empty.mkdir()
    before = {path.name: path.read_bytes() for path in out.iterdir()}
    locks = [os.open(folder, os.O_RDONLY) for folder in (out, empty)]  # as a running daemon holds them
    try:
        for descriptor in locks:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert _resume(out) == 1
        assert f"{out} is in use by another bodylink session (pid unknown)" in capsys.readouterr().err
        assert _start(config_path, out) == 1
        assert f"{out} is in use by another bodylink session (pid unknown)" in capsys.readouterr().err
        assert _start(config_path, empty) == 1
        assert f"{empty} is in use by another bodylink session" in capsys.readouterr().err
    finally:
        for descriptor in locks:
            os.close(descriptor)
    assert {path.name: path.read_bytes() for path in out.iterdir()} == before
    assert list(empty.iterdir()) == []
    assert _resume(out) == 0 and "nothing to resume" in capsys.readouterr().out  # the lock was the reason


def _session_process(*argv: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [str(BODYLINK), "session", *argv],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _manifest_when(folder: Path, condition: Any, what: str, timeout_s: float = 60.0) -> Any:
    found: list[Any] = []

    def check() -> bool:
        try:
            manifest = read_manifest(folder)
        except Exception:
            return False
        if condition(manifest):
            found.append(manifest)
            return True
        return False

    wait_until(check, what, timeout_s=timeout_s, poll_s=0.02)
    return found[0]


@pytest.mark.realtime  # bodylink processes, one on the real clock, killed
def test_kill_9_in_a_trial_then_resume_completes_every_trial(tmp_path: Path) -> None:
    # The paper's seven trials. The kill is on the real clock, so that the recording's loss can be
    # measured against the moment of the kill (the daemon's clock is CLOCK_MONOTONIC, the same in
    # every process), with the experimenter's `next` over Zenoh; the resume is on the simulated clock.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    zenoh_section = {"enabled": True, "listen": [endpoint], "mode": "peer"}
    config_path = _config_file(tmp_path, list(PAPER_SCHEDULE), zenoh_section, real_clock=True)
    config = load_config(config_path)
    out = tmp_path / "P02"
    process = _session_process(
        "start", "--participant", "P02", "--out", str(out), "--config", str(config_path), "--clock", "real"
    )

    def experimenter_next() -> bool:  # refused while the last stop still ramps down: ask again
        reply = send_command(config.zenoh, "next", None, REPLY_S)
        return reply is not None and reply.accepted

    try:
        _manifest_when(out, lambda m: m.gain_m_s is not None, "the gain kept", timeout_s=30)
        wait_until(experimenter_next, "Joystick 1 started", timeout_s=10)
        _manifest_when(out, lambda m: m.trials[0].status == "complete", "Joystick 1 done", timeout_s=60)
        wait_until(experimenter_next, "Body 1 started", timeout_s=10)
        _manifest_when(out, lambda m: m.trials[1].status == "running", "Body 1 under way")
        time.sleep(1.0)  # inside the trial (it lasts about 3 s)
        killed_at_s = time.monotonic()
        os.kill(process.pid, signal.SIGKILL)
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL
    recording = read_recording(out / "run-001.mcap")
    assert not recording.complete and recording.states  # readable up to its last flush
    assert recording.end_time_s is not None
    # One flush interval (0.5 s) at most, and the kill's own latency on a loaded machine.
    assert killed_at_s - 1.5 <= recording.end_time_s <= killed_at_s, "at most 1.5 s lost"
    details = [event.detail for event in recording.events if event.kind == "trial"]
    assert any(d.startswith("start 1 Body 1") for d in details)
    assert "end 0 Joystick 1: 2 targets, complete" in details
    killed = read_manifest(out)
    assert killed.trials[1].status == "running" and killed.trials[0].status == "complete"
    # The last flush is at most record.flush_interval_s (0.5 s) of daemon time before the last state
    # the manifest's writer saw: the recording reaches into the interrupted trial.
    assert recording.end_time_s is not None and recording.end_time_s >= killed.trials[1].attempts[-1].start_s

    resumed = _session_process("resume", str(out), "--clock", "sim")
    output, _ = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, output
    assert "interrupted, to run again from the start: Body 1" in output
    manifest = read_manifest(out)
    assert manifest.done and [run.file for run in manifest.runs] == ["run-001.mcap", "run-002.mcap"]
    assert [t.name for t in manifest.trials] == [
        "Joystick 1", "Body 1", "Dual 1", "Joystick 2", "Body 2", "Dual 2", "Joystick 3"
    ]  # fmt: skip
    assert all(t.status == "complete" for t in manifest.trials)
    assert [a.status for a in manifest.trials[1].attempts] == ["interrupted", "complete"]
    assert manifest.trials[1].attempts[-1].file == "run-002.mcap"
    assert [a.file for a in manifest.trials[0].attempts] == ["run-001.mcap"]
    assert (
        manifest.gain_m_s == killed.gain_m_s
        and manifest.sphere_center_in_world_m == killed.sphere_center_in_world_m
    )
    again = read_recording(out / "run-002.mcap")
    assert again.complete
    first_session_event = next(e.detail for e in again.events if e.kind == "session")
    assert first_session_event.startswith("resume: participant P02")
    assert sorted(p.name for p in out.iterdir()) == [
        "config.yaml",
        "run-001.mcap",
        "run-002.mcap",
        MANIFEST_NAME,
    ]


@pytest.mark.realtime  # a bodylink process on the real clock, over Zenoh
def test_a_real_clock_session_driven_over_zenoh(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    zenoh_section = {"enabled": True, "listen": [endpoint], "mode": "peer"}
    config_path = _config_file(tmp_path, ["body", "joystick"], zenoh_section, real_clock=True)
    config = load_config(config_path)
    out = tmp_path / "P03"
    import zenoh

    heard: list[SessionMessage] = []
    viewer = zenoh.open(hermetic_config(connect=[endpoint]))
    process = _session_process(
        "start", "--participant", "P03", "--out", str(out), "--config", str(config_path), "--clock", "real"
    )
    try:
        subscriber = viewer.declare_subscriber(
            config.zenoh.prefix + "/session",
            lambda sample: heard.append(decode_session(sample.payload.to_bytes())),
        )

        def command(name: str) -> None:
            """Send ``name`` until it is answered other than ``stopping`` (the last stop still ramps
            down: "ask again", README); that answer must be an accept."""
            answers: list[Any] = []

            def answered() -> bool:
                answers.append(send_command(config.zenoh, name, None, REPLY_S))
                return answers[-1] is not None and answers[-1].reason != "stopping"

            wait_until(answered, f"an answer to {name} other than stopping", timeout_s=30)
            assert answers[-1].accepted, (name, answers)

        _manifest_when(out, lambda m: m.gain_m_s is not None, "the gain kept", timeout_s=30)
        wait_until(lambda: any(m.phase == "rest" for m in heard), "a rest on Zenoh", timeout_s=10)
        # The familiarisation's stop may still ramp down when the rest begins: `stopping` says
        # "ask again" (README); once it is over, redo is refused for its own reason.
        replies: list[Any] = []

        def redo_answered() -> bool:
            replies.append(send_command(config.zenoh, "redo", None, REPLY_S))
            return replies[-1] is None or replies[-1].reason != "stopping"

        wait_until(redo_answered, "the familiarisation's stop to end", timeout_s=10)
        reply = replies[-1]
        assert reply is not None and not reply.accepted and reply.reason == "nothing_to_redo"
        command("next")
        _manifest_when(out, lambda m: m.trials[0].status == "running", "Body 1 started")
        # A second daemon on the folder is refused while this one runs; the trial runs on.
        assert _resume(out) == 1
        assert read_manifest(out).trials[0].status == "running"
        time.sleep(0.5)
        command("abort")
        _manifest_when(out, lambda m: m.trials[0].status == "aborted", "Body 1 aborted")
        command("next")
        _manifest_when(out, lambda m: m.trials[0].status == "complete", "Body 1 complete", timeout_s=30)
        command("redo")
        _manifest_when(out, lambda m: len(m.trials[0].attempts) == 3 and m.trials[0].status == "complete",
                       "Body 1 redone", timeout_s=30)  # fmt: skip
        command("next")
        output, _ = process.communicate(timeout=60)
        assert process.returncode == 0, output
        # The last message may still be on its way when the process has gone.
        wait_until(lambda: bool(heard) and heard[-1].phase == "done", "the session's done on Zenoh")
        subscriber.undeclare()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        viewer.close()
    manifest = read_manifest(out)
    assert manifest.done and [run.clock for run in manifest.runs] == ["real"]
    assert [(a.status, a.redo) for a in manifest.trials[0].attempts] == [
        ("aborted", False),
        ("complete", False),
        ("complete", True),
    ]
    assert sorted(p.name for p in out.iterdir()) == ["config.yaml", "run-001.mcap", MANIFEST_NAME]
    assert read_recording(out / "run-001.mcap").complete
    assert {m.trial_name for m in heard if m.phase == "trial"} == {"Body 1", "Joystick 1"}
