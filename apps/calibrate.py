"""``bodylink calibrate``: register Motive's frame O in the world W, and write the calibration file.

    bodylink calibrate --backend loopback --out calibration.yaml [--config PATH] [--poses N]
                       [--noise-m S] [--seed K] [--max-rms-m R] [--frames-per-pose F]
                       [--marker-in-effector-m X Y Z] [--true-motive-in-world X Y Z QX QY QZ QW]

On the loopback backend (the only one today) the fake arm visits ``--poses`` seeded joint
configurations and a fake Motive, related to W by the hidden ``--true-motive-in-world``, tracks a
marker on the effector with ``--noise-m`` of Gaussian noise per axis (see ``calibration_rehearsal``).
The command prints every point's residual, the RMS and the worst, and how far the result is from the
truth, and writes the file (``daemon.config.calibration``). Exit status: 0 written; 1 refused (a
degenerate point set, an RMS over ``--max-rms-m``, a procedure that failed), nothing written; 2 bad
arguments, a bad config, or ``--backend lab``.
"""

from __future__ import annotations

import argparse
import math
import sys
from datetime import UTC, datetime
from typing import Any

import numpy as np
from pydantic import ValidationError

from adapters.base import RobotDescription
from adapters.loopback.config import FakeRobotConfig
from apps.calibration_rehearsal import RehearsalError, calibration_poses, collect_points
from common.config_base import TransformConfig
from common.registration import RegistrationError, register_points
from common.rotations import RigidPose, matrix_to_axis_angle
from daemon.config import Config
from daemon.config.calibration import calibration_from_registration, save_calibration
from daemon.control.robot_model import RobotModel

EXIT_REFUSED = 1
EXIT_USAGE = 2
#: The rehearsal's hidden truth: Motive's floor origin 0.75 m under a table-mounted base, 1.2 m
#: away, turned 120 deg about the vertical and tilted 0.5 deg (a ground plane is never quite level).
TRUE_MOTIVE_IN_WORLD = (0.8, -1.2, -0.75, 0.0036, 0.0021, 0.8660, 0.5)
MIN_SPREAD_M = 0.02
"""Poses whose marker positions spread less than this out of their best line or plane are refused
[m]: with millimetre noise, the rotation about a flatter set is decided by the noise."""

LAB_PROCEDURE = (
    "needs --backend loopback today; the hardware procedure is: with the arm on the Kortex backend "
    "(robot.adapter.kind: kortex) and Motive streaming a rigid body whose pivot is the marker on the "
    "effector (inputs.body.kind: natnet), move the arm through --poses spread joint configurations at "
    "the config's joint speed limit, and at each, once still, pair the arm's forward kinematics with "
    "the average of --frames-per-pose NatNet frames; then solve motive_in_world as on the loopback "
    "backend. It moves the real arm, which this command does not yet do: rehearse it with "
    "--backend loopback and register by hand until then."
)


def add_parser(commands: Any) -> None:
    """Add ``calibrate`` to the ``bodylink`` subcommands."""
    parser = commands.add_parser(
        "calibrate", help="register Motive's frame in W and write a calibration file"
    )
    parser.add_argument("--config", help="YAML config: the robot model and its base_pose_in_world")
    parser.add_argument("--backend", required=True, choices=("loopback", "lab"), help="loopback: fake arm")
    parser.add_argument("--out", required=True, help="the calibration file to write (YAML)")
    parser.add_argument("--poses", type=int, default=12, help="arm poses to visit (default 12)")
    parser.add_argument("--noise-m", type=float, default=0.0005, help="fake Motive noise per axis [m]")
    parser.add_argument("--seed", type=int, default=1, help="seed of the poses and the noise")
    parser.add_argument("--max-rms-m", type=float, default=0.005, help="refuse an RMS residual over this [m]")
    parser.add_argument("--frames-per-pose", type=int, default=10, help="Motive frames averaged per pose")
    parser.add_argument(
        "--marker-in-effector-m",
        type=float,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("X", "Y", "Z"),
        help="the marker body's pivot in the effector frame [m] (measure it, or put the pivot there)",
    )
    parser.add_argument(
        "--true-motive-in-world",
        type=float,
        nargs=7,
        default=TRUE_MOTIVE_IN_WORLD,
        metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
        help="loopback only: the hidden pose of Motive's Z-up frame in W the rehearsal must recover",
    )


def _usage_problem(args: argparse.Namespace) -> str | None:
    if args.poses < 1:
        return f"--poses {args.poses}: must be at least 1"
    if not (math.isfinite(args.noise_m) and args.noise_m >= 0.0):
        return f"--noise-m {args.noise_m}: must be >= 0"
    if not 0.0 < args.max_rms_m <= 0.1:
        return f"--max-rms-m {args.max_rms_m}: allowed 0 < value <= 0.1"
    if args.frames_per_pose < 1:
        return f"--frames-per-pose {args.frames_per_pose}: must be at least 1"
    return None


def run(config: Config, args: argparse.Namespace) -> int:
    """Run ``bodylink calibrate`` with a loaded config; returns the exit status."""
    if args.backend != "loopback":
        print(f"bodylink calibrate: {LAB_PROCEDURE}", file=sys.stderr)
        return EXIT_USAGE
    problem = _usage_problem(args)
    try:
        true = TransformConfig(
            position_m=args.true_motive_in_world[:3], quat_xyzw=args.true_motive_in_world[3:]
        )
    except ValidationError as error:
        problem = f"--true-motive-in-world: {error.errors()[0]['msg'].replace('Value error, ', '')}"
    if problem is not None:
        print(f"bodylink calibrate: {problem}", file=sys.stderr)
        return EXIT_USAGE
    true_pose = RigidPose.from_position_quat(true.position_m, true.quat_xyzw)
    model = RobotModel.from_config(config.robot)
    start_rad = model.start_joint_positions_rad
    if config.robot.start_joint_positions_deg is not None:
        start_rad = np.deg2rad(np.array(config.robot.start_joint_positions_deg, dtype=np.float64))
    description = RobotDescription(
        model.name, model.lower_limits_rad, model.upper_limits_rad, model.velocity_limits_rad_s, start_rad
    )
    fake = config.robot.adapter if isinstance(config.robot.adapter, FakeRobotConfig) else FakeRobotConfig()
    date = datetime.now(UTC)
    try:
        points = collect_points(
            model,
            description,
            calibration_poses(model, start_rad, args.poses, args.seed),
            true_motive_in_world=true_pose,
            marker_in_effector_m=np.array(args.marker_in_effector_m),
            noise_m=args.noise_m,
            seed=args.seed,
            frames_per_pose=args.frames_per_pose,
            lag_s=fake.lag_s,
            latency_s=fake.latency_s,
        )
        print(
            f"bodylink calibrate: motive_in_world from {args.poses} poses of the fake {model.name} "
            f"({points.frames_sent} NatNet frames, noise {1000 * args.noise_m:.3f} mm per axis, "
            f"seed {args.seed})"
        )
        result = register_points(
            points.points_in_motive_m,
            points.points_in_world_m,
            require_non_coplanar=True,
            min_spread_m=MIN_SPREAD_M,
            max_rms_m=args.max_rms_m,
        )
    except RehearsalError as error:
        print(f"bodylink calibrate: refused: {error}", file=sys.stderr)
        return EXIT_REFUSED
    except RegistrationError as error:
        if error.result is not None:
            _print_residuals(points.points_in_motive_m, points.points_in_world_m, error.result.residuals_m)
        print(f"bodylink calibrate: refused: {error}; nothing written", file=sys.stderr)
        return EXIT_REFUSED
    _print_residuals(points.points_in_motive_m, points.points_in_world_m, result.residuals_m)
    print(
        f"RMS {1000 * result.rms_m:.3f} mm, worst {1000 * result.worst_m:.3f} mm "
        f"(pose {result.worst_index + 1}), threshold {1000 * args.max_rms_m:.3f} mm"
    )
    position, quat = result.position_m, result.quat_xyzw
    print(
        f"motive_in_world: position_m {np.round(position, 6).tolist()} quat_xyzw {np.round(quat, 6).tolist()}"
    )
    position_error_m = float(np.linalg.norm(position - true_pose.position))
    angle_error_rad = float(np.linalg.norm(matrix_to_axis_angle(true_pose.rotation.T @ result.rotation)))
    print(
        f"against the rehearsal's truth: position {1000 * position_error_m:.3f} mm, "
        f"rotation {math.degrees(angle_error_rad):.4f} deg"
    )
    procedure = (
        f"loopback rehearsal: fake {model.name} at {args.poses} seeded poses (seed {args.seed}), fake Motive "
        f"with {args.noise_m} m noise per axis, {args.frames_per_pose} NatNet frames averaged per pose, "
        f"marker at {list(args.marker_in_effector_m)} m in the effector frame"
    )
    calibration = calibration_from_registration(
        "motive_in_world",
        result,
        points.points_in_motive_m,
        points.points_in_world_m,
        max_rms_m=args.max_rms_m,
        backend="loopback",
        procedure=procedure,
        date=date,
    )
    save_calibration(calibration, args.out)
    print(f"wrote {args.out}")
    return 0


def _print_residuals(in_motive_m: np.ndarray, in_world_m: np.ndarray, residuals_m: np.ndarray) -> None:
    print(f"{'pose':>4}  {'in_motive_m':<28}  {'in_world_m':<28}  residual_mm")
    for index, (motive, world, residual) in enumerate(zip(in_motive_m, in_world_m, residuals_m, strict=True)):
        motive_text = " ".join(f"{value:8.4f}" for value in motive)
        world_text = " ".join(f"{value:8.4f}" for value in world)
        print(f"{index + 1:>4}  {motive_text:<28}  {world_text:<28}  {1000 * residual:8.3f}")
