"""Recording every tick's inputs, and replaying them through the same tick code (``bodylink replay``).

A run of the loopback daemon is recorded; its replay with the recorded robot feedback reproduces every
joint velocity command bit for bit, so does a replay with the fake arm (the loopback arm is
deterministic), and so does a replay of the replay's own recording. Another gain gives another run.
A run with a lying robot (non-finite feedback, a refused command) replays to the same faults.
"""

from __future__ import annotations

import asyncio
import json
import math
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader

from adapters import registry
from adapters.base import JointFeedback
from adapters.loopback.fake_robot import FakeRobot
from apps.cli import main
from daemon.clock import SimulatedClock
from daemon.config import Config, parse_config
from daemon.record import read_recording
from daemon.record.channels import CHANNELS, RUN_TOPIC, encode, number, to_float
from daemon.replay import read_tape, replay
from daemon.runtime import Daemon

pytestmark = pytest.mark.slow  # recorded runs replayed, and a bodylink process

BODYLINK = Path(sys.executable).parent / "bodylink"
RUN_S = 3.0  # long enough to arm (0.3 s), move, and stop at the end


def _config(path: Path, **overrides: Any) -> Config:
    document: dict[str, Any] = {
        "zenoh": {"enabled": False},
        "record": {"path": str(path)},
        "task": {"sphere_targets": 1},
    }
    document.update(overrides)
    return parse_config(document, "<test>")


def _record(config: Config, create_adapter: Any = registry.create, duration_s: float = RUN_S) -> None:
    with Daemon(config, SimulatedClock(), create_adapter=create_adapter) as daemon:
        asyncio.run(daemon.run(duration_s=duration_s))


def _bits(values: tuple[float, ...]) -> tuple[bytes, ...]:
    return tuple(struct.pack("<d", v) for v in values)


@pytest.fixture(scope="module")
def dual_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "dual.mcap"
    _record(_config(path, control={"mode": "dual"}))
    return path


@pytest.mark.parametrize("robot", ["recorded", "fake"])
def test_a_replay_reproduces_every_joint_velocity_command_bit_for_bit(
    dual_recording: Path, robot: str, tmp_path: Path
) -> None:
    tape = read_tape(dual_recording)
    assert tape.recording.complete
    moving = [tick for tick, command in tape.commands_sent.items() if any(command)]
    assert len(moving) > 200, "the recorded run moved the arm"
    result = replay(tape, robot=robot, out=str(tmp_path / "again.mcap"))  # type: ignore[arg-type]
    assert result.identical, result.first_difference
    assert result.ticks == result.equal_ticks == len(tape.commands_sent)
    for tick, command in result.commands.items():
        assert _bits(command) == _bits(tape.commands_sent[tick])
    # The replay recorded itself, inputs and all: its own replay is the same run again.
    again = read_tape(tmp_path / "again.mcap")
    assert again.commands_sent == tape.commands_sent
    assert replay(again).identical


def test_another_gain_gives_another_run_with_its_own_recording(tmp_path: Path) -> None:
    recorded = tmp_path / "joystick.mcap"
    _record(_config(recorded, control={"mode": "joystick"}))
    tape = read_tape(recorded)
    faster = Config.model_validate(tape.run["config"])
    mapping = faster.inputs.joystick_mapping
    faster = faster.model_copy(
        update={
            "inputs": faster.inputs.model_copy(
                update={"joystick_mapping": mapping.model_copy(update={"gain_m_s": 2.0 * mapping.gain_m_s})}
            )
        }
    )
    out = tmp_path / "faster.mcap"
    result = replay(tape, robot="fake", config=faster, out=str(out))
    assert not result.identical
    first = result.first_difference
    assert first is not None and first.tick > 0
    # Before the participant pushed the joystick, the two runs are the same tick for tick.
    assert all(result.commands[t] == tape.commands_sent[t] for t in range(first.tick))
    assert result.largest_difference_rad_s > 0.0
    replayed = read_tape(out)
    assert replayed.run["config"]["inputs"]["joystick_mapping"]["gain_m_s"] == 2.0 * mapping.gain_m_s
    assert replayed.commands_sent == result.commands


class _LyingRobot(FakeRobot):
    """The loopback arm, but at 1.0 s it refuses a command, and at 2.0 s its feedback is
    non-finite for one read: faults whose handling a replay must reproduce."""

    def read_feedback(self, now_s: float) -> JointFeedback:
        feedback = super().read_feedback(now_s)
        if 2.0 <= now_s < 2.004:
            positions = feedback.positions_rad.copy()
            positions[2] = math.nan
            return JointFeedback(positions, feedback.velocities_rad_s, math.inf, feedback.fault)
        return feedback

    def send_joint_velocities(self, velocities_rad_s: np.ndarray, now_s: float) -> None:
        if 1.0 <= now_s < 1.004:
            raise ConnectionError("arm refused the command")
        super().send_joint_velocities(velocities_rad_s, now_s)


def _lying_adapters(slot: str, slot_config: Any, context: registry.AdapterContext) -> Any:
    if slot == "robot":
        assert context.robot is not None
        return _LyingRobot(context.robot, 0.03, 0.01, context.now_s(), context.now_s)
    return registry.create(slot, slot_config, context)


def test_a_lying_robot_replays_to_the_same_faults(tmp_path: Path) -> None:
    path = tmp_path / "lying.mcap"
    _record(_config(path, control={"mode": "joystick"}), _lying_adapters)
    tape = read_tape(path)
    errors = [t.feedback_error for t in tape.ticks if t.feedback_error] + [
        t.send_error for t in tape.ticks if t.send_error
    ]
    assert errors == ["arm refused the command"]
    assert any(t.feedback is not None and math.isnan(t.feedback.positions_rad[2]) for t in tape.ticks)
    result = replay(tape)
    assert result.identical, result.first_difference
    reasons = {event.detail for event in read_recording(path).events if event.kind == "status"}
    assert any("robot_error:arm refused the command" in reason for reason in reasons), reasons


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_every_float_reads_back_bit_for_bit(value: float) -> None:
    encoded = json.loads(encode({"value": number(value)}))["value"]
    decoded = to_float(encoded)
    if math.isnan(value):
        assert math.isnan(decoded)
    else:
        assert struct.pack("<d", decoded) == struct.pack("<d", value)


def test_the_recording_opens_in_the_mcap_library_with_a_json_schema_per_channel(dual_recording: Path) -> None:
    with dual_recording.open("rb") as file:
        reader = make_reader(file)
        summary = reader.get_summary()
        assert summary is not None
        topics = {channel.topic: channel for channel in summary.channels.values()}
        for topic, model in CHANNELS:
            channel = topics[topic]
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            assert json.loads(schema.data)["title"] == model.__name__
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        by_topic = {
            topics_id.topic: counts.get(channel_id, 0) for channel_id, topics_id in summary.channels.items()
        }
        assert by_topic[RUN_TOPIC] == 1
        assert by_topic["bodylink/robot/feedback"] == by_topic["bodylink/state"] > 500
        assert by_topic["bodylink/input/body"] > 0 and by_topic["bodylink/input/joystick"] > 0
        assert by_topic["bodylink/commands"] >= 1  # the participant's arm
        run = next(json.loads(m.data) for _, c, m in reader.iter_messages(topics=[RUN_TOPIC]))
    assert Config.model_validate(run["config"]) == _config(dual_recording, control={"mode": "dual"})
    assert run["robot_model"]["name"] == "gen3" and len(run["robot_model"]["urdf_sha256"]) == 64
    assert run["task"] == {"kind": "single_trial"} and run["clock"] == "sim"
    assert set(run["software"]) >= {"bodylink", "numpy", "pin", "python"}


@pytest.mark.realtime  # a bodylink process on the real clock
def test_a_real_clock_run_of_the_cli_replays_bit_for_bit(tmp_path: Path) -> None:
    config_path = tmp_path / "real.yaml"
    recording = tmp_path / "real.mcap"
    document = {
        "zenoh": {"enabled": False},
        "record": {"path": str(recording)},
        "task": {"sphere_targets": 1},
    }
    config_path.write_text(yaml.safe_dump(document), encoding="utf-8")
    run = subprocess.run(
        [str(BODYLINK), "run", "--config", str(config_path), "--duration", "3", "--mode", "dual"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    tape = read_tape(recording)
    assert tape.run["clock"] == "real" and any(any(c) for c in tape.commands_sent.values())
    ticks = [t.t_s for t in tape.ticks]
    assert len(set(np.round(np.diff(ticks), 9))) > 1, "real ticks are not on an exact grid"
    out = tmp_path / "real.replay.mcap"
    assert main(["replay", str(recording), "--check", "--out", str(out)]) == 0
    assert read_tape(out).commands_sent == tape.commands_sent
    # The fake arm too: it stops when stop() was called (a little after its tick's time on the real
    # clock), which the recording holds.
    stops = [(called_s, t.t_s) for t in tape.ticks for called_s in t.stops]
    assert stops and all(called_s >= t_s for called_s, t_s in stops)  # the run's end: in its tick
    assert main(["replay", str(recording), "--robot", "fake", "--check", "--out", str(out)]) == 0


def test_check_exits_1_and_names_the_first_tick_that_differs(
    dual_recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tape = read_tape(dual_recording)
    slower = Config.model_validate(tape.run["config"])
    slower = slower.model_copy(
        update={"control": slower.control.model_copy(update={"cartesian_speed_limit_m_s": 0.02})}
    )
    config_path = tmp_path / "slower.yaml"
    config_path.write_text(yaml.safe_dump(slower.model_dump(mode="json")), encoding="utf-8")
    out = tmp_path / "slower.replay.mcap"
    arguments = ["replay", str(dual_recording), "--out", str(out), "--check"]
    assert (
        main(["replay", str(dual_recording), "--config", str(config_path), "--out", str(out), "--check"]) == 1
    )
    printed = capsys.readouterr().out
    assert "ticks differ; the first is tick" in printed and "largest difference" in printed
    assert main(arguments) == 0


def test_a_file_without_inputs_is_refused_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"not a recording")
    assert main(["replay", str(path)]) == 2
    assert "cannot replay" in capsys.readouterr().err


def test_a_session_folder_replays_its_runs_and_skips_what_is_not_one(
    dual_recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "P09"
    folder.mkdir()
    (folder / "run-001.mcap").write_bytes(dual_recording.read_bytes())
    (folder / "run-001.repaired.mcap").write_bytes(b"a repaired copy is not a run of its own")
    (folder / "run-002.mcap").write_bytes(dual_recording.read_bytes()[:200])  # killed before a tick
    assert main(["replay", str(folder), "--check", "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "run-001.mcap: " in printed and "every joint velocity command equal" in printed
    assert "run-002.mcap: cannot replay" in printed and "skipped" in printed
    assert "repaired" not in printed
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["run-001.replay.mcap"]


def test_a_bad_out_path_is_an_error_not_a_difference(
    dual_recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "no" / "such" / "folder" / "x.mcap"
    assert main(["replay", str(dual_recording), "--check", "--out", str(out)]) == 2
    assert "cannot replay" in capsys.readouterr().err
