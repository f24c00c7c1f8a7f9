"""daemon.config.calibration: the calibration file's model, its round trip and its precise refusals."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
import yaml

from common.registration import register_points
from common.rotations import axis_angle_to_matrix
from daemon.config import ConfigError
from daemon.config.calibration import (
    CalibrationFile,
    calibration_from_registration,
    load_calibration,
    save_calibration,
)


def _calibration() -> CalibrationFile:
    rng = np.random.default_rng(8)
    in_motive_m = rng.uniform(-0.3, 0.3, size=(6, 3)) + np.array([1.0, 0.5, 1.0])
    in_world_m = in_motive_m @ axis_angle_to_matrix([0.0, 0.0, 1.2]).T + np.array([0.3, -1.0, -0.7])
    in_world_m += rng.normal(0.0, 0.0005, in_world_m.shape)
    result = register_points(in_motive_m, in_world_m)
    return calibration_from_registration(
        "motive_in_world",
        result,
        in_motive_m,
        in_world_m,
        max_rms_m=0.005,
        backend="loopback",
        procedure="test",
        date=datetime(2025, 3, 4, 10, 30, tzinfo=UTC),
    )


def _written(tmp_path: Path, change: dict[str, object] | None = None) -> Path:
    data = _calibration().model_dump(mode="json")
    data.update(change or {})
    path = tmp_path / "calibration.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _problems(path: Path) -> str:
    with pytest.raises(ConfigError) as refused:
        load_calibration(path)
    return str(refused.value)


def test_a_saved_calibration_loads_back_equal(tmp_path: Path) -> None:
    calibration = _calibration()
    save_calibration(calibration, tmp_path / "calibration.yaml")
    assert load_calibration(tmp_path / "calibration.yaml") == calibration
    assert calibration.rms_m > 0.0 and len(calibration.points) == 6
    assert not list(tmp_path.glob(".*.tmp"))


def test_an_unknown_key_names_the_file_the_key_and_the_allowed_keys(tmp_path: Path) -> None:
    message = _problems(_written(tmp_path, {"rms_mm": 0.3}))
    assert f"{tmp_path / 'calibration.yaml'}: rms_mm: unknown key (value 0.3); allowed here:" in message
    assert "max_rms_m" in message and "transform_name" in message


def test_a_bad_value_names_the_key_the_value_and_what_is_allowed(tmp_path: Path) -> None:
    assert "max_rms_m = -1.0: must be greater than 0" in _problems(_written(tmp_path, {"max_rms_m": -1.0}))
    message = _problems(_written(tmp_path, {"transform_name": "robot_in_world"}))
    assert "transform_name = 'robot_in_world'" in message and "'motive_in_world'" in message
    assert "date = '2025-03-04T10:30:00'" in _problems(_written(tmp_path, {"date": "2025-03-04T10:30:00"}))


def test_an_edited_transform_no_longer_matches_its_residuals(tmp_path: Path) -> None:
    data = _calibration().model_dump(mode="json")
    data["transform"]["position_m"][0] += 0.01
    path = tmp_path / "calibration.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    assert "points.0.residual_m" in _problems(path) and "were edited" in _problems(path)


def test_a_calibration_over_its_own_threshold_is_refused(tmp_path: Path) -> None:
    message = _problems(_written(tmp_path, {"max_rms_m": 0.0001}))
    assert "exceeds max_rms_m 0.0001" in message and "never used" in message


def test_duplicate_keys_and_syntax_errors_are_refused_with_the_line(tmp_path: Path) -> None:
    path = tmp_path / "calibration.yaml"
    path.write_text("backend: loopback\nbackend: lab\n", encoding="utf-8")
    assert "duplicate key 'backend'" in _problems(path)
    path.write_text("backend: [loopback\n", encoding="utf-8")
    assert "YAML syntax error at line" in _problems(path)
    assert "cannot read the file" in _problems(tmp_path / "missing.yaml")
