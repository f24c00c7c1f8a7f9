"""``bodylink range-calibrate``: record how far a participant can turn, tilt and lean, and fit the link.

    bodylink range-calibrate --participant ID [--config PATH] [--out FILE] [--seconds-per-direction S]
                             [--fraction F] [--zone-fraction Z] [--top-speed-m-s V] [--link-length-m L]

The participant holds still at neutral for a second, then, for each direction of
:data:`common.range_fit.SWEEP` (turn left and right, tilt forward and back, tilt right and
left, lean forward and back), moves as far as is comfortable, holds, and comes back, in
``--seconds-per-direction`` (default 3 s). The body source is the config's ``inputs.body``:

- ``simulated`` (the loopback backend): the simulated participant does the sweep within its own
  mobility profile (``simulated_operator.posture_limits_rad``, ``body_step_range_m``;
  :mod:`apps.participant.range_sweep`), standing where the loopback run puts it, and the link's length
  is the one it will have there;
- any other (the lab): a person, following the prompts this command prints, while the source is
  polled at 100 Hz; ``--link-length-m`` is then the measured distance from the tracked body frame to
  the effector at the start [m].

From the neutral hold and the sweep it computes the range (``common.range_fit``), fits the
amplification, the bubble's zone and its rate to the task sphere (``task.sphere_radius_m``), prints
them and writes the participant's range file (default ``participants/<ID>/range.yaml``;
``daemon.config.range_file``), which a config names as ``control.range_fit: FILE``. Exit status: 0
written; 1 refused (no pose recorded, a range that cannot be fitted), nothing written; 2 bad
arguments or a bad config.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from common.range_fit import (
    SWEEP,
    FitSettings,
    RangeFitError,
    fit_gains,
    mean_pose,
    range_of_motion,
)
from common.rotations import RigidPose
from daemon.config import Config
from daemon.config.range_file import (
    RangeExtents,
    RangeFitFile,
    RangeFitSettings,
    derived_of,
    save_range_fit,
)

EXIT_REFUSED = 1
EXIT_USAGE = 2
POLL_HZ = 100.0
NEUTRAL_S = 1.0
LOOPBACK_PROCEDURE = (
    "the simulated participant (loopback) held still at neutral, then turned, tilted and leaned each way "
    "to the limits of its mobility profile (simulated_operator.posture_limits_rad, body_step_range_m)"
)
LAB_PROCEDURE = (
    "the participant held still at neutral, then, prompted, turned, tilted and leaned each way as far "
    "as was comfortable, held, and came back; the body source polled at 100 Hz"
)

Samples = list[tuple[str, RigidPose]]


def add_parser(commands: Any) -> None:
    """Add ``range-calibrate`` to the ``bodylink`` subcommands."""
    parser = commands.add_parser(
        "range-calibrate",
        help="record a participant's range of motion and fit the link's amplification and bubble to it",
    )
    parser.add_argument("--participant", required=True, help="the participant's id (letters, digits, - _)")
    parser.add_argument("--config", help="YAML config: inputs.body (simulated: the loopback participant)")
    parser.add_argument("--out", help="the range file to write (default participants/<ID>/range.yaml)")
    parser.add_argument("--seconds-per-direction", type=float, default=3.0, help="per direction [s]")
    parser.add_argument("--fraction", type=float, default=0.8, help="share of the range covering the sphere")
    parser.add_argument("--zone-fraction", type=float, default=0.4, help="share inside the bubble's zone")
    parser.add_argument(
        "--top-speed-m-s", type=float, default=0.15, help="bubble: the tip's speed at --fraction [m/s]"
    )
    parser.add_argument(
        "--link-length-m",
        type=float,
        help="body frame to the effector at start [m] (lab; loopback: computed)",
    )


def _loopback(config: Config, seconds: float) -> tuple[Samples, Samples, float]:
    """The simulated participant's neutral hold and sweep, and its link's length [m]."""
    from apps.participant.range_sweep import range_sweep
    from apps.participant.thorax import Stance
    from daemon.control.robot_model import RobotModel

    model = RobotModel.from_config(config.robot)
    start_rad = model.start_joint_positions_rad
    if config.robot.start_joint_positions_deg is not None:
        start_rad = np.deg2rad(np.array(config.robot.start_joint_positions_deg, dtype=np.float64))
    effector = model.effector_pose(start_rad).position
    operator = config.simulated_operator
    stance = Stance.facing(effector + np.array(operator.thorax_offset_from_effector_m), effector)
    samples = range_sweep(operator, stance, seconds)
    neutral = [("neutral", sample.pose_in_world) for sample in samples if sample.segment == "neutral"]
    sweep = [(sample.segment, sample.pose_in_world) for sample in samples if sample.segment != "neutral"]
    link_length_m = float(np.linalg.norm(effector - stance.neutral_marker_in_world.position))
    return neutral, sweep, link_length_m


def _lab(config: Config, seconds: float, say: Callable[[str], None] = print) -> tuple[Samples, Samples]:
    """A person's neutral hold and sweep from the config's body source, with printed prompts."""
    from adapters import registry

    context = registry.AdapterContext(now_s=time.monotonic, key_prefix=config.zenoh.prefix, config=config)
    source = registry.create("body", config.inputs.body, context)
    try:
        source.open()
        say(f"Sit or stand at your neutral posture and hold still ({NEUTRAL_S:g} s).")
        neutral = [("neutral", pose) for pose in _poll(source, NEUTRAL_S)]
        sweep: Samples = []
        for segment, _sign, prompt in SWEEP:
            say(f"Now {prompt} as far as is comfortable, hold, and come back ({seconds:g} s).")
            sweep.extend((segment, pose) for pose in _poll(source, seconds))
    finally:
        source.close()
    return neutral, sweep


def _poll(source: Any, seconds: float) -> list[RigidPose]:
    """The body source's new samples for ``seconds``, at :data:`POLL_HZ` [s]."""
    poses, last = [], None
    end_s = time.monotonic() + seconds
    while (now_s := time.monotonic()) < end_s:
        sample = source.latest(now_s)
        if sample is not None and sample is not last:
            last = sample
            poses.append(RigidPose.from_position_quat(sample.position_in_world, sample.quat_xyzw))
        time.sleep(1.0 / POLL_HZ)
    return poses


def fitted_file(
    participant: str,
    backend: str,
    neutral: Samples,
    sweep: Samples,
    settings: FitSettings,
    seconds_per_direction: float,
    date: datetime,
) -> RangeFitFile:
    """The range file of a neutral hold and a sweep (raises :class:`RangeFitError` if it cannot fit)."""
    rotation, position = mean_pose(
        [pose.rotation for _, pose in neutral], [pose.position for _, pose in neutral]
    )
    motion = range_of_motion(
        rotation, position, [(name, pose.rotation, pose.position) for name, pose in sweep]
    )
    gains = fit_gains(motion, settings)
    return RangeFitFile(
        participant=participant,
        date=date,
        backend="loopback" if backend == "loopback" else "lab",
        procedure=LOOPBACK_PROCEDURE if backend == "loopback" else LAB_PROCEDURE,
        seconds_per_direction=seconds_per_direction,
        samples=len(neutral) + len(sweep),
        range=RangeExtents(
            yaw_rad=motion.yaw_rad,
            pitch_rad=motion.pitch_rad,
            roll_rad=motion.roll_rad,
            lean_m=motion.lean_m,
            pivot_in_body_m=motion.pivot_in_body_m,
        ),
        fit=RangeFitSettings(
            link_length_m=settings.link_length_m,
            sphere_radius_m=settings.sphere_radius_m,
            fraction=settings.fraction,
            zone_fraction=settings.zone_fraction,
            top_speed_m_s=settings.top_speed_m_s,
        ),
        derived=derived_of(
            gains.rotation_gain,
            gains.translation_gain,
            motion.pivot_in_body_m,
            gains.zone_rad,
            gains.zone_m,
            gains.rate_per_s,
        ),
    )


def _usage_problem(args: argparse.Namespace, loopback: bool) -> str | None:
    if not re.fullmatch(r"[A-Za-z0-9_\-]{1,64}", args.participant):
        return f"--participant {args.participant!r}: letters, digits, - and _ only (it names a folder)"
    if not 0.5 <= args.seconds_per_direction <= 60.0:
        return f"--seconds-per-direction {args.seconds_per_direction}: allowed 0.5 to 60"
    if not 0.0 < args.zone_fraction < args.fraction <= 1.0:
        return f"need 0 < --zone-fraction ({args.zone_fraction}) < --fraction ({args.fraction}) <= 1"
    if not 0.0 < args.top_speed_m_s <= 0.5:
        return f"--top-speed-m-s {args.top_speed_m_s}: allowed 0 < value <= 0.5"
    if not loopback and args.link_length_m is None:
        return "--link-length-m: needed with a real body source (the body frame to the effector at start [m])"
    if args.link_length_m is not None and not 0.0 < args.link_length_m <= 3.0:
        return f"--link-length-m {args.link_length_m}: allowed 0 < value <= 3"
    return None


def run(config: Config, args: argparse.Namespace) -> int:
    """Run ``bodylink range-calibrate`` with a loaded config; returns the exit status."""
    loopback = config.inputs.body.kind == "simulated"
    problem = _usage_problem(args, loopback)
    if problem is not None:
        print(f"bodylink range-calibrate: {problem}", file=sys.stderr)
        return EXIT_USAGE
    seconds = args.seconds_per_direction
    date = datetime.now(UTC)
    try:
        if loopback:
            neutral, sweep, link_length_m = _loopback(config, seconds)
        else:
            neutral, sweep = _lab(config, seconds)
        if args.link_length_m is not None:
            link_length_m = args.link_length_m
        settings = FitSettings(
            link_length_m, config.task.sphere_radius_m, args.fraction, args.zone_fraction, args.top_speed_m_s
        )
        result = fitted_file(
            args.participant, "loopback" if loopback else "lab", neutral, sweep, settings, seconds, date
        )
    except (RangeFitError, ValueError) as error:
        print(f"bodylink range-calibrate: refused, nothing written: {error}", file=sys.stderr)
        return EXIT_REFUSED
    out = Path(args.out) if args.out else Path("participants") / args.participant / "range.yaml"
    extents = result.range
    derived = result.derived
    print(
        f"range of {args.participant} ({result.samples} poses): "
        f"yaw {_degrees(extents.yaw_rad)}, pitch {_degrees(extents.pitch_rad)}, "
        f"roll {_degrees(extents.roll_rad)} deg, "
        f"lean {extents.lean_m[0] * 100:+.1f} / {extents.lean_m[1] * 100:+.1f} cm"
    )
    print(
        f"fit for a {settings.sphere_radius_m * 100:g} cm sphere at {link_length_m:.3f} m: rotation gain "
        f"{derived.rotation_gain:.3f}, translation gain {derived.translation_gain:.3f}, bubble zone "
        f"{derived.bubble_zone_deg:.2f} deg / {derived.bubble_zone_m * 100:.2f} cm, "
        f"rate {derived.bubble_rate_per_s:.3f} /s"
    )
    save_range_fit(result, out)
    print(f"wrote {out}; use it with control.range_fit: {out}")
    return 0


def _degrees(extent: tuple[float, float]) -> str:
    return f"{np.degrees(extent[0]):+.1f} / {np.degrees(extent[1]):+.1f}"
