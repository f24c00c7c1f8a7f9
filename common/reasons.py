"""The reasons the daemon reports, one spelling each: why a tick stopped, limited or refused the motion,
why a source is not usable, why a message was dropped.

Every word is a member of a :class:`enum.StrEnum`, one class per kind of reason, and its value is its
wire form: a member *is* that ``str``, so the state message, the logs and the recordings carry the
same bytes as a literal would, and ``protocol/`` encodes them as it encodes any string. A composite
reason is a base word and a detail, built by the small functions below (``joint_limit(4)`` is
``joint_limit:4``, ``health_problem(Source.BODY, "occluded")`` is ``body_occluded``);
:func:`parse_reason` takes any reason the daemon emits apart again and refuses anything else.

Where a state shows them: ``reasons`` (what acts this tick), ``stop_reason`` (the last stop or fault)
and ``sources.*.last_drop_reason`` (the last message refused).
"""

from __future__ import annotations

from enum import StrEnum
from typing import cast


class Source(StrEnum):
    """The two input sources, as they prefix a health problem: ``body_<health>``, ``joystick_<health>``."""

    BODY = "body"
    JOYSTICK = "joystick"


class Health(StrEnum):
    """What an input adapter's ``health()`` reports (``adapters``), None while it works. The daemon
    names the problem after its source (:func:`health_problem`); a bridge forwards its sender's own
    word, so a health problem may carry a short word not listed here."""

    CLOSED = "closed"  # not opened yet, or closed
    UNKNOWN = "unknown"  # a report with no printable word (daemon.sense)
    NO_SERVER = "no_server"  # natnet: no SERVERINFO yet
    UNSUPPORTED_VERSION = "unsupported_version"
    NO_FRAMES = "no_frames"
    NO_MODEL_DEF = "no_model_def"
    UNKNOWN_BODY = "unknown_body"
    MISSING = "missing"  # the body is left out of the frame
    OCCLUDED = "occluded"
    NO_HEADSET = "no_headset"  # hololens
    TRACKING_LOST = "tracking_lost"
    RELOCALIZED = "relocalized"
    NO_BRIDGE = "no_bridge"  # bridge
    STALE = "stale"
    STUCK = "stuck"
    UNPLUGGED = "unplugged"  # spacemouse
    NEVER_SPOKE = "never_spoke"
    OVERRUN = "overrun"
    READER_STOPPED = "reader_stopped"


class InputProblem(StrEnum):
    """Why an input source is not usable now, by its guard's verdict (``daemon.sense.input_frame``): in
    the tick's reasons, the stop it starts, the cut at its zero deadline and the refusal of an arm
    (``daemon.decide.gate``). An adapter's own report is :func:`health_problem`."""

    BODY_STALE = "body_stale"
    BODY_LOST = "body_lost"
    BODY_ACQUIRING = "body_acquiring"
    BODY_MISSING = "body_missing"
    JOYSTICK_STALE = "joystick_stale"
    JOYSTICK_LOST = "joystick_lost"
    JOYSTICK_NEEDS_REST = "joystick_needs_rest"  # after a stop, until the device is at rest
    JOYSTICK_NOT_AT_REST = "joystick_not_at_rest"  # refuses an arm


class RobotProblem(StrEnum):
    """What is wrong with the robot or its feedback (``daemon.decide.gate``, ``daemon.pipeline``): a
    fault and the stop reason, or the refusal of an arm."""

    ROBOT_FEEDBACK_MISSING = "robot_feedback_missing"
    ROBOT_FEEDBACK_NON_FINITE = "robot_feedback_non_finite"
    ROBOT_FEEDBACK_STALE = "robot_feedback_stale"
    ROBOT_FAULT = "robot_fault"  # robot_fault:<the adapter's text>
    ROBOT_ERROR = "robot_error"  # robot_error:<the exception>, the adapter raised
    EFFECTOR_POSE_NON_FINITE = "effector_pose_non_finite"  # refuses an arm


class LimitReason(StrEnum):
    """What scaled, halted or replaced this tick's values on their way out: the control law
    (``daemon.control``), the output limiter (``daemon.limit``) and the state shown
    (``daemon.report``); in the tick's reasons (``command_non_finite`` is also a fault, a ``qp_*``
    failure of the QP servo the reason of a controlled stop)."""

    LINK_HOLDING = "link_holding"
    LINK_DETACHED = "link_detached"  # control.attach: the link is detached, the arm holds still
    SPEED_LIMITED = "speed_limited"  # the servo's own caps
    TARGET_WORKSPACE = "target_workspace"  # target_workspace:<face>, the desired point clamped
    TARGET_KEEP_OUT = "target_keep_out"  # target_keep_out:<box>:<face>
    STATE_NON_FINITE = "state_non_finite"
    PREVIOUS_NON_FINITE = "previous_non_finite"
    COMMAND_NON_FINITE = "command_non_finite"
    JOINT_SPEED_CAPPED = "joint_speed_capped"
    JOINT_LIMIT = "joint_limit"  # joint_limit:<joint, from 1>
    WORKSPACE = "workspace"  # workspace:<face>
    KEEP_OUT = "keep_out"  # keep_out:<box>:<face>
    BOUNDARY_HALT = "boundary_halt"
    SINGULARITY_SCALED = "singularity_scaled"
    SINGULARITY_HALT = "singularity_halt"
    CARTESIAN_SPEED_CAPPED = "cartesian_speed_capped"
    ANGULAR_SPEED_CAPPED = "angular_speed_capped"
    ACCELERATION_LIMITED = "acceleration_limited"
    OUTPUT_RESCALED = "output_rescaled"
    OUTPUT_NON_FINITE = "output_non_finite"
    DISPLAY_NON_FINITE = "display_non_finite"  # display_non_finite:<field>, shown as zero
    QP_INFEASIBLE = "qp_infeasible"  # the QP servo's constraints cannot all hold: a controlled stop
    QP_MAX_ITERATIONS = "qp_max_iterations"  # the QP solve reached its iteration cap: a controlled stop
    QP_TIME_LIMIT = "qp_time_limit"  # the QP solve took longer than control.qp.time_limit_s: a stop
    QP_FAILED = "qp_failed"  # any other failed QP solve (non-finite inputs or result): a controlled stop
    BODY_BOX_UNPLACED = "body_box_unplaced"  # body boxes configured, no body pose seen since the arm: a stop


class StopProgress(StrEnum):
    """A stop under way or over, in the tick's reasons (``daemon.limit``, ``daemon.pipeline``)."""

    STOP_RAMP = "stop_ramp"
    STOP_DEADLINE = "stop_deadline"  # the ramp steepened for an input's zero deadline
    STOP_CUT = "stop_cut"  # the command cut to zero at that deadline, the last resort
    LATCHED = "latched"  # latched:<stop reason>, disarmed after a stop
    FAULT = "fault"  # fault:<stop reason>


class LoopReason(StrEnum):
    """The fixed-rate loop's own timing (``daemon.decide.supervisor``, ``daemon.pipeline``)."""

    LOOP_STALLED = "loop_stalled"  # the tick that ends a stall; refuses that tick's arm
    WATCHDOG_EXPIRED = "watchdog_expired"  # a stall while armed or stopping: the fault


class StopReason(StrEnum):
    """Why someone asked for a stop or a fault, besides the inputs and the robot: the operator
    (``daemon.pipeline``), the run and its threads (``daemon.runtime``), a display or the task."""

    OPERATOR_DISARM = "operator_disarm"
    OPERATOR_STOP = "operator_stop"  # operator_stop:<origin>
    SHUTDOWN = "shutdown"
    SHUTDOWN_IMMEDIATE = "shutdown_immediate"  # a second shutdown request
    RUN_ENDED = "run_ended"
    BACKGROUND_TASK_DIED = "background_task_died"  # background_task_died:<thread or task>
    DISPLAY_FAILED = "display_failed"  # display_failed:<exception type>
    TASK_FAILED = "task_failed"  # task_failed:<exception type>
    FAMILIARISATION_DONE = "familiarisation_done"  # daemon.session
    TRIAL_DONE = "trial_done"
    TRIAL_ABORTED = "trial_aborted"


class DropReason(StrEnum):
    """Why a message or sample was refused (``sources.*.last_drop_reason``): by the codec
    (``protocol.codec``: the first word, ``wrong_type:quat_xyzw`` when the error names a field), by an
    adapter (its packets and reports), or by a guard (``daemon.sense``)."""

    OVERSIZED = "oversized"  # codec: beyond the payload limit, refused before parsing
    INVALID_JSON = "invalid_json"  # not JSON, not UTF-8, or nested too deep
    WRONG_TYPE = "wrong_type"  # a string or bool for a number, an object for an array, ...
    MISSING_FIELD = "missing_field"
    UNKNOWN_FIELD = "unknown_field"
    WRONG_LENGTH = "wrong_length"  # an array or string too short or too long
    BAD_VALUE = "bad_value"  # not one of the allowed names (frame, tracking, schema_version, ...)
    OUT_OF_RANGE = "out_of_range"  # a bound: a negative counter, a position beyond 1 km, ...
    NON_FINITE = "non_finite"  # NaN or Infinity
    NOT_UNIT = "not_unit"  # a quaternion far from unit norm
    INTERNAL_ERROR = "internal_error"  # the receiving code failed (a bug): see the logged traceback
    UNKNOWN = "unknown"  # an adapter counted a drop and gave no printable reason
    FOREIGN_SENDER = "foreign_sender"  # natnet
    NO_USABLE_VERSION = "no_usable_version"
    MALFORMED = "malformed"
    INVALID_POSE = "invalid_pose"  # also natnet's health while the pose cannot be registered
    READER_ERROR = "reader_error"  # spacemouse
    UNPARSABLE_REPORT = "unparsable_report"
    HIDRAW_QUEUE_FULL = "hidraw_queue_full"
    INVALID = "invalid"  # guards: not a sample at all
    QUAT_NORM = "quat_norm"  # beyond the configured tolerance
    FUTURE_STAMP = "future_stamp"
    OUT_OF_ORDER = "out_of_order"
    JUMP = "jump"


Reason = (
    InputProblem | RobotProblem | LimitReason | StopProgress | LoopReason | StopReason | DropReason | Source
)
"""A base word of a reason (:func:`parse_reason`)."""
REASON_CLASSES: tuple[type[StrEnum], ...] = (
    InputProblem, RobotProblem, LimitReason, StopProgress, LoopReason, StopReason, DropReason,
)  # fmt: skip
"""Every class of reason words (:class:`Source` and :class:`Health` are a health problem's parts)."""

# Base words that come only with a detail after ``:``; every drop reason may come with a field.
_COMPOSITE: frozenset[Reason] = frozenset(
    {
        RobotProblem.ROBOT_FAULT, RobotProblem.ROBOT_ERROR, LimitReason.TARGET_WORKSPACE,
        LimitReason.TARGET_KEEP_OUT, LimitReason.JOINT_LIMIT, LimitReason.WORKSPACE, LimitReason.KEEP_OUT,
        LimitReason.DISPLAY_NON_FINITE, StopProgress.LATCHED, StopProgress.FAULT, StopReason.OPERATOR_STOP,
        StopReason.BACKGROUND_TASK_DIED, StopReason.DISPLAY_FAILED, StopReason.TASK_FAILED,
    }
)  # fmt: skip


def _index() -> tuple[dict[str, Reason], dict[str, Reason]]:
    """The base words that stand alone, and those that take a detail after ``:``."""
    whole: dict[str, Reason] = {}
    with_detail: dict[str, Reason] = {}
    for kind in REASON_CLASSES:
        for member in kind:
            word = cast(Reason, member)
            if word in whole or word in with_detail:
                raise AssertionError(f"{word!r} is spelled by two kinds of reason")  # one word, one idea
            if word not in _COMPOSITE:
                whole[word] = word
            if word in _COMPOSITE or kind is DropReason:
                with_detail[word] = word
    return whole, with_detail


_WHOLE, _WITH_DETAIL = _index()
_SOURCE_PREFIXES = tuple((source, f"{source}_") for source in Source)


def with_detail(base: Reason, detail: object) -> str:
    """``<base>:<detail>``, the form of every composite reason but a health problem
    (``with_detail(StopReason.OPERATOR_STOP, "zenoh")`` is ``operator_stop:zenoh``)."""
    return f"{base}:{detail}"


def health_problem(source: Source | str, health: object) -> str:
    """``<source>_<health>``: a source whose adapter reports ``health`` (``body_occluded``)."""
    return f"{source}_{health}"


def joint_limit(joint_number: int) -> str:
    """``joint_limit:<n>``, joints numbered from 1."""
    return f"{LimitReason.JOINT_LIMIT}:{joint_number}"


def workspace_face(face: str) -> str:
    """``workspace:<face>`` (``x_min`` ... ``z_max``)."""
    return f"{LimitReason.WORKSPACE}:{face}"


def keep_out_face(box_index: int, face: str) -> str:
    """``keep_out:<box>:<face>``, boxes numbered from 0 as configured."""
    return f"{LimitReason.KEEP_OUT}:{box_index}:{face}"


def clamped_target(boundary: str) -> str:
    """``target_<boundary>``: the desired point clamped at a workspace face or a keep-out face."""
    return f"target_{boundary}"


def latched(stop_reason: str) -> str:
    """``latched:<stop reason>``: disarmed after that stop."""
    return f"{StopProgress.LATCHED}:{stop_reason}"


def in_fault(stop_reason: str) -> str:
    """``fault:<stop reason>``: in fault since that stop."""
    return f"{StopProgress.FAULT}:{stop_reason}"


def parse_reason(text: str) -> tuple[Reason, str | None]:
    """The base word and the detail (None for a whole word) of any reason the daemon emits.

    ``joint_limit:4`` gives ``(LimitReason.JOINT_LIMIT, "4")``, ``body_occluded`` gives
    ``(Source.BODY, "occluded")``, ``latched:body_stale`` gives ``(StopProgress.LATCHED, "body_stale")``
    (the detail of ``latched`` and ``fault`` is itself a reason). A whole word wins over a health
    problem: ``body_stale`` is :attr:`InputProblem.BODY_STALE`, whatever reported it.

    Raises:
        ValueError: naming ``text``, when it is no reason of the daemon's.
    """
    whole = _WHOLE.get(text)
    if whole is not None:
        return whole, None
    for source, prefix in _SOURCE_PREFIXES:
        if text.startswith(prefix) and len(text) > len(prefix):
            return source, text[len(prefix) :]
    base, colon, detail = text.partition(":")
    composite = _WITH_DETAIL.get(base) if colon else None
    if composite is None:
        raise ValueError(f"{text!r} is not a reason the daemon reports")
    return composite, detail
