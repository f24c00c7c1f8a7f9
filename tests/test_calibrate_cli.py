"""``bodylink calibrate`` end to end on the loopback backend: the fake arm, the fake Motive through the
real NatNet decoder, the registration, the file; and its refusals. Simulated clock, seeded."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from adapters.base import RobotDescription
from adapters.loopback.config import SimulatedBodyConfig
from apps.calibrate import TRUE_MOTIVE_IN_WORLD
from apps.calibration_rehearsal import collect_points
from apps.cli import main
from common.registration import RegistrationError, RegistrationProblem, register_points
from common.rotations import RigidPose, matrix_to_axis_angle, quat_to_matrix
from daemon.clock import SimulatedClock
from daemon.config.calibration import load_calibration
from daemon.config.loader import ConfigError, load_config, parse_config
from daemon.control.robot_model import RobotModel
from daemon.replay.tape import read_tape
from daemon.runtime import Daemon

TRUE_POSE = (1.1, 0.4, -0.7, 0.0, 0.0, math.sin(0.4), math.cos(0.4))  # 46 deg about z
CONFIG = """\
robot:
  model: gen3
  base_pose_in_world:
    position_m: [0.2, -0.1, 0.75]
    quat_xyzw: [0.0, 0.0, 0.0, 1.0]
"""


def _calibrate(tmp_path: Path, *extra: str) -> tuple[int, Path]:
    config = tmp_path / "config.yaml"
    config.write_text(CONFIG, encoding="utf-8")
    out = tmp_path / "calibration.yaml"
    argv = ["calibrate", "--config", str(config), "--backend", "loopback", "--out", str(out), *extra]
    return main(argv), out


def test_the_loopback_rehearsal_recovers_the_hidden_transform_within_the_noise(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    noise_m = 0.001
    truth = ["--true-motive-in-world", *map(str, TRUE_POSE)]
    status, out = _calibrate(tmp_path, "--noise-m", str(noise_m), "--seed", "5", "--poses", "10", *truth)
    printed = capsys.readouterr().out
    assert status == 0, printed
    assert "RMS " in printed and "worst " in printed and f"wrote {out}" in printed
    assert len([line for line in printed.splitlines() if line.strip()[:2].strip().isdigit()]) == 10
    calibration = load_calibration(out)
    assert calibration.transform_name == "motive_in_world" and calibration.backend == "loopback"
    assert len(calibration.points) == 10 and calibration.worst_m >= calibration.rms_m
    position_error_m = np.linalg.norm(np.subtract(calibration.transform.position_m, TRUE_POSE[:3]))
    rotation = quat_to_matrix(calibration.transform.quat_xyzw)
    angle_error_rad = np.linalg.norm(matrix_to_axis_angle(quat_to_matrix(TRUE_POSE[3:]).T @ rotation))
    assert position_error_m < 3 * noise_m
    # The poses spread about 0.1 m: a rotation off by noise / spread moves a point by the noise.
    assert angle_error_rad < 3 * noise_m / 0.1
    # The world side is the forward kinematics with the configured base: every point is above it.
    assert all(point.in_world_m[2] > 0.75 for point in calibration.points)


def test_without_noise_the_transform_is_exact_to_the_wire_s_float32(tmp_path: Path) -> None:
    status, out = _calibrate(tmp_path, "--noise-m", "0", "--frames-per-pose", "1")
    assert status == 0
    calibration = load_calibration(out)
    assert calibration.rms_m < 1e-6  # NatNet positions are f32: about 1e-7 m at a metre
    np.testing.assert_allclose(calibration.transform.position_m, TRUE_MOTIVE_IN_WORLD[:3], atol=1e-6)


def test_too_few_poses_are_refused_with_the_reason_and_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status, out = _calibrate(tmp_path, "--poses", "3")
    assert status == 1
    error = capsys.readouterr().err
    assert "refused: too_few_points" in error and "at least 4" in error and "nothing written" in error
    assert not out.exists()


def test_an_rms_over_the_threshold_is_refused_after_printing_the_residuals(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status, out = _calibrate(tmp_path, "--noise-m", "0.003", "--max-rms-m", "0.0005")
    captured = capsys.readouterr()
    assert status == 1
    assert "refused: rms_over_threshold" in captured.err and "residual_mm" in captured.out
    assert not out.exists()


def test_the_lab_backend_is_refused_saying_what_it_would_do(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status, out = _calibrate(tmp_path, "--backend", "lab")
    error = capsys.readouterr().err
    assert status == 2
    assert "needs --backend loopback today; the hardware procedure is" in error and "kortex" in error
    assert not out.exists()


def test_bad_arguments_exit_2_naming_the_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _calibrate(tmp_path, "--max-rms-m", "0")[0] == 2
    assert "--max-rms-m 0.0: allowed 0 < value <= 0.1" in capsys.readouterr().err
    assert _calibrate(tmp_path, "--true-motive-in-world", "0", "0", "0", "0", "0", "0", "2")[0] == 2
    assert "--true-motive-in-world" in capsys.readouterr().err


def test_poses_turning_only_the_first_joint_are_coplanar_and_refused() -> None:
    # Joint 1 turns the arm about the base's vertical axis: the marker sweeps one horizontal circle.
    model = RobotModel("gen3")
    start = model.start_joint_positions_rad
    poses = np.array(
        [start + np.array([angle, 0, 0, 0, 0, 0, 0]) for angle in np.deg2rad([-40, -15, 10, 35])]
    )
    description = RobotDescription(
        "gen3", model.lower_limits_rad, model.upper_limits_rad, model.velocity_limits_rad_s, start
    )
    points = collect_points(
        model,
        description,
        poses,
        true_motive_in_world=RigidPose.from_position_quat(TRUE_POSE[:3], TRUE_POSE[3:]),
        marker_in_effector_m=np.zeros(3),
        noise_m=0.0005,
        seed=2,
        frames_per_pose=3,
        lag_s=0.03,
        latency_s=0.01,
    )
    np.testing.assert_allclose(points.joint_positions_rad, poses, atol=2e-3)
    with pytest.raises(RegistrationError) as refused:
        register_points(
            points.points_in_motive_m, points.points_in_world_m, require_non_coplanar=True, min_spread_m=0.02
        )
    assert refused.value.problem is RegistrationProblem.COPLANAR


# The other two frames the paper registers: the robot base and the headset's world --------------------
BASE_TRUTH = (0.9, 1.3, 0.65, 0.0, 0.0, math.sin(-0.6), math.cos(-0.6))  # -69 deg about z
HEADSET_TRUTH = (-0.3, 0.5, -0.6, 0.0, 0.0, math.sin(0.25), math.cos(0.25))  # 29 deg about z


def _recovered(calibration_path: Path, truth: tuple[float, ...]) -> tuple[float, float]:
    """Position [m] and rotation [rad] errors of a written calibration against its truth."""
    calibration = load_calibration(calibration_path)
    position_error_m = float(np.linalg.norm(np.subtract(calibration.transform.position_m, truth[:3])))
    rotation = quat_to_matrix(calibration.transform.quat_xyzw)
    return position_error_m, float(
        np.linalg.norm(matrix_to_axis_angle(quat_to_matrix(truth[3:]).T @ rotation))
    )


@pytest.mark.parametrize(
    ("frame", "truth_option", "truth", "name", "lever_m"),
    [
        ("base", "--true-base-in-world", BASE_TRUTH, "base_in_world", 0.1),
        ("headset", "--true-headset-world-in-world", HEADSET_TRUTH, "headset_world_in_world", 0.15),
    ],
)
def test_the_base_and_the_headset_world_are_recovered_within_the_noise(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], frame: str, truth_option: str,
    truth: tuple[float, ...], name: str, lever_m: float,
) -> None:  # fmt: skip
    noise_m = 0.001
    argv = ["--frame", frame, "--noise-m", str(noise_m), "--seed", "3", truth_option, *map(str, truth)]
    status, out = _calibrate(tmp_path, *argv)
    printed = capsys.readouterr().out
    assert status == 0, printed
    assert f"{name}: position_m" in printed
    assert load_calibration(out).transform_name == name
    position_error_m, angle_error_rad = _recovered(out, truth)
    # The points spread about lever_m around their centre, which lies about a metre from the child
    # frame's origin (the headset's world) or the world's (the base): a rotation error of noise / lever
    # moves that origin by about noise / lever times that metre.
    assert angle_error_rad < 3 * noise_m / lever_m
    assert position_error_m < 3 * noise_m * (1.0 + 1.0 / lever_m)


def test_the_daemon_uses_the_base_and_headset_calibrations_from_its_config(tmp_path: Path) -> None:
    """``{calibration: FILE}`` at robot.base_pose_in_world and at a headset body's headset_world_in_world:
    the effective config holds the files' transforms; a file of the wrong frame at a key is refused."""
    files = {}
    for frame in ("base", "headset"):
        status, written = _calibrate(tmp_path, "--frame", frame)
        assert status == 0
        files[frame] = written.rename(tmp_path / f"{frame}.yaml")
    base_file, headset_file = files["base"], files["headset"]
    config_path = tmp_path / "calibrated.yaml"
    config_path.write_text(
        "robot:\n  base_pose_in_world: {calibration: base.yaml}\n"
        "inputs:\n  body:\n    kind: hololens\n    headset_world_in_world: {calibration: headset.yaml}\n",
        encoding="utf-8",
    )
    config = load_config(config_path)
    assert config.robot.base_pose_in_world == load_calibration(base_file).transform
    assert config.inputs.body.headset_world_in_world == load_calibration(headset_file).transform  # type: ignore[union-attr]
    # The daemon's model places the base where the file says.
    model = RobotModel.from_config(config.robot)
    fresh = RobotModel(config.robot.model)
    q = model.start_joint_positions_rad
    base = load_calibration(base_file).transform
    expected = RigidPose.from_position_quat(base.position_m, base.quat_xyzw).transform_point(
        fresh.effector_pose(q).position
    )
    np.testing.assert_allclose(model.effector_pose(q).position, expected, atol=1e-12)
    # The files themselves go with the effective config, so every recording keeps them.
    applied = config.calibrations
    assert set(applied) == {"robot.base_pose_in_world", "inputs.body.headset_world_in_world"}
    assert applied["robot.base_pose_in_world"].file == "base.yaml"
    assert applied["robot.base_pose_in_world"].points == load_calibration(base_file).points
    recording = tmp_path / "run.mcap"
    recorded_config = config.model_copy(
        update={"record": config.record.model_copy(update={"path": str(recording)})}
    )
    recorded_config = recorded_config.model_copy(
        update={"inputs": recorded_config.inputs.model_copy(update={"body": SimulatedBodyConfig()})}
    )  # the loopback body (no headset here); the base's file stays
    recorded_config = parse_config(recorded_config.model_dump(mode="json") | {"calibrations": {
        "robot.base_pose_in_world": applied["robot.base_pose_in_world"].model_dump(mode="json")
    }})  # fmt: skip
    with Daemon(recorded_config, SimulatedClock()) as daemon:
        for k in range(3):
            daemon.tick(k * 0.005)
    run = read_tape(recording).run
    stored = run["config"]["calibrations"]["robot.base_pose_in_world"]
    assert (
        stored["file"] == "base.yaml"
        and stored["date"] == applied["robot.base_pose_in_world"].model_dump(mode="json")["date"]
    )
    assert run["calibration"]["robot.base_pose_in_world"] == base.model_dump(mode="json")
    # An entry whose transform is not the one at its key (a hand edit, a leftover) is refused.
    stale = config.model_dump(mode="json")
    stale["robot"]["base_pose_in_world"] = {"position_m": [0.0, 0.0, 0.0], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}
    with pytest.raises(
        ConfigError, match=re.escape("calibrations.robot.base_pose_in_world: the file 'base.yaml' holds")
    ):
        parse_config(stale)
    swapped = tmp_path / "swapped.yaml"
    swapped.write_text("robot:\n  base_pose_in_world: {calibration: headset.yaml}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="registers headset_world_in_world, this key needs base_in_world"):
        load_config(swapped)
