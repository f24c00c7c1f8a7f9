"""apps.analysis.recording, .sources and .questionnaire: what the analysis reads, and its refusals.

The recordings here are written with the ``mcap`` library's own writer, as the daemon writes them
(JSON states on ``bodylink/state``, events on ``bodylink/events``), with the session's event texts.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import CompressionType, IndexType, Writer
from numpy.testing import assert_allclose

from apps.analysis.questionnaire import QuestionnaireError, read_questionnaires
from apps.analysis.recording import CURVE_POINTS, RecordingReadError, read_file
from apps.analysis.sources import expand, merge

TICK_S = 0.005


class _Recording:
    """A session recording built tick by tick: states on one channel, events on another."""

    def __init__(self, path: Path, **layout: Any) -> None:
        self.stream = path.open("wb")
        # Many chunks, as a long session has; ``layout``: the writer's other choices (no index, no chunk).
        self.writer = Writer(self.stream, **{"chunk_size": 16 * 1024, **layout})
        self.writer.start()
        schema = self.writer.register_schema("json", "jsonschema", b"{}")
        self.state = self.writer.register_channel("bodylink/state", "json", schema)
        self.events = self.writer.register_channel("bodylink/events", "json", schema)
        self.tick = 0

    def event(self, kind: str, detail: str) -> None:
        t = self.tick * TICK_S
        payload = json.dumps({"t": t, "kind": kind, "detail": detail}).encode()
        self.writer.add_message(self.events, round(t * 1e9), payload, round(t * 1e9))

    def step(self, mode: str, desired: tuple[float, float, float], link: tuple[float, float, float]) -> None:
        t = self.tick * TICK_S
        state = {
            "schema_version": 2,
            "t": t,
            "seq": self.tick,
            "mode": mode,
            "body_pose_in_world": {"position": [1.0, 0.0, 1.2], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]},
            "link_in_body": list(link),
            "desired_position_in_world": list(desired),
        }
        self.writer.add_message(self.state, round(t * 1e9), json.dumps(state).encode(), round(t * 1e9))
        self.tick += 1

    def close(self) -> None:
        self.writer.finish()
        self.stream.close()


def _trial(rec: _Recording, index: int, name: str, mode: str, targets: int, complete: bool) -> None:
    rec.event("trial", f"start {index} {name} ({mode}), trial {index + 1}/7, attempt 1")
    for k in range(targets):
        rec.event("target", f"shown {k} ({name})")
        for n in range(200):  # 1 s per target: the desired point moves 10 cm along x, the link 2 cm
            rec.step(mode, (0.5 + 0.1 * n / 199, 0.0, 0.4), (0.8 + 0.02 * n / 199, 0.0, 0.0))
        rec.tick -= 1  # validated on the last tick of the window, the next shown on the same tick
        rec.event("target", f"validated {k} in 0.995 s ({name})")
        rec.tick += 1
    if complete:
        rec.event("trial", f"end {index} {name}: {targets} targets, complete")
    else:
        rec.event("trial", f"abort {index} {name} after {targets} targets")
    for _ in range(50):  # a rest: no target
        rec.step(mode, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def _session(folder: Path, **layout: Any) -> Path:
    folder.mkdir()
    rec = _Recording(folder / "run-001.mcap", **layout)
    rec.event("session", "start: participant P07, 7 trials, 0 complete, recording run-001.mcap")
    _trial(rec, 0, "Joystick 1", "joystick", 2, complete=True)
    _trial(rec, 1, "Dual 1", "dual", 1, complete=False)  # aborted: does not count
    _trial(rec, 1, "Dual 1", "dual", 3, complete=True)
    rec.close()
    return folder


def test_targets_windows_and_the_attempt_that_counts(tmp_path: Path) -> None:
    folder = _session(tmp_path / "P07")
    read = read_file(folder / "run-001.mcap")
    assert read.participant == "P07"
    assert [(a.trial_name, a.complete, len(a.targets)) for a in read.attempts] == [
        ("Joystick 1", True, 2),
        ("Dual 1", False, 1),
        ("Dual 1", True, 3),
    ]
    joystick = read.attempts[0].targets[0]
    assert joystick.t_s.shape == (2,)  # t0 and tf only outside dual mode
    assert joystick.t0_s == pytest.approx(0.0) and joystick.tf_s == pytest.approx(199 * TICK_S)
    assert_allclose(joystick.desired_in_world[:, 0], [0.5, 0.6])
    dual = read.attempts[2].targets[1]
    assert dual.t_s.shape == (CURVE_POINTS,)
    assert_allclose(dual.t_s[[0, -1]], [dual.t0_s, dual.tf_s])
    # The samples kept are the ticks nearest to the normalised times 0, 0.01, ..., 1.
    ticks = dual.t0_s + np.arange(200) * TICK_S
    wanted = dual.t0_s + np.linspace(0.0, 1.0, CURVE_POINTS) * (dual.tf_s - dual.t0_s)
    assert_allclose(dual.t_s, ticks[np.abs(ticks[None, :] - wanted[:, None]).argmin(axis=1)], atol=1e-9)
    assert_allclose(dual.link_in_body[-1], [0.82, 0.0, 0.0])
    data = merge(expand([str(folder)])[0], [read])
    assert [(t.trial_name, len(t.targets)) for t in data.trials] == [("Joystick 1", 2), ("Dual 1", 3)]


@pytest.mark.parametrize(
    "layout",
    [
        {"index_types": IndexType.NONE},  # no message index after the chunks: each chunk is walked
        {"compression": CompressionType.NONE},
        {"use_chunking": False},  # every record at the top level
        {"chunk_size": 512},  # a chunk every few ticks, so windows span many chunks
    ],
    ids=["no-index", "uncompressed", "unchunked", "tiny-chunks"],
)
def test_every_layout_of_the_file_reads_the_same(tmp_path: Path, layout: dict[str, Any]) -> None:
    indexed = read_file(_session(tmp_path / "indexed") / "run-001.mcap")
    other = read_file(_session(tmp_path / "other", **layout) / "run-001.mcap")
    assert (other.participant, other.states) == (indexed.participant, indexed.states)
    assert [(a.trial_name, a.complete, len(a.targets)) for a in other.attempts] == [
        (a.trial_name, a.complete, len(a.targets)) for a in indexed.attempts
    ]
    for mine, theirs in zip(other.attempts, indexed.attempts, strict=True):
        for target, expected in zip(mine.targets, theirs.targets, strict=True):
            assert (target.index, target.t0_s, target.tf_s, target.mode) == (
                expected.index, expected.t0_s, expected.tf_s, expected.mode,
            )  # fmt: skip
            for field in ("t_s", "body_position_in_world", "link_in_body", "desired_in_world"):
                assert np.array_equal(getattr(target, field), getattr(expected, field)), field


def test_a_missing_or_broken_recording_is_named(tmp_path: Path) -> None:
    with pytest.raises(RecordingReadError, match="no such session folder or recording"):
        expand([str(tmp_path / "nowhere")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingReadError, match="no run-"):
        expand([str(tmp_path / "empty")])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingReadError, match=r"bad\.mcap: not a readable recording: .*no MCAP magic"):
        read_file(bad)
    recording = _session(tmp_path / "P07") / "run-001.mcap"
    data = bytearray(recording.read_bytes())
    data[len(data) // 3] ^= 0xFF  # one bit pattern flipped inside a chunk
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingReadError, match=r"bad\.mcap: not a readable recording: .*byte \d+: chunk"):
        read_file(bad)


def test_a_recording_cut_by_a_killed_run_reads_up_to_its_last_whole_chunk(tmp_path: Path) -> None:
    recording = _session(tmp_path / "P07") / "run-001.mcap"
    whole = read_file(recording)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[: recording.stat().st_size // 2])
    read = read_file(cut)
    assert 0 < read.states < whole.states
    assert read.attempts[0].trial_name == "Joystick 1" and len(read.attempts[0].targets) == 2
    assert_allclose(read.attempts[0].targets[1].t_s, whole.attempts[0].targets[1].t_s)


QUESTIONNAIRE = """# the paper's six questions, answers -3 .. 3
participant,mode,q1,q2,q3,q4,q5,q6,simulated
P01,joystick,-2,1,2,2,0,2,no
P01,body,3,0,2,2,1,2,
"""


def test_a_questionnaire_file_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "q.csv"
    path.write_text(QUESTIONNAIRE)
    answers = read_questionnaires(path)
    assert [(a.participant, a.mode, a.answers, a.simulated) for a in answers] == [
        ("P01", "joystick", (-2, 1, 2, 2, 0, 2), False),
        ("P01", "body", (3, 0, 2, 2, 1, 2), False),
    ]


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("P02,dual,0,0,4,0,0,0,no", r"q\.csv:5: field q3 = '4': must be an integer from -3 to 3"),
        ("P02,dual,0,0,x,0,0,0,no", r"q\.csv:5: field q3 = 'x': must be an integer"),
        ("P02,hands,0,0,0,0,0,0,no", r"q\.csv:5: field mode = 'hands': must be one of joystick, body, dual"),
        ("P02,dual,0,0,0,0,0,no", r"q\.csv:5: 8 fields, the header has 9"),
        ("P01,body,0,0,0,0,0,0,no", r"q\.csv:5: field participant/mode: P01 answered body already on line 4"),
        ("P02,dual,0,0,0,0,0,0,maybe", r"q\.csv:5: field simulated = 'maybe'"),
    ],
)
def test_a_bad_questionnaire_names_the_file_line_and_field(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "q.csv"
    path.write_text(QUESTIONNAIRE + line + "\n")
    with pytest.raises(QuestionnaireError, match=message):
        read_questionnaires(path)


def test_a_questionnaire_without_its_columns_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "q.csv"
    path.write_text("participant,mode,q1,q2,q3,q4,q5\nP01,body,0,0,0,0,0\n")
    with pytest.raises(QuestionnaireError, match=r"q\.csv:1: missing column\(s\) q6"):
        read_questionnaires(path)
    path.write_text("participant,mode,q1,q2,q3,q4,q5,q6,age\n")
    with pytest.raises(QuestionnaireError, match=r"q\.csv:1: unknown column 'age'"):
        read_questionnaires(path)


def test_every_control_mode_has_its_colour_in_the_figures() -> None:
    """A plain run's trial is named after its states' mode, any of the daemon's (the per-trial figure
    colours it by mode: a mode without a colour would stop the analysis)."""
    from apps.analysis.figures import MODE_COLOURS
    from common.vocabulary import MODES

    assert set(MODE_COLOURS) == set(MODES)


def test_a_mixed_trial_with_a_missed_target_reads_its_joystick_travel_and_the_miss(tmp_path: Path) -> None:
    """Mixed mode (beyond the paper): every state's applied joystick velocity, times its step, summed
    from t0; a target missed at the session's time limit is counted with its time shown, and a trial
    whose every target was missed still counts."""
    folder = tmp_path / "P08"
    folder.mkdir()
    rec = _Recording(folder / "run-001.mcap")
    rec.event("session", "start: participant P08, 2 trials, 0 complete, recording run-001.mcap")
    rec.event("trial", "start 0 Mixed 1 (mixed), trial 1/2, attempt 1")
    rec.event("target", "shown 0 (Mixed 1)")
    for n in range(200):  # the joystick at (0.2, 0, -0.1) m/s all along (the helper's states have none)
        t = rec.tick * TICK_S
        state = {
            "t": t,
            "mode": "mixed",
            "body_pose_in_world": {"position": [1.0, 0.0, 1.2], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]},
            "link_in_body": [0.3, 0.0, 0.0],
            "joystick_velocity_in_world": [0.2, 0.0, -0.1],
            "desired_position_in_world": [0.5 + 0.001 * n, 0.0, 0.4],
        }
        rec.writer.add_message(rec.state, round(t * 1e9), json.dumps(state).encode(), round(t * 1e9))
        rec.tick += 1
    rec.tick -= 1
    rec.event("target", "validated 0 in 0.995 s (Mixed 1)")
    rec.event("target", "shown 1 (Mixed 1)")
    rec.tick += 4
    rec.event("target", "missed 1 after 0.020 s (Mixed 1)")
    rec.event("trial", "end 0 Mixed 1: 1 targets, 1 missed, complete")
    rec.event("trial", "start 1 Bubble 1 (bubble), trial 2/2, attempt 1")
    rec.event("target", "shown 0 (Bubble 1)")
    rec.tick += 10
    rec.event("target", "missed 0 after 0.050 s (Bubble 1)")
    rec.event("trial", "end 1 Bubble 1: 0 targets, 1 missed, complete")
    rec.close()
    read = read_file(folder / "run-001.mcap")
    mixed, bubble = read.attempts
    assert (mixed.trial_name, mixed.mode, mixed.complete, len(mixed.targets)) == ("Mixed 1", "mixed", True, 1)
    assert mixed.missed_s == pytest.approx([4 * TICK_S])
    target = mixed.targets[0]
    assert target.t_s.shape == (CURVE_POINTS,) and target.joystick_travel_in_world is not None
    assert_allclose(target.joystick_travel_in_world[0], 0.0)  # nothing before t0 counts
    assert_allclose(target.joystick_travel_in_world[-1], [0.2 * 199 * TICK_S, 0.0, -0.1 * 199 * TICK_S])
    assert (bubble.trial_name, bubble.complete, len(bubble.targets)) == ("Bubble 1", True, 0)
    assert bubble.missed_s == pytest.approx([10 * TICK_S])
    data = merge(expand([str(folder)])[0], [read])
    assert [(t.trial_name, len(t.targets), len(t.missed_s)) for t in data.trials] == [
        ("Mixed 1", 1, 1),
        ("Bubble 1", 0, 1),
    ]
