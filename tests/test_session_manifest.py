"""daemon.session.schedule and daemon.session.manifest: named trials, the strict reader, the atomic write,
and the session configuration's checks."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from pydantic import ValidationError

from daemon.config import ConfigError, parse_config
from daemon.config.models import Config
from daemon.config.session import PAPER_SCHEDULE, SessionConfig
from daemon.session import manifest as manifest_module
from daemon.session.manifest import (
    MANIFEST_NAME,
    Attempt,
    Manifest,
    ManifestError,
    ManifestWriter,
    manifest_json,
    mark_interrupted,
    new_manifest,
    read_manifest,
    write_manifest,
)
from daemon.session.schedule import build_schedule


def test_the_paper_schedule_names_its_seven_trials() -> None:
    names = [trial.name for trial in build_schedule(PAPER_SCHEDULE)]
    assert names == ["Joystick 1", "Body 1", "Dual 1", "Joystick 2", "Body 2", "Dual 2", "Joystick 3"]
    assert [trial.index for trial in build_schedule(("dual", "dual"))] == [0, 1]
    assert Config().session.schedule == PAPER_SCHEDULE


def test_a_schedule_with_the_new_modes_names_them_and_the_manifest_carries_them() -> None:
    config = SessionConfig.model_validate({"schedule": ["mixed", "bubble", "dual", "mixed"]})
    manifest = new_manifest("P01", config, "now")
    assert [(t.mode, t.name) for t in manifest.trials] == [
        ("mixed", "Mixed 1"),
        ("bubble", "Bubble 1"),
        ("dual", "Dual 1"),
        ("mixed", "Mixed 2"),
    ]
    assert Manifest.model_validate_json(manifest_json(manifest), strict=True) == manifest


@pytest.mark.parametrize(
    ("section", "needle"),
    [
        ({"gains_m_s": [0.2, 0.2]}, "lists a gain twice"),
        ({"gains_m_s": [0.6]}, "0.6 is not in (0, 0.5]"),
        ({"default_gain_index": 5}, "session.default_gain_index 5 must be < 5"),
        ({"simulated_gain_index": 9}, "session.simulated_gain_index 9"),
        ({"schedule": ["body", "fly"]}, "schedule"),
        ({"target_time_limit_s": 0.0}, "target_time_limit_s"),
        ({"buttons": {"gain": 1, "keep": 1}}, "a different button"),
        ({"schedul": []}, "schedul"),
    ],
)
def test_a_bad_session_config_is_refused_by_name(section: dict[str, object], needle: str) -> None:
    with pytest.raises(ValidationError) as caught:
        SessionConfig.model_validate(section)
    assert needle in str(caught.value)


def test_a_manifest_round_trips_and_names_the_next_trial(tmp_path: Path) -> None:
    manifest = new_manifest("P01", SessionConfig(), "2025-01-01T00:00:00+00:00")
    assert manifest.gain_m_s is None and manifest.familiarisation.status == "pending"
    manifest.trials[0].status = "complete"
    manifest.trials[0].attempts.append(
        Attempt(status="complete", file="run-001.mcap", start_s=1.5, end_s=9.0)
    )
    manifest.sphere_center_in_world_m = (0.5, -0.01, 0.4)
    write_manifest(tmp_path, manifest)
    again = read_manifest(tmp_path)
    assert again == manifest
    assert again.next_trial() == 1 and not again.done
    assert [p.name for p in tmp_path.iterdir()] == [MANIFEST_NAME]  # no temporary file left


def test_without_familiarisation_the_default_gain_is_kept() -> None:
    manifest = new_manifest("P01", SessionConfig(familiarisation=False, default_gain_index=1), "now")
    assert manifest.gain_m_s == 0.15 and manifest.familiarisation.status == "skipped"


def test_a_bad_participant_id_is_refused() -> None:
    with pytest.raises(ManifestError, match="participant 'a b'"):
        new_manifest("a b", SessionConfig(), "now")


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d["trials"][2].update(mode="fly"), "trials[2].mode"),
        (lambda d: d.update(gain_m_s="0.2"), "gain_m_s"),
        (lambda d: d.update(extra=1), "extra"),
        (lambda d: d["trials"][1].pop("status") and d["trials"][1].pop("name"), "trials[1].name"),
        (lambda d: d["trials"][3].update(index=7), "trials[3].index: 7 (expected 3)"),
        (lambda d: d["familiarisation"].update(status=True), "familiarisation.status"),
    ],
)
def test_the_reader_names_the_file_and_the_key(tmp_path: Path, edit: object, needle: str) -> None:
    write_manifest(tmp_path, new_manifest("P01", SessionConfig(), "now"))
    path = tmp_path / MANIFEST_NAME
    document = json.loads(path.read_text())
    edit(document)  # type: ignore[operator]
    path.write_text(json.dumps(document))
    with pytest.raises(ManifestError) as caught:
        read_manifest(tmp_path)
    assert str(path) in str(caught.value) and needle in str(caught.value)


def test_the_reader_refuses_no_file_and_not_json(tmp_path: Path) -> None:
    with pytest.raises(ManifestError, match="no session manifest"):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST_NAME).write_text("{ not json")
    with pytest.raises(ManifestError, match="not JSON"):
        read_manifest(tmp_path)


def test_a_failed_write_leaves_the_old_manifest_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    old = new_manifest("P01", SessionConfig(), "old")
    write_manifest(tmp_path, old)
    calls: list[str] = []

    def failing_replace(source: object, target: object) -> None:
        calls.append(str(target))
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(manifest_module.os, "replace", failing_replace)
    new = new_manifest("P02", SessionConfig(), "new")
    with pytest.raises(OSError, match="No space"):
        write_manifest(tmp_path, new)
    assert calls == [str(tmp_path / MANIFEST_NAME)]
    assert read_manifest(tmp_path) == old
    assert [p.name for p in tmp_path.iterdir()] == [MANIFEST_NAME]


def test_the_write_syncs_the_file_then_the_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[str] = []
    real_fsync = os.fsync

    def fsync(descriptor: int) -> None:
        synced.append(os.readlink(f"/proc/self/fd/{descriptor}"))
        real_fsync(descriptor)

    monkeypatch.setattr(manifest_module.os, "fsync", fsync)
    write_manifest(tmp_path, new_manifest("P01", SessionConfig(), "now"))
    assert len(synced) == 2 and synced[0].endswith(".tmp") and synced[1] == str(tmp_path)


def test_a_resume_marks_what_was_running_as_interrupted() -> None:
    manifest = new_manifest("P01", SessionConfig(), "now")
    manifest.familiarisation.status = "complete"
    manifest.gain_m_s = 0.2
    manifest.trials[0].status = "complete"
    manifest.trials[1].status = "running"
    manifest.trials[1].attempts.append(Attempt(status="running", file="run-001.mcap", start_s=30.0))
    assert mark_interrupted(manifest) == ["Body 1"]
    assert manifest.trials[1].status == "interrupted"
    assert manifest.trials[1].attempts[-1].status == "interrupted"
    assert manifest.next_trial() == 1 and manifest.gain_m_s == 0.2
    cut_early = new_manifest("P01", SessionConfig(), "now")
    cut_early.familiarisation.status = "running"
    assert mark_interrupted(cut_early) == ["familiarisation"] and cut_early.gain_m_s is None


def test_a_resume_leaves_a_trial_whose_redo_was_cut_complete() -> None:
    manifest = new_manifest("P01", SessionConfig(), "now")
    trial = manifest.trials[0]
    trial.attempts.append(Attempt(status="complete", file="run-001.mcap", start_s=10.0, end_s=20.0))
    trial.attempts.append(Attempt(status="running", file="run-001.mcap", start_s=30.0, redo=True))
    trial.status = "running"
    assert mark_interrupted(manifest) == []  # nothing runs again
    assert trial.status == "complete" and [a.status for a in trial.attempts] == ["complete", "interrupted"]
    assert trial.attempts[-1].end_s is None  # the crash's instant is not known
    assert manifest.next_trial() == 1


@pytest.mark.parametrize(
    ("session_buttons", "needle"),
    [
        (
            {"next": 3},
            "session.buttons.next and safety.buttons.stop are both button 3: one press would issue both "
            "commands; session.buttons may use any button 0-31 that safety.buttons leaves free "
            "(it uses arm 0, stop 3)",
        ),
        ({"keep": 0, "gain": 3}, "session.buttons.gain and safety.buttons.stop are both button 3"),
    ],
)
def test_a_session_button_that_is_a_safety_button_is_refused(
    session_buttons: dict[str, int], needle: str
) -> None:
    data = {"safety": {"buttons": {"arm": 0, "stop": 3}}, "session": {"buttons": session_buttons}}
    with pytest.raises(ConfigError) as caught:
        parse_config(data, "lab.yaml")
    assert needle in str(caught.value) and str(caught.value).startswith("lab.yaml: ")
    if "keep" in session_buttons:
        assert "session.buttons.keep and safety.buttons.arm are both button 0" in str(caught.value)
    allowed = {"safety": {"buttons": {"arm": 0, "stop": 3}}, "session": {"buttons": {"next": 1, "keep": 2}}}
    assert parse_config(allowed).session.buttons.next == 1


def test_the_writer_thread_writes_the_newest_and_survives_a_failure(tmp_path: Path) -> None:
    writer = ManifestWriter(tmp_path)
    manifests = [new_manifest(f"P{k}", SessionConfig(), "now") for k in range(20)]
    for manifest in manifests:
        writer.submit(manifest)
    writer.close()
    assert read_manifest(tmp_path) == manifests[-1]
    assert 1 <= writer.writes <= 20 and writer.errors == 0
    gone = ManifestWriter(tmp_path / "missing")
    gone.submit(manifests[0])
    gone.close()
    assert gone.errors == 1 and gone.writes == 0
