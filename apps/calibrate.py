"""``bodylink calibrate``: register a frame in the world W, and write the calibration file.

    bodylink calibrate --backend loopback --out calibration.yaml [--frame motive|base|headset]
                       [--config PATH] [--poses N] [--noise-m S] [--seed K] [--max-rms-m R]
                       [--frames-per-pose F] [--marker-in-effector-m X Y Z]
                       [--true-motive-in-world X Y Z QX QY QZ QW] [--true-base-in-world ...]
                       [--true-headset-world-in-world ...]

``--frame`` says which frame (the paper registers all three in one W):

- ``motive`` (default): Motive's frame O in W (``motive_in_world``). The fake arm visits ``--poses``
  seeded joint configurations and a fake Motive, related to W by the hidden ``--true-motive-in-world``,
  tracks a marker on the effector (``calibration_rehearsal``).
- ``base``: the robot base B_R in W, for a lab that takes Motive's frame as W (``motive_in_world``
  identity): the same procedure, the arm's forward kinematics in its base frame paired with Motive's
  points, the base hidden at ``--true-base-in-world``.
- ``headset``: the headset's world W_AR in W (``headset_world_in_world``): the head visits ``--poses``
  seeded poses with a rigid body on the headset, the headset's reported head origin paired with
  Motive's, put into W by the known ``--true-motive-in-world`` (``headset_rehearsal``).

Both sides carry ``--noise-m`` of Gaussian noise per axis. The command prints every point's residual,
the RMS and the worst, and how far the result is from the truth, and writes the file
(``daemon.config.calibration``). Exit status: 0 written; 1 refused (a degenerate point set, an RMS
over ``--max-rms-m``, a procedure that failed), nothing written; 2 bad arguments, a bad config, or
``--backend lab``.
"""

from __future__ import annotations

import argparse
import math
import sys
from datetime import UTC, datetime
from typing import Any, NamedTuple

import numpy as np
from pydantic import ValidationError

from adapters.base import RobotDescription
from adapters.loopback.config import FakeRobotConfig
from apps.calibration_rehearsal import RehearsalError, calibration_poses, collect_points
from apps.headset_rehearsal import collect_headset_points, head_poses
from common.config_base import TransformConfig
from common.registration import RegistrationError, register_points
from common.rotations import RigidPose, matrix_to_axis_angle
from daemon.config import Config
from daemon.config.calibration import TransformName, calibration_from_registration, save_calibration
from daemon.control.robot_model import RobotModel

EXIT_REFUSED = 1
EXIT_USAGE = 2
#: The rehearsal's hidden truth: Motive's floor origin 0.75 m under a table-mounted base, 1.2 m
#: away, turned 120 deg about the vertical and tilted 0.5 deg (a ground plane is never quite level).
TRUE_MOTIVE_IN_WORLD = (0.8, -1.2, -0.75, 0.0036, 0.0021, 0.8660, 0.5)
#: The base in Motive's frame taken as W: on a wheelchair 1.4 m from Motive's origin, 0.7 m up,
#: turned -60 deg about the vertical.
TRUE_BASE_IN_WORLD = (1.1, 0.9, 0.7, 0.0, 0.0, -0.5, 0.8660254)
#: The headset's world: where the app started (its floor 1.2 m under the head), turned 35 deg.
TRUE_HEADSET_WORLD_IN_WORLD = (0.4, 0.2, -0.65, 0.0, 0.0, 0.3007058, 0.9537170)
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
    "--backend loopback and register by hand until then. --frame base is the same with W taken as "
    "Motive's frame; --frame headset holds the head still at spread poses while the headset publishes "
    "its pose and Motive tracks a rigid body pivoted at the head frame's origin."
)


def add_parser(commands: Any) -> None:
    """Add ``calibrate`` to the ``bodylink`` subcommands."""
    parser = commands.add_parser(
        "calibrate",
        help="register Motive's frame, the robot base or the headset's world in W; write the file",
    )
    parser.add_argument(
        "--frame",
        choices=("motive", "base", "headset"),
        default="motive",
        help="the frame to register in W (default motive)",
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
        help="loopback only: the hidden pose of Motive's Z-up frame in W the rehearsal must recover "
        "(--frame motive), or the known one the headset's points go through (--frame headset)",
    )
    for name, default, frame in (
        ("--true-base-in-world", TRUE_BASE_IN_WORLD, "the robot base in W (Motive's frame)"),
        ("--true-headset-world-in-world", TRUE_HEADSET_WORLD_IN_WORLD, "the headset's world W_AR in W"),
    ):
        parser.add_argument(
            name,
            type=float,
            nargs=7,
            default=default,
            metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
            help=f"loopback only: the hidden pose of {frame} the rehearsal must recover",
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


class _Collected(NamedTuple):
    """One procedure's outcome: what to register, and what to say and store about it."""

    transform_name: TransformName
    in_child_m: np.ndarray
    in_world_m: np.ndarray
    truth: RigidPose
    procedure: str


def _pose_argument(values: list[float], option: str) -> RigidPose | str:
    """The pose of a ``--true-...`` option, or the problem with it."""
    try:
        transform = TransformConfig(position_m=values[:3], quat_xyzw=values[3:])
    except ValidationError as error:
        return f"{option}: {error.errors()[0]['msg'].replace('Value error, ', '')}"
    return RigidPose.from_position_quat(transform.position_m, transform.quat_xyzw)


def run(config: Config, args: argparse.Namespace) -> int:
    """Run ``bodylink calibrate`` with a loaded config; returns the exit status."""
    if args.backend != "loopback":
        print(f"bodylink calibrate: {LAB_PROCEDURE}", file=sys.stderr)
        return EXIT_USAGE
    problem = _usage_problem(args)
    truths = {}
    for option in ("--true-motive-in-world", "--true-base-in-world", "--true-headset-world-in-world"):
        pose = _pose_argument(getattr(args, option[2:].replace("-", "_")), option)
        if isinstance(pose, str):
            problem = problem or pose
        else:
            truths[option] = pose
    if problem is not None:
        print(f"bodylink calibrate: {problem}", file=sys.stderr)
        return EXIT_USAGE
    date = datetime.now(UTC)
    try:
        if args.frame == "headset":
            collected = _headset(
                args, truths["--true-headset-world-in-world"], truths["--true-motive-in-world"]
            )
        else:
            collected = _arm(config, args, truths)
        result = register_points(
            collected.in_child_m,
            collected.in_world_m,
            require_non_coplanar=True,
            min_spread_m=MIN_SPREAD_M,
            max_rms_m=args.max_rms_m,
        )
    except RehearsalError as error:
        print(f"bodylink calibrate: refused: {error}", file=sys.stderr)
        return EXIT_REFUSED
    except RegistrationError as error:
        if error.result is not None:
            _print_residuals(collected.in_child_m, collected.in_world_m, error.result.residuals_m)
        print(f"bodylink calibrate: refused: {error}; nothing written", file=sys.stderr)
        return EXIT_REFUSED
    _print_residuals(collected.in_child_m, collected.in_world_m, result.residuals_m)
    print(
        f"RMS {1000 * result.rms_m:.3f} mm, worst {1000 * result.worst_m:.3f} mm "
        f"(pose {result.worst_index + 1}), threshold {1000 * args.max_rms_m:.3f} mm"
    )
    position, quat = result.position_m, result.quat_xyzw
    print(
        f"{collected.transform_name}: position_m {np.round(position, 6).tolist()} "
        f"quat_xyzw {np.round(quat, 6).tolist()}"
    )
    truth = collected.truth
    position_error_m = float(np.linalg.norm(position - truth.position))
    angle_error_rad = float(np.linalg.norm(matrix_to_axis_angle(truth.rotation.T @ result.rotation)))
    print(
        f"against the rehearsal's truth: position {1000 * position_error_m:.3f} mm, "
        f"rotation {math.degrees(angle_error_rad):.4f} deg"
    )
    calibration = calibration_from_registration(
        collected.transform_name,
        result,
        collected.in_child_m,
        collected.in_world_m,
        max_rms_m=args.max_rms_m,
        backend="loopback",
        procedure=collected.procedure,
        date=date,
    )
    save_calibration(calibration, args.out)
    print(f"wrote {args.out}")
    return 0


def _arm(config: Config, args: argparse.Namespace, truths: dict[str, RigidPose]) -> _Collected:
    """Motive's frame in W, or the base in W: the fake arm visits the poses, Motive tracks its marker."""
    base = args.frame == "base"
    # For the base, the arm's points are in its own base frame (no base_pose_in_world) and W is
    # Motive's frame: Motive sits at the inverse of the base's pose there, seen from the base.
    model = RobotModel(config.robot.model) if base else RobotModel.from_config(config.robot)
    start_rad = model.start_joint_positions_rad
    if config.robot.start_joint_positions_deg is not None:
        start_rad = np.deg2rad(np.array(config.robot.start_joint_positions_deg, dtype=np.float64))
    description = RobotDescription(
        model.name, model.lower_limits_rad, model.upper_limits_rad, model.velocity_limits_rad_s, start_rad
    )
    fake = config.robot.adapter if isinstance(config.robot.adapter, FakeRobotConfig) else FakeRobotConfig()
    truth = truths["--true-base-in-world"] if base else truths["--true-motive-in-world"]
    points = collect_points(
        model,
        description,
        calibration_poses(model, start_rad, args.poses, args.seed),
        true_motive_in_world=truth.inverse() if base else truth,
        marker_in_effector_m=np.array(args.marker_in_effector_m),
        noise_m=args.noise_m,
        seed=args.seed,
        frames_per_pose=args.frames_per_pose,
        lag_s=fake.lag_s,
        latency_s=fake.latency_s,
    )
    name: TransformName = "base_in_world" if base else "motive_in_world"
    print(
        f"bodylink calibrate: {name} from {args.poses} poses of the fake {model.name} "
        f"({points.frames_sent} NatNet frames, noise {1000 * args.noise_m:.3f} mm per axis, "
        f"seed {args.seed})"
    )
    procedure = (
        f"loopback rehearsal: fake {model.name} at {args.poses} seeded poses (seed {args.seed}), fake Motive "
        f"with {args.noise_m} m noise per axis, {args.frames_per_pose} NatNet frames averaged per pose, "
        f"marker at {list(args.marker_in_effector_m)} m in the effector frame"
        + ("; the arm's points in its base frame, W = Motive's frame" if base else "")
    )
    if base:  # the child is the base: its points are the arm's, the world's are Motive's
        return _Collected(name, points.points_in_world_m, points.points_in_motive_m, truth, procedure)
    return _Collected(name, points.points_in_motive_m, points.points_in_world_m, truth, procedure)


def _headset(args: argparse.Namespace, truth: RigidPose, motive_in_world: RigidPose) -> _Collected:
    """The headset's world in W: the head visits the poses, Motive tracks a rigid body on the headset."""
    points = collect_headset_points(
        head_poses(args.poses, args.seed),
        true_headset_world_in_world=truth,
        motive_in_world=motive_in_world,
        noise_m=args.noise_m,
        seed=args.seed,
        frames_per_pose=args.frames_per_pose,
    )
    print(
        f"bodylink calibrate: headset_world_in_world from {args.poses} head poses ({points.frames_sent} "
        f"headset and NatNet frames each, noise {1000 * args.noise_m:.3f} mm per axis, seed {args.seed})"
    )
    procedure = (
        f"loopback rehearsal: the head at {args.poses} seeded poses (seed {args.seed}), the fake headset's "
        f"head origin against a fake Motive rigid body pivoted there, {args.noise_m} m noise per axis on "
        f"each, {args.frames_per_pose} frames averaged per pose, Motive in W as registered"
    )
    return _Collected(
        "headset_world_in_world",
        points.points_in_headset_world_m,
        points.points_in_world_m,
        truth,
        procedure,
    )


def _print_residuals(in_child_m: np.ndarray, in_world_m: np.ndarray, residuals_m: np.ndarray) -> None:
    print(f"{'pose':>4}  {'in_child_m':<28}  {'in_world_m':<28}  residual_mm")
    for index, (child, world, residual) in enumerate(zip(in_child_m, in_world_m, residuals_m, strict=True)):
        child_text = " ".join(f"{value:8.4f}" for value in child)
        world_text = " ".join(f"{value:8.4f}" for value in world)
        print(f"{index + 1:>4}  {child_text:<28}  {world_text:<28}  {1000 * residual:8.3f}")
