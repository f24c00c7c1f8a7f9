"""A config names a calibration file instead of typing a registration: the daemon uses its transform."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from common.registration import register_points
from common.rotations import quat_to_matrix
from daemon.config.calibration import TransformName, calibration_from_registration, save_calibration
from daemon.config.loader import ConfigError, load_config

QUAT_XYZW = (0.0, 0.0, np.sin(np.pi / 6), np.cos(np.pi / 6))  # 60 degrees about z
POSITION_M = (0.8, -1.2, -0.75)


def write_calibration(
    path: Path, transform_name: TransformName = "motive_in_world", backend: str = "loopback"
) -> None:
    """A calibration of a known transform from noise-free, well spread points."""
    rng = np.random.default_rng(3)
    in_child = rng.uniform(-0.5, 0.5, (8, 3))
    in_world = in_child @ quat_to_matrix(np.array(QUAT_XYZW)).T + np.array(POSITION_M)
    registration = register_points(in_child, in_world, require_non_coplanar=True)
    calibration = calibration_from_registration(
        transform_name, registration, in_child, in_world, max_rms_m=0.005, backend=backend,  # type: ignore[arg-type]
        procedure="test points", date=datetime(2026, 12, 17, tzinfo=UTC),
    )  # fmt: skip
    save_calibration(calibration, path)


def write_config(folder: Path, config: dict[str, Any]) -> Path:
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(config), encoding="utf-8")
    return path


def natnet_body(registration: object) -> dict[str, Any]:
    return {"kind": "natnet", "rigid_body_name": "thorax", "motive_in_world": registration}


def test_a_natnet_registration_from_a_calibration_file_relative_to_the_config(tmp_path: Path) -> None:
    (tmp_path / "calibration").mkdir()
    write_calibration(tmp_path / "calibration" / "motive.yaml")
    config_path = write_config(
        tmp_path, {"inputs": {"body": natnet_body({"calibration": "calibration/motive.yaml"})}}
    )
    registration = load_config(config_path).inputs.body.motive_in_world  # type: ignore[union-attr]
    np.testing.assert_allclose(registration.position_m, POSITION_M, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.dot(registration.quat_xyzw, QUAT_XYZW)), 1.0, atol=1e-12)


def test_the_robot_base_from_a_calibration_file(tmp_path: Path) -> None:
    write_calibration(tmp_path / "base.yaml", "base_in_world")
    config = load_config(
        write_config(tmp_path, {"robot": {"base_pose_in_world": {"calibration": "base.yaml"}}})
    )
    np.testing.assert_allclose(config.robot.base_pose_in_world.position_m, POSITION_M, atol=1e-12)


def refusal(tmp_path: Path, config: dict[str, Any]) -> str:
    with pytest.raises(ConfigError) as raised:
        load_config(write_config(tmp_path, config))
    return str(raised.value)


def test_a_file_of_another_frame_is_refused_naming_the_key_and_both_frames(tmp_path: Path) -> None:
    write_calibration(tmp_path / "base.yaml", "base_in_world")
    text = refusal(tmp_path, {"inputs": {"body": natnet_body({"calibration": "base.yaml"})}})
    assert "inputs.body.motive_in_world.calibration = 'base.yaml'" in text
    assert "registers base_in_world" in text and "needs motive_in_world" in text


def test_a_rehearsal_never_serves_a_real_arm(tmp_path: Path) -> None:
    write_calibration(tmp_path / "motive.yaml", backend="loopback")
    text = refusal(
        tmp_path,
        {
            "robot": {"adapter": {"kind": "kortex"}},
            "inputs": {"body": natnet_body({"calibration": "motive.yaml"})},
        },
    )
    assert "loopback rehearsal" in text and "'kortex'" in text


def test_a_lab_calibration_serves_a_real_arm(tmp_path: Path) -> None:
    write_calibration(tmp_path / "motive.yaml", backend="lab")
    config_path = write_config(
        tmp_path,
        {
            "robot": {"adapter": {"kind": "kortex"}},
            "inputs": {"body": natnet_body({"calibration": "motive.yaml"})},
        },
    )
    registration = load_config(config_path).inputs.body.motive_in_world  # type: ignore[union-attr]
    np.testing.assert_allclose(registration.position_m, POSITION_M, atol=1e-12)


def test_a_missing_or_edited_file_is_refused_naming_the_key_and_the_file(tmp_path: Path) -> None:
    text = refusal(tmp_path, {"inputs": {"body": natnet_body({"calibration": "nowhere.yaml"})}})
    assert (
        "inputs.body.motive_in_world.calibration = 'nowhere.yaml'" in text and "cannot read the file" in text
    )
    write_calibration(tmp_path / "motive.yaml")
    edited = yaml.safe_load((tmp_path / "motive.yaml").read_text(encoding="utf-8"))
    edited["transform"]["position_m"][0] += 0.01
    (tmp_path / "motive.yaml").write_text(yaml.safe_dump(edited), encoding="utf-8")
    text = refusal(tmp_path, {"inputs": {"body": natnet_body({"calibration": "motive.yaml"})}})
    assert "inputs.body.motive_in_world.calibration = 'motive.yaml'" in text and "edited" in text


def test_a_calibration_file_beside_a_typed_transform_is_refused(tmp_path: Path) -> None:
    write_calibration(tmp_path / "motive.yaml")
    text = refusal(
        tmp_path, {"inputs": {"body": natnet_body({"calibration": "motive.yaml", "position_m": [0, 0, 0]})}}
    )
    assert "inputs.body.motive_in_world.calibration = 'motive.yaml'" in text
    assert "give it alone, without position_m" in text
