"""What the safety layer concludes from one tick's inputs and robot feedback (pure functions).

- :func:`arm_problems`: why arming is refused now (the mode's inputs fresh, the joystick at rest,
  the robot without fault and with fresh feedback).
- :func:`input_stop_reason`: while armed, the input problem that starts a controlled stop.
- :func:`input_cut_reason`: the input problem that makes the command exactly zero at once (a source
  older than its ``zero_s``: the ramp of the controlled stop is cut short).
- :func:`aged_inputs`: the inputs whose age decides that cut, with their ages (the stop profile aims
  its ramp at the same deadlines).
- :func:`robot_problem`: a robot fault, missing, stale or non-finite feedback.

Which inputs matter depends on the mode: joystick mode does not need the body, body mode does not
need the joystick (but arming still wants it at rest, so a hand resting on it cannot start a
motion). The body also matters in every mode (``body_everywhere``) when it places keep-out boxes (the QP
servo's ``control.qp.body_everywhere``: a box where the person was, not where they are, keeps nobody safe)
or turns the effector (``control.orientation.source: body``): a stale or lost body then stops the arm
as it does in body mode.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from adapters.base import JointFeedback
from common.reasons import Health, InputProblem, RobotProblem, Source, health_problem, with_detail
from common.vocabulary import ControlMode
from daemon.config.safety import AgeLimits
from daemon.sense.input_frame import InputFrame

USES_BODY: dict[ControlMode, bool] = {
    "joystick": False,
    "body": True,
    "dual": True,
    "mixed": True,
    "bubble": True,
}
USES_JOYSTICK: dict[ControlMode, bool] = {
    "joystick": True,
    "body": False,
    "dual": True,
    "mixed": True,
    "bubble": False,
}
_STOPPING_JOYSTICK_STATES = ("unhealthy", "decelerate", "zero", "lost")
# Body health reports that mean the poses themselves are wrong, not just absent: the source is
# dropped at once (a controlled stop). Every other report (occluded, missing, no frames, stale, a
# bridge's own flag, ...) means "no new sample": LiveInputs hands no sample read under a report to the
# guard, so the pose is not used and the age of the last healthy one decides, as for silence.
UNTRUSTED_BODY_HEALTH = (
    Health.RELOCALIZED,
    Health.UNKNOWN_BODY,
    Health.NO_MODEL_DEF,
    Health.UNSUPPORTED_VERSION,
)


def _body_reason(frame: InputFrame) -> str:
    # Called only where the body is known not to be usable; body_stale if the frame says nothing.
    return frame.body_problem or InputProblem.BODY_STALE


def robot_problem(feedback: JointFeedback | None, now_s: float, timeout_s: float) -> str | None:
    """``robot_feedback_missing``, ``robot_fault:<text>``, ``robot_feedback_non_finite`` or
    ``robot_feedback_stale``; None if fine."""
    if feedback is None:
        return RobotProblem.ROBOT_FEEDBACK_MISSING
    if feedback.fault is not None:
        return with_detail(RobotProblem.ROBOT_FAULT, feedback.fault)
    if not np.all(np.isfinite(feedback.positions_rad)):
        return RobotProblem.ROBOT_FEEDBACK_NON_FINITE
    if now_s - feedback.receive_time_s > timeout_s:
        return RobotProblem.ROBOT_FEEDBACK_STALE
    return None


def _uses_body(mode: ControlMode, body_everywhere: bool) -> bool:
    """Whether the body is an input now: the mode drives the link with it, or it places keep-out boxes."""
    return USES_BODY[mode] or body_everywhere


def arm_problems(
    mode: ControlMode,
    frame: InputFrame,
    robot: str | None,
    stop_button: bool = False,
    body_everywhere: bool = False,
) -> list[str]:
    """Every reason against arming now, the most important first; empty when arming may proceed.

    Args:
        stop_button: a joystick button is configured as the stop (``safety.buttons.stop``): then the
            joystick must be healthy in every mode, since a stop button on a device that never spoke or
            was unplugged is a stop nobody can press (body mode included, where it drives nothing).
        body_everywhere: the body places keep-out boxes or turns the effector: it must be usable in
            every mode.
    """
    problems: list[str] = []
    if robot is not None:
        problems.append(robot)
    body_problem = frame.body_problem
    if _uses_body(mode, body_everywhere) and body_problem is not None:
        problems.append(body_problem)
    joystick = frame.joystick
    if (USES_JOYSTICK[mode] or stop_button) and joystick.state == "unhealthy":
        problems.append(health_problem(Source.JOYSTICK, joystick.health))
    if not joystick.raw_at_rest:
        problems.append(InputProblem.JOYSTICK_NOT_AT_REST)
    return problems


def input_stop_reason(mode: ControlMode, frame: InputFrame, body_everywhere: bool = False) -> str | None:
    """While armed: the input problem that starts a controlled stop, or None (``body_everywhere``: the body
    places keep-out boxes or turns the effector, so it counts in every mode)."""
    if _uses_body(mode, body_everywhere) and (
        frame.body_health in UNTRUSTED_BODY_HEALTH or frame.body.state != "fresh"
    ):
        return _body_reason(frame)
    if USES_JOYSTICK[mode] and frame.joystick.state in _STOPPING_JOYSTICK_STATES:
        return frame.joystick_problem
    return None


def input_cut_reason(
    mode: ControlMode,
    frame: InputFrame,
    body_limits: AgeLimits,
    joystick_limits: AgeLimits,
    body_everywhere: bool = False,
) -> str | None:
    """A source older than its ``zero_s``: the command must be exactly zero now, ramp or not.

    Judged by age alone (:func:`aged_inputs`), so a stop that starts for another reason (a
    re-localised headset, an unplugged joystick) still ramps.
    """
    for source, age_s, limits in aged_inputs(mode, frame, body_limits, joystick_limits, body_everywhere):
        if age_s is None or not age_s <= limits.zero_s:  # no sample, or a NaN age: cut now
            if source == "body":
                return _body_reason(frame)
            health = frame.joystick.health
            problem = frame.joystick_problem
            if problem is not None:
                return problem
            return InputProblem.JOYSTICK_STALE if health is None else health_problem(Source.JOYSTICK, health)
    return None


def aged_inputs(
    mode: ControlMode,
    frame: InputFrame,
    body_limits: AgeLimits,
    joystick_limits: AgeLimits,
    body_everywhere: bool = False,
) -> list[tuple[Literal["body", "joystick"], float | None, AgeLimits]]:
    """The inputs of ``mode`` whose age can cut the command, as ``(source, age_s, limits)``: the body
    by the age of its last good sample [s] (in every mode with ``body_everywhere``), the
    joystick only while its last value is not at rest (a joystick at rest may be silent)."""
    aged: list[tuple[Literal["body", "joystick"], float | None, AgeLimits]] = []
    if _uses_body(mode, body_everywhere):
        aged.append(("body", frame.body.age_s, body_limits))
    joystick = frame.joystick
    if USES_JOYSTICK[mode] and not joystick.raw_at_rest:
        aged.append(("joystick", joystick.age_s, joystick_limits))
    return aged
