"""One control tick, with no timing inside: sense -> decide -> control -> limit -> act and report.

:meth:`ControlPipeline.step` is what the fixed-rate loop calls every tick and what tests and replay
call directly with their own times. Each stage is one method, handed the typed values of the stages
before it (``daemon.stages``), and each has one package:

1. **sense** (``daemon.sense``): every input once, through its guard, into an ``InputFrame``; the arm's
   joints (a fault, stale or non-finite feedback is a robot issue) and the effector pose and Jacobian
   in W (``daemon.control.robot_model``) -> ``Sensed``;
2. **decide** (``daemon.decide``): the supervisor applies the reports of other threads (faults,
   stalls, stops), operator commands and button presses, arming checks and input stops -> ``Decision``;
3. **control** (``daemon.control``): while armed, the virtual link (the paper's Eqs. 2-6), its desired
   point clamped into the allowed space it is given, and the resolved-rate servo -> ``Control``;
4. **limit** (``daemon.limit``): the output limiter, always, last: speed, acceleration, joint limits,
   singularity, workspace; a controlled stop is its ramp to zero, aimed at an input's zero deadline
   when one is near -> ``Output``;
5. **act and report**: send to the robot adapter (a finished stop ends with explicit zero speeds and
   ``stop()``), update the task (``daemon.task``), build the state (``daemon.report.state_message``) and
   hand it to every display (Zenoh, recorder, participant).

Everything a tick reads from outside comes through four doors, each observable, so that a recording
holds all of it and a replay can stand in for it: the input seam (``inputs``), the robot adapter,
the command queue, and the reports of other threads (faults, stalls, stops), drained at the start of
the decide stage, after the inputs and the feedback are read (observed through
:attr:`ControlPipeline.on_reports`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np

from adapters.base import JointFeedback, RobotAdapter
from common.reasons import (
    InputProblem,
    LimitReason,
    LoopReason,
    RobotProblem,
    Source,
    StopProgress,
    StopReason,
    in_fault,
    latched,
    with_detail,
)
from common.rotations import RigidPose
from common.vocabulary import MODES, ControlMode, Status
from daemon.commands.queue import CommandQueue, CommandReply, CommandRequest, Report
from daemon.config.models import Config
from daemon.control.link_controller import LinkController
from daemon.control.robot_model import RobotModel
from daemon.decide.attach import AttachGesture
from daemon.decide.gate import arm_problems, input_cut_reason, input_stop_reason, robot_problem
from daemon.decide.reports import ButtonPresses, ReportInbox
from daemon.decide.supervisor import SafetySupervisor
from daemon.limit.output_limiter import OutputLimits, limit_command, ramp_down
from daemon.limit.stop_profile import time_to_zero_deadline_s
from daemon.report.state_message import (
    KeepOutTally,
    TickSummary,
    attach_message,
    build_state,
    construct,
    vec3,
)
from daemon.sense.input_frame import InputFrame, InputReader
from daemon.sense.pointer import PointerReader
from daemon.stages import Control, Decision, Output, Sensed
from daemon.task.task import FreeTeleoperation, Task, TaskView
from daemon.task.trial import TargetResult, Trial
from protocol.state import StateMessage, TargetMessage

Display = Callable[[StateMessage], None]
log = logging.getLogger("bodylink.pipeline")
_BUTTON_COMMANDS = ("arm", "disarm", "stop", "reattach", "attach", "detach")


def _pose_finite(pose: RigidPose) -> bool:
    """The effector pose a new t0 may start from (an arm, an attach): every number finite."""
    return bool(np.all(np.isfinite(pose.position)) and np.all(np.isfinite(pose.rotation)))


class ControlPipeline:
    """The daemon's per-tick computation, with the safety layer around the control law.

    Args:
        config: the validated configuration.
        model: the arm's kinematic model.
        inputs: the input seam (live sources or a recording).
        robot: the robot adapter that receives the joint velocities.
        task: the exercise around the arm (``daemon.task``); free teleoperation if None.
        commands: the queue operator commands arrive on (a new one if None).
        stop_robot: the best-effort robot stop (bounded in time by the runtime); ``robot.stop``
            if None.
        pointer: the attach gesture's pointer (``control.attach.pointer``); None: the configured one,
            which must not need a gaze source (a gaze pointer is built with its source and handed in).
    """

    def __init__(
        self,
        config: Config,
        model: RobotModel,
        inputs: InputReader,
        robot: RobotAdapter,
        task: Task | None = None,
        commands: CommandQueue | None = None,
        stop_robot: Callable[[], None] | None = None,
        pointer: PointerReader | None = None,
    ) -> None:
        self.config = config
        self.model = model
        self.inputs = inputs
        self.robot = robot
        self.commands = commands if commands is not None else CommandQueue()
        self._stop_robot = stop_robot if stop_robot is not None else robot.stop
        self.task: Task = task if task is not None else FreeTeleoperation()
        self.displays: list[Display] = []
        self.on_target_reached: list[Callable[[TargetResult], None]] = []
        self.on_command: list[Callable[[CommandRequest, CommandReply], None]] = []
        # Every report drained (faults, stops, stalls), with the tick's time: what a recording keeps.
        self.on_reports: list[Callable[[list[Report], float], None]] = []
        self.supervisor = SafetySupervisor()
        self.output_limits = OutputLimits.from_config(config, model)
        self.control_law = LinkController(
            config, self.output_limits.servo_limits, self.output_limits.allowed_space, model
        )
        self._last_t_s: float | None = None
        self._previous_command = np.zeros(model.joint_count)
        self._feedback: JointFeedback | None = None
        self._robot_failed = False
        self.inbox = ReportInbox()  # reports of other threads, applied at the next tick's decide stage
        self._now_s = 0.0
        self._frame: InputFrame | None = None
        self._robot_issue: str | None = None
        self._stalled_this_tick = False
        self.stop_cuts = 0  # stops whose ramp could not reach zero by an input's zero deadline
        self._presses = ButtonPresses()
        self._stop_button = config.safety.buttons.stop is not None
        self._safety_buttons = [(name, getattr(config.safety.buttons, name)) for name in _BUTTON_COMMANDS]
        # The last finite effector position: what the display shows if the kinematics ever fail.
        self._effector_position_shown = np.zeros(3)
        self.tick = 0
        self.display_errors = 0
        self.keep_out_tally = KeepOutTally()
        # The QP servo places keep-out boxes from the body pose, and the body may turn the effector: the
        # body is then an input of every mode (the gate's rules for a stale or lost body apply in
        # joystick mode too).
        body_boxes = config.control.solver == "qp" and bool(config.control.qp.body_boxes)
        self._body_everywhere = body_boxes or config.control.orientation.source == "body"
        self.task_errors = 0
        self.last_state: StateMessage | None = None
        attach = config.control.attach
        self.attached = attach.start_attached
        self.pointer = (
            pointer if pointer is not None else PointerReader(attach.pointer, None, attach.pointer_max_age_s)
        )
        self.gesture = AttachGesture(attach)
        if attach.detach_on_target:
            # One attach per task: a target reached lets go of the link (act stage, after the task).
            self.on_target_reached.append(lambda _reached: self._detach())

    @property
    def mode(self) -> ControlMode:
        return self.control_law.mode

    @property
    def status(self) -> Status:
        return self.supervisor.status

    @property
    def tick_time_s(self) -> float:
        """Daemon time of the tick under way, or of the last one [s]."""
        return self._now_s

    @property
    def trial(self) -> Trial | None:
        """The task's trial under way (or its last one), None when there is none."""
        return self.task.trial

    # TaskControl: what the task may ask, within the tick ------------------------------------
    def set_mode(self, mode: ControlMode) -> str | None:
        if self._frame is None:
            return "no_tick_yet"
        return self._switch_mode(mode, self._frame, self._robot_issue)

    def reattach(self) -> None:
        self.control_law.reattach()

    def set_joystick_gain_m_s(self, gain_m_s: float) -> None:
        self.inputs.set_joystick_gain_m_s(gain_m_s)

    def stop(self, reason: str) -> None:
        if self.supervisor.status == "armed":
            self.supervisor.stop(reason, self._now_s)

    def request_arm(self, origin: str = "local") -> CommandRequest:
        """Ask to arm at the next tick (the reply says whether the checks passed)."""
        return self.commands.submit("arm", None, origin)

    def request_mode(self, mode: ControlMode, origin: str = "local") -> CommandRequest:
        """Switch mode at the next tick (the link re-anchors, the desired point does not jump)."""
        return self.commands.submit("mode", mode, origin)

    def request_reattach(self, origin: str = "local") -> CommandRequest:
        """Re-shape the link at the next tick (a new t0), without moving the desired point."""
        return self.commands.submit("reattach", None, origin)

    def report_fault(self, reason: str, immediate: bool) -> None:
        """Register a fault found outside the step (a dying background task, the watchdog). Safe
        from any thread: it is applied at the start of the next tick."""
        self.inbox.fault(reason, immediate)

    def report_stop(self, reason: str) -> None:
        """Ask for a controlled stop at the start of the next tick, if armed then (the end of a run,
        a shutdown). Safe from any thread."""
        self.inbox.stop(reason)

    def report_stall(self, stall_s: float) -> None:
        """The loop watchdog found no tick for ``stall_s`` [s]. Safe from any thread: the supervisor
        decides at the start of the next tick what it means (:meth:`SafetySupervisor.loop_stalled`),
        and that tick arms no one (its inputs may have been read before the stall)."""
        self.inbox.stall(stall_s)

    def report_stall_end(self, stall_s: float) -> None:
        """The loop ticks again after a reported stall, which lasted ``stall_s`` [s] in all."""
        self.inbox.stall_end(stall_s)

    def step(self, now_s: float) -> StateMessage:
        """Run one control tick at daemon time ``now_s`` [s] and return the state message.

        Five stages, each handed the typed values of the ones before it (``daemon.stages``).
        """
        sensed = self._sense(now_s)
        decision = self._decide(sensed)
        control = self._control(sensed, decision)
        output = self._limit(sensed, decision, control)
        return self._act_and_report(sensed, decision, control, output)

    # 1. Sense: every input once, through its guard; the arm's joints and kinematics --------------
    def _sense(self, now_s: float) -> Sensed:
        dt_s = (
            0.0
            if self._last_t_s is None
            else min(max(now_s - self._last_t_s, 0.0), self.config.loop.max_dt_s)
        )
        self._last_t_s = now_s
        self._now_s = now_s
        frame = self.inputs.read(now_s)
        robot_issue = self._read_feedback(now_s)
        self._frame, self._robot_issue = frame, robot_issue
        feedback = self._feedback
        assert feedback is not None  # _read_feedback keeps the last good reading
        effector_pose, jacobian = self.model.effector_pose_and_jacobian(feedback.positions_rad)
        position = effector_pose.position
        if math.isfinite(position[0]) and math.isfinite(position[1]) and math.isfinite(position[2]):
            self._effector_position_shown = position.copy()
        return Sensed(now_s, dt_s, frame, feedback, robot_issue, effector_pose, jacobian)

    # 2. Decide: faults, reports, commands, buttons and input stops, in the supervisor --------------
    def _decide(self, sensed: Sensed) -> Decision:
        now_s, frame = sensed.now_s, sensed.frame
        status_before = self.supervisor.status
        self._apply_faults(now_s, sensed.robot_issue)
        self._apply_commands(now_s, frame, sensed.robot_issue, sensed.effector_pose_in_world)
        ray = self.pointer.read(now_s, frame.body_pose_in_world)
        may_attach = self.supervisor.status == "armed" and not self.attached
        gesture = self.gesture.update(ray, sensed.effector_pose_in_world.position, now_s, may_attach)
        if gesture.attached_now:
            self._attach(sensed.effector_pose_in_world)
        if self.supervisor.status == "armed":
            stop_reason = input_stop_reason(self.mode, frame, self._body_everywhere)
            if stop_reason is not None:
                self.supervisor.stop(stop_reason, now_s)
        reasons = (
            (*frame.reasons, LoopReason.LOOP_STALLED) if self._stalled_this_tick else tuple(frame.reasons)
        )
        status = self.supervisor.status
        stop_time_left_s = cut_reason = None
        if status == "stopping":
            # Both read the inputs' ages against their deadlines: the ramp's aim and its last resort.
            body, joystick = self.config.inputs.body_age_limits, self.config.inputs.joystick_age_limits
            everywhere = self._body_everywhere
            stop_time_left_s = time_to_zero_deadline_s(self.mode, frame, body, joystick, everywhere)
            cut_reason = input_cut_reason(self.mode, frame, body, joystick, everywhere)
        return Decision(status_before, status, reasons, stop_time_left_s, cut_reason, self.attached, gesture)

    # 3. Control: the paper's law and the servo, while armed ---------------------------------------
    def _control(self, sensed: Sensed, decision: Decision) -> Control:
        if decision.status != "armed":
            held = self.control_law.held_output(self._effector_position_shown, decision.status == "stopping")
            return Control(held, np.zeros(self.model.joint_count), ())
        if not decision.attached:
            # Detached: the arm holds still (the limiter ramps the last command to zero).
            held = self.control_law.held_output(self._effector_position_shown, stopping=False)
            return Control(held, np.zeros(self.model.joint_count), (LimitReason.LINK_DETACHED,))
        reasons: list[str] = []
        link_output, raw = self.control_law.step(
            sensed.frame,
            sensed.effector_pose_in_world,
            sensed.jacobian_in_world,
            sensed.feedback.positions_rad,
            sensed.dt_s,
            reasons,
            self._previous_command,
        )
        if self.control_law.failure is not None:
            # A failed QP solve: its zero command goes through the limiter, and a controlled stop.
            self.supervisor.stop(self.control_law.failure, sensed.now_s)
        return Control(link_output, raw, tuple(reasons))

    # 4. Limit: the output limiter, always, as the last stage before the robot ----------------------
    def _limit(self, sensed: Sensed, decision: Decision, control: Control) -> Output:
        status, dt_s = decision.status, sensed.dt_s
        limited = limit_command(
            control.raw_rad_s,
            self._previous_command,
            dt_s,
            sensed.feedback.positions_rad,
            sensed.jacobian_in_world,
            sensed.effector_pose_in_world.position,
            status != "armed",
            self.output_limits,
            self._jacobian_at,
            decision.stop_time_left_s,
        )
        command = limited.joint_velocities_rad_s
        reasons = limited.reasons
        if limited.non_finite:
            self.supervisor.fault(LimitReason.COMMAND_NON_FINITE, sensed.now_s, immediate=False)
            if LimitReason.STATE_NON_FINITE in limited.reasons:
                # The limiter cannot judge a command without a finite Jacobian and pose: ramp the
                # previous (checked) command down in joint space instead of cutting it.
                command = ramp_down(
                    self._previous_command, dt_s, self.output_limits, decision.stop_time_left_s
                )
        if status in ("disarmed", "fault"):
            command = np.zeros(self.model.joint_count)
        elif status == "stopping":
            cut = decision.cut_reason
            if cut is not None and command.any():
                # The last resort: the ramp could not reach zero by the deadline within its bound.
                self.stop_cuts += 1
                log.warning(
                    "stop cut at the zero deadline (%s) from %.3f rad/s (cut %d)",
                    cut, float(np.abs(command).max()), self.stop_cuts,
                )  # fmt: skip
                command = np.zeros(self.model.joint_count)
                reasons = (*reasons, StopProgress.STOP_CUT)
        return Output(command, tuple(reasons), limited.condition_number)

    # 5. Act and report: the robot, the end of a stop, the task, the state for every display --------
    def _act_and_report(
        self, sensed: Sensed, decision: Decision, control: Control, output: Output
    ) -> StateMessage:
        now_s = sensed.now_s
        command = output.command_rad_s
        if not self._send(command, now_s):
            command = np.zeros(self.model.joint_count)  # nothing reached the robot this tick
        if self.supervisor.status == "stopping" and not command.any():
            self.supervisor.stop_complete(now_s)
        link_output = control.link_output
        stopped = self.supervisor.status in ("disarmed", "fault")
        if decision.status_before in ("armed", "stopping") and stopped:
            self._after_stop()
            link_output = self.control_law.held_output(self._effector_position_shown, stopping=False)

        target = self._update_task(now_s, sensed.effector_pose_in_world.position)
        reasons = [*decision.reasons, *control.reasons, *output.reasons]
        stop_reason = self.supervisor.stop_reason
        if self.supervisor.status != "armed" and stop_reason is not None:
            reasons.append(
                in_fault(stop_reason) if self.supervisor.status == "fault" else latched(stop_reason)
            )
        summary = TickSummary(self.supervisor.status, tuple(reasons), stop_reason, output.condition_number)
        joints = sensed.feedback.positions_rad
        keep_out = self.control_law.keep_out_view(joints, sensed.frame.body_pose_in_world)
        if keep_out is not None and self.control_law.failure is None:  # the QP's own command
            self.keep_out_tally.count(decision.status, output.reasons)
        state = build_state(
            now_s, self.tick, self.mode, summary, sensed.frame, link_output, self._effector_position_shown,
            sensed.feedback.positions_rad, command, target, keep_out, self.keep_out_tally,
            attach_message(self.attached, self.pointer.pointer, decision.gesture),
            self.control_law.orientation_view(),
        )  # fmt: skip
        self.tick += 1
        self.last_state = state
        for display in self.displays:
            try:
                display(state)
            except Exception as error:  # never an exception inside the loop
                # The headset may rely on what it no longer gets: a fault and a controlled stop.
                self.display_errors += 1
                if self.display_errors == 1:
                    log.exception("a display failed; stopping")
                self.report_fault(
                    with_detail(StopReason.DISPLAY_FAILED, type(error).__name__), immediate=False
                )
        return state

    # Robot ----------------------------------------------------------------------------------
    def _read_feedback(self, now_s: float) -> str | None:
        try:
            feedback = self.robot.read_feedback(now_s)
        except Exception as error:  # any adapter failure is a fault, never an exception in the loop
            self._robot_failed = True
            self._ensure_feedback()
            return with_detail(RobotProblem.ROBOT_ERROR, error)
        issue = robot_problem(feedback, now_s, self.config.safety.robot_feedback_timeout_s)
        if issue != RobotProblem.ROBOT_FEEDBACK_NON_FINITE:
            self._feedback = feedback
        self._ensure_feedback()
        return issue

    def _ensure_feedback(self) -> None:
        if self._feedback is None:
            # No good reading yet: the model's start pose stands in for the display only; the
            # fault that comes with this never lets the arm move.
            start = self.model.start_joint_positions_rad
            self._feedback = JointFeedback(start.copy(), np.zeros_like(start), float("-inf"))

    def _send(self, command: np.ndarray, now_s: float) -> bool:
        """Send ``command``; False when nothing reached the robot (a failed adapter is not used)."""
        self._previous_command = command.copy()
        if self._robot_failed:
            return False
        try:
            self.robot.send_joint_velocities(command, now_s)
        except Exception as error:
            self._robot_failed = True
            self._previous_command = np.zeros(self.model.joint_count)
            self.supervisor.fault(with_detail(RobotProblem.ROBOT_ERROR, error), now_s, immediate=True)
            return False
        return True

    def _after_stop(self) -> None:
        """Every stop ends the same way: explicit zero (sent this tick), then the robot's stop."""
        self._stop_robot()
        self._previous_command = np.zeros(self.model.joint_count)
        self.inputs.require_joystick_rest()
        reason = self.supervisor.stop_reason or ""
        if reason.startswith(f"{Source.BODY}_"):
            self.inputs.forget_body()

    def _jacobian_at(self, joint_positions_rad: np.ndarray) -> np.ndarray:
        return self.model.effector_pose_and_jacobian(joint_positions_rad)[1]

    # Safety state -----------------------------------------------------------------------------
    def _apply_faults(self, now_s: float, robot_issue: str | None) -> None:
        reports, self._stalled_this_tick = self.inbox.apply(self.supervisor, now_s)
        if reports:
            for observer in self.on_reports:
                observer(reports, now_s)
        if robot_issue is not None:
            self.supervisor.fault(robot_issue, now_s, immediate=True)

    def _apply_commands(
        self, now_s: float, frame: InputFrame, robot_issue: str | None, effector_pose: RigidPose
    ) -> None:
        requests = self.commands.drain()
        # The safety buttons, then the task's (a session's gain or next button), in that order.
        bindings = [*self._safety_buttons, *self.task.buttons.items()]
        for name in self._presses.new(frame.buttons, bindings):
            requests.append(CommandRequest(name, None, "button"))
        for request in requests:
            reason = self._execute(request, now_s, frame, robot_issue, effector_pose)
            reply = CommandReply(reason is None, self.supervisor.status, reason)
            request.answer(reply)
            for callback in self.on_command:
                callback(request, reply)

    def _execute(
        self,
        request: CommandRequest,
        now_s: float,
        frame: InputFrame,
        robot_issue: str | None,
        effector_pose: RigidPose,
    ) -> str | None:
        supervisor = self.supervisor
        if request.name == "arm":
            was_armed = supervisor.status == "armed"
            problems = arm_problems(self.mode, frame, robot_issue, self._stop_button, self._body_everywhere)
            if not _pose_finite(effector_pose):
                problems.append(RobotProblem.EFFECTOR_POSE_NON_FINITE)
            if self._stalled_this_tick:
                # This tick's inputs and feedback may have been read before the stall ended: the
                # next tick's checks, on fresh readings, decide.
                problems.append(LoopReason.LOOP_STALLED)
            refusal = supervisor.arm(problems, now_s)
            if refusal is None and not was_armed:
                self._anchor(effector_pose)
            return refusal
        if request.name == "disarm":
            if supervisor.status == "fault":
                refusal = supervisor.clear_fault([robot_issue] if robot_issue else [], now_s)
                if refusal is None:
                    # The operator cleared it and the robot answered this tick: command it again.
                    self._robot_failed = False
                return refusal
            supervisor.stop(StopReason.OPERATOR_DISARM, now_s)
            return None
        if request.name == "stop":
            supervisor.stop(with_detail(StopReason.OPERATOR_STOP, request.origin), now_s)
            return None
        if request.name == "reattach":
            self.control_law.reattach()
            return None
        if request.name == "attach":
            return self._attach(effector_pose)
        if request.name == "detach":
            self._detach()
            return None
        if request.name in self.task.commands:
            try:
                return self.task.execute(request.name, request.argument, now_s, self)
            except Exception as error:  # never an exception inside the loop
                self._task_failed(error)
                return with_detail(StopReason.TASK_FAILED, type(error).__name__)
        if request.name != "mode":
            return f"unknown_command:{request.name}"
        return self._switch_mode(request.argument, frame, robot_issue)

    def _switch_mode(self, mode: str | None, frame: InputFrame, robot_issue: str | None) -> str | None:
        if mode not in MODES:
            return f"bad_mode:{mode}"
        if self.supervisor.status == "armed":
            problems = [
                p
                for p in arm_problems(mode, frame, robot_issue, self._stop_button, self._body_everywhere)
                if p != InputProblem.JOYSTICK_NOT_AT_REST
            ]
            if problems:
                return problems[0]
        self.control_law.set_mode(mode)
        return None

    def _attach(self, effector_pose: RigidPose) -> str | None:
        """Attach the link: while armed, a new t0 at the effector (Eq. 2), so the arm does not move by
        itself; disarmed, the next arm anchors it. Attaching an attached link changes nothing."""
        if self.attached:
            return None
        if self.supervisor.status == "armed":
            if not _pose_finite(effector_pose):
                return RobotProblem.EFFECTOR_POSE_NON_FINITE
            self.control_law.anchor(effector_pose)
        self.attached = True
        return None

    def _detach(self) -> None:
        """Detach the link: the arm holds still until the next attach."""
        self.attached = False

    def _anchor(self, effector_pose: RigidPose) -> None:
        """At an arm: the desired pose starts at the effector, orientation held (Eq. 2); no jump."""
        self.control_law.anchor(effector_pose)
        self._previous_command = np.zeros(self.model.joint_count)
        try:
            self.task.on_arm(effector_pose.position.copy(), self._now_s, self)
        except Exception as error:
            self._task_failed(error)

    def _task_failed(self, error: Exception) -> None:
        """A task that raised (a bug, a full disk under its sink): a fault and a controlled stop, as a
        failed display is; logged once."""
        self.task_errors += 1
        if self.task_errors == 1:
            log.exception("the task failed; stopping")
        self.report_fault(with_detail(StopReason.TASK_FAILED, type(error).__name__), immediate=False)

    def _update_task(self, now_s: float, effector_position: np.ndarray) -> TargetMessage | None:
        view = TaskView(now_s, self.tick, self.supervisor.status, effector_position)
        try:
            reached = self.task.update(view, self)
        except Exception as error:
            self._task_failed(error)
            reached = None
        if reached is not None:
            for callback in self.on_target_reached:
                callback(reached)
        trial = self.task.trial
        if trial is None:
            return None
        index, position = trial.current_index, trial.current_target
        if index is None or position is None:
            return None
        return construct(
            TargetMessage, index=index, position_in_world=vec3(position), radius=trial.tolerance_m
        )
