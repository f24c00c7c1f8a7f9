"""The shape of a controlled stop: how steep this tick's ramp toward zero is.

Every controlled stop ramps the previous command to zero by one uniform factor per tick (the output
limiter's rate stage toward a zero target, :mod:`daemon.limit.output_limiter`), so the effector
keeps the direction it had while it slows down. Only the steepness differs, given as the
deceleration of the fastest joint (the others slow down in proportion):

- a stop with no deadline (the operator's stop or disarm, SIGTERM, a fault, and a re-localised
  headset until its last healthy pose is older than ``decelerate_s``: its poses are not used while it
  reports the problem, so from then on its stop has the deadline below): ``a_s =
  safety.stop_deceleration_rad_s2``;
- a stop against a deadline: an input the mode uses is older than its ``decelerate_s``, so at its
  ``zero_s`` the command must be exactly zero (:func:`daemon.decide.gate.input_cut_reason`). The ramp
  is the straight line from the previous command ``v`` to zero at that deadline::

      a = min(max(max|v| / (tau + h), a_s), a_max)

  ``tau >= 0`` the time from this tick to the deadline, ``h`` this tick's step (the limiter's clamped
  dt), ``a_max`` = :data:`DEADLINE_DECELERATION_BOUND_RAD_S2`. It is planned again every tick from the
  command sent last: on schedule every tick gives the same ``a``, so from the speed ``v0`` at the start
  of the stop, ``T0 = zero_s - age`` before the deadline (at most ``zero_s - decelerate_s``: the
  deadline exists once the age passed ``decelerate_s``), the command falls by ``max|v0| * h / T0``
  per tick and is exactly zero at the deadline; after a late tick the rest of the line is steeper.
  Above the bound the ramp runs at the bound and the cut at the deadline stays, the last resort
  (``stop_cut``).

The bound. The command is a joint speed setpoint; the arm tracks it within its own acceleration limits.
Kinova publishes 10 rad/s^2 for the Gen3's joints 5-7 and 1.0 rad/s^2 for joints 1-4; the latter is below
the daemon's own 2.0 rad/s^2 stop deceleration (and equal to its armed acceleration limit): the arm
slows those joints at its own rate whatever it is sent, step or ramp. ``a_max`` = 10 rad/s^2, the largest
rate at which any joint of the arm can follow, is what the 0.5 rad/s default joint cap needs to reach
zero in the 50 ms between ``decelerate_s`` and ``zero_s``: the command then never steps, and never
asks a joint for a faster change than the arm's fastest joints can make.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from common.arrays import FloatArray
from common.vocabulary import ControlMode
from daemon.config.safety import AgeLimits
from daemon.decide.gate import aged_inputs
from daemon.sense.input_frame import InputFrame

DEADLINE_DECELERATION_BOUND_RAD_S2 = 10.0
"""The steepest ramp a stop against a deadline may use (fastest joint) [rad/s^2]; see the module."""

# The line is aimed a hair early (relative), so rounding never leaves 1e-17 rad/s for the cut.
PLAN_SLACK = 1e-9


class StopRamp(NamedTuple):
    """This tick's ramp.

    Attributes:
        deceleration_rad_s2: of the fastest joint (the uniform factor's rate times its speed) [rad/s^2].
        time_left_s: from this tick to the nearest zero deadline [s], None without one.
        steepened: the deadline made the ramp steeper than the normal stop.
    """

    deceleration_rad_s2: float
    time_left_s: float | None
    steepened: bool


def _time_left_s(age_s: float | None, limits: AgeLimits) -> float | None:
    """Time to the source's ``zero_s`` once it is past ``decelerate_s`` [s]; 0 once the cut is due."""
    if age_s is None or not age_s <= limits.zero_s:  # as input_cut_reason: no sample or NaN cuts now
        return 0.0
    if age_s > limits.decelerate_s:
        return limits.zero_s - age_s
    return None


def time_to_zero_deadline_s(
    mode: ControlMode,
    frame: InputFrame,
    body_limits: AgeLimits,
    joystick_limits: AgeLimits,
    body_everywhere: bool = False,
) -> float | None:
    """Time from this tick to the nearest zero deadline of an input the mode uses [s], None if none.

    A source has a deadline once it is older than its ``decelerate_s`` (the age rule that stops the
    arm); the sources and their ages are the ones :func:`daemon.decide.gate.input_cut_reason` judges
    the cut by (:func:`daemon.decide.gate.aged_inputs`).
    """
    candidates = [
        left
        for _, age_s, limits in aged_inputs(mode, frame, body_limits, joystick_limits, body_everywhere)
        if (left := _time_left_s(age_s, limits)) is not None
    ]
    return min(candidates) if candidates else None


def stop_ramp(
    previous_rad_s: FloatArray | Sequence[float],
    step_s: float,
    time_left_s: float | None,
    stop_deceleration_rad_s2: float,
    bound_rad_s2: float = DEADLINE_DECELERATION_BOUND_RAD_S2,
) -> StopRamp:
    """The deceleration of this tick's stop (see the module for the formula).

    Args:
        previous_rad_s: the command sent last tick [rad/s] (finite), an array or a list.
        step_s: this tick's step, the limiter's clamped dt [s].
        time_left_s: from this tick to the zero deadline [s] (negative counts as 0), None: none.
        stop_deceleration_rad_s2: the normal stop's deceleration ``a_s`` [rad/s^2].
        bound_rad_s2: ``a_max``; never below ``a_s`` (a deadline never makes a stop slower).
    """
    normal = stop_deceleration_rad_s2
    if time_left_s is None:
        return StopRamp(normal, None, False)
    speeds = previous_rad_s.tolist() if isinstance(previous_rad_s, np.ndarray) else previous_rad_s
    largest = max(map(abs, speeds), default=0.0)
    horizon_s = max(time_left_s, 0.0) + step_s
    if largest == 0.0:
        return StopRamp(normal, time_left_s, False)
    planned = largest / horizon_s * (1.0 + PLAN_SLACK) if horizon_s > 0.0 else math.inf
    bound = max(bound_rad_s2, normal)
    if planned <= normal:
        return StopRamp(normal, time_left_s, False)
    if planned <= bound * (1.0 + PLAN_SLACK):
        return StopRamp(planned, time_left_s, True)
    # Beyond the bound the ramp cannot reach zero by the deadline: the cut there is the last resort.
    return StopRamp(bound, time_left_s, bound > normal)
