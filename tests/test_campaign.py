"""bodylink campaign and bodylink analyze end to end: a tiny campaign (2 simulated participants, two
targets a trial on an 8 cm sphere, the daemon at 50 Hz with k = 1/s to keep it short: the paper's
protocol otherwise) analysed with its questionnaires, every output file; and what analyze refuses."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from apps.analysis.report import FIGURES
from apps.analysis.tables import TARGET_COLUMNS
from apps.cli import main
from common.vocabulary import PAPER_MODES

pytestmark = pytest.mark.slow  # two whole simulated sessions in child processes, then their analysis

BASE = """
loop: {rate_hz: 50}
control: {gain_per_s: 1.0}
task: {sphere_radius_m: 0.08}
session: {simulated_rest_s: 0.5, simulated_familiarisation_s: 2.0}
"""
SCHEDULE = ["Joystick 1", "Body 1", "Dual 1", "Joystick 2", "Body 2", "Dual 2", "Joystick 3"]


@pytest.fixture(scope="module")
def campaign_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("campaign")
    (root / "base.yaml").write_text(BASE)
    argv = ["campaign", "--participants", "2", "--out", str(root / "c"), "--seed", "3", "--jobs", "1"]
    status = main([*argv, "--sphere-targets", "1", "--config", str(root / "base.yaml"), "--no-progress"])
    assert status == 0
    return root / "c"


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as stream:
        return list(csv.DictReader(stream))


def test_the_campaign_writes_every_file_for_participants_who_differ(campaign_folder: Path) -> None:
    with (campaign_folder / "targets.csv").open() as stream:
        assert tuple(next(csv.reader(stream))) == TARGET_COLUMNS
    rows = _rows(campaign_folder / "targets.csv")
    for participant in ("SIM01", "SIM02"):
        mine = [row for row in rows if row["participant"] == participant]
        assert [row["trial"] for row in mine] == [name for name in SCHEDULE for _ in range(2)]
        for row in mine:
            if row["mode"] != "dual":  # b and j in dual trials only
                assert all(row[f"b_{a}"] == row[f"j_{a}"] == "" for a in "xyz")
            assert float(row["completion_time_s"]) >= 1.0  # the 1 s dwell at least
    times = {
        p: [row["completion_time_s"] for row in rows if row["participant"] == p] for p in ("SIM01", "SIM02")
    }
    assert times["SIM01"] != times["SIM02"]
    duals = [row for row in rows if row["mode"] == "dual"]
    assert any(row["b_x"] or row["b_y"] or row["b_z"] for row in duals)
    participants = _rows(campaign_folder / "participants.csv")
    assert [p["simulated"] for p in participants] == ["yes", "yes"]
    assert participants[0]["body_gain_per_s"] != participants[1]["body_gain_per_s"]
    questionnaires = _rows(campaign_folder / "questionnaires.csv")
    assert len(questionnaires) == 6 and {q["simulated"] for q in questionnaires} == {"yes"}
    tests = _rows(campaign_folder / "tests.csv")
    assert {t["test"] for t in tests} == {"shapiro-wilk", "mann-whitney-u"}
    quantities = {t["quantity"] for t in tests if t["test"] == "mann-whitney-u"}
    assert {"completion_time_s", "tbd_alpha_rad", "q1", "q6"} <= quantities
    for name, _ in FIGURES:
        for suffix in ("png", "pdf"):
            assert (campaign_folder / f"{name}.{suffix}").stat().st_size > 1000
    report = (campaign_folder / "report.md").read_text()
    assert "**Simulated participants**" in report and "questionnaire answers are simulated" in report
    assert "| b(tf) median X / Y / Z, Dual 1 | 0.73 / 0.72 / 0.76 |" in report
    assert all(f"![{caption}]({name}.png)" in report for name, caption in FIGURES)
    assert set(PAPER_MODES) == {row["mode"] for row in rows}
    assert "## Every mode" not in report and not (campaign_folder / "targets_reached.png").exists()


def test_analyze_refuses_a_bad_questionnaire_and_a_missing_path_naming_them(
    campaign_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    session = str(campaign_folder / "sessions" / "SIM02")
    bad = tmp_path / "bad.csv"
    bad.write_text(
        (campaign_folder / "questionnaires.csv").read_text().replace("SIM02,body,", "SIM02,bdy,", 1)
    )
    argv = ["analyze", session, "--out", str(tmp_path / "b"), "--questionnaires", str(bad), "--no-progress"]
    assert main(argv) == 2
    assert f"{bad}:6: field mode = 'bdy': must be one of joystick, body, dual" in capsys.readouterr().err
    assert main(["analyze", str(tmp_path / "nowhere"), "--out", str(tmp_path / "c"), "--no-progress"]) == 2
    assert "nowhere: no such session folder or recording" in capsys.readouterr().err
    assert not (tmp_path / "b").exists() and not (tmp_path / "c").exists()  # nothing written


def test_campaign_refuses_an_unknown_schedule_or_mobility_before_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "c")
    assert main(["campaign", "--out", out, "--schedule", "joystick,fly", "--no-progress"]) == 2
    assert "'fly' is not a mode" in capsys.readouterr().err
    assert main(["campaign", "--out", out, "--mobility", "wheelchair", "--no-progress"]) == 2
    assert "--mobility 'wheelchair' is not one of default, limited" in capsys.readouterr().err
    assert main(["campaign", "--out", out, "--target-time-limit", "0", "--no-progress"]) == 2
    assert not (tmp_path / "c").exists()
