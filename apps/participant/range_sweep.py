"""The simulated participant's range sweep (``bodylink range-calibrate`` on the loopback backend).

A person asked to turn, tilt and lean "as far as is comfortable" goes until the body stops them,
holds, and comes back. The simulated participant does the same with its own motor model (the one of
:mod:`apps.participant.operator`: a first-order response of :data:`~apps.participant.operator.
SMOOTHING_S`, its speed limits, its postural sway): for each direction of
:data:`common.range_fit.SWEEP` it aims a fifth past its own limit (``posture_limits_rad``,
``body_step_range_m``), so the limit itself stops it, for the first :data:`OUT_SHARE` of the time
given to the direction, then aims back at neutral. Before the first direction it holds still at
neutral for :data:`NEUTRAL_S` (segment ``neutral``), as a person is asked to, so the neutral posture is
measured as it would be. Only the direction's own degree of freedom moves
(the lean is its step: the trunk's translation without a turn). Deterministic for a seed (a random
stream of its own, so the reaching runs draw as before).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adapters.loopback.config import SimulatedOperatorConfig
from apps.participant.operator import SMOOTHING_ALPHA, STEP_S
from apps.participant.thorax import Stance, Sway, ThoraxKinematics
from common.range_fit import SWEEP
from common.rotations import RigidPose

NEUTRAL_S = 1.0  # the still hold at neutral before the sweep [s]
OUT_SHARE = 0.6  # of each direction's time: out and holding; the rest: back to neutral
OVERSHOOT = 1.2  # it aims this far past its limit (times the limit): the limit stops it
SWEEP_STREAM = 11  # the sweep's own random stream (the sway's phases)
_AXIS = {"turn": 0, "tilt": 1, "roll": 2, "lean": 3}  # the posture's yaw, pitch, roll, step


@dataclass(frozen=True, slots=True)
class SweepSample:
    """One body pose of the sweep: its segment (``neutral``, ``turn``, ``tilt``, ``roll``, ``lean``),
    time [s] and marker pose in W."""

    segment: str
    t_s: float
    pose_in_world: RigidPose


def neutral_pose(stance: Stance) -> RigidPose:
    """The marker's pose at the neutral posture, without sway."""
    position, quat = ThoraxKinematics(stance).marker(0.0, 0.0, 0.0, 0.0)
    return RigidPose.from_position_quat(position, quat)


def range_sweep(
    config: SimulatedOperatorConfig, stance: Stance, seconds_per_direction: float
) -> list[SweepSample]:
    """The marker poses of one sweep, every :data:`STEP_S`: the hold at neutral, then each direction of
    ``SWEEP`` in turn."""
    thorax = ThoraxKinematics(stance)
    sway = Sway(np.random.default_rng([config.seed, SWEEP_STREAM]), config.sway_rad, config.sway_m)
    limits = (*config.posture_limits_rad, config.body_step_range_m)
    speed_limits = (*(config.body_angular_speed_limit_rad_s,) * 3, config.body_step_speed_limit_m_s)
    posture, rate = [0.0] * 4, [0.0] * 4
    steps = max(1, round(seconds_per_direction / STEP_S))
    samples: list[SweepSample] = []
    t_s = 0.0
    plan = [("neutral", 0, round(NEUTRAL_S / STEP_S))] + [(name, sign, steps) for name, sign, _ in SWEEP]
    for segment, sign, count in plan:
        axis = _AXIS.get(segment, 0)
        for step in range(count):
            goal = sign * OVERSHOOT * limits[axis] if step < OUT_SHARE * count else 0.0
            for k in range(4):
                wanted = config.body_gain_per_s * ((goal if k == axis else 0.0) - posture[k])
                wanted = min(max(wanted, -speed_limits[k]), speed_limits[k])
                rate[k] += SMOOTHING_ALPHA * (wanted - rate[k])
                posture[k] = min(max(posture[k] + rate[k] * STEP_S, -limits[k]), limits[k])
            t_s += STEP_S
            wobble = sway.values_at(t_s)
            position, quat = thorax.marker(*(posture[k] + wobble[k] for k in range(4)))
            samples.append(SweepSample(segment, t_s, RigidPose.from_position_quat(position, quat)))
    return samples
