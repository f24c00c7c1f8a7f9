"""One control step, with no timing inside: inputs -> safety -> virtual link -> servo -> limiter -> robot.

:meth:`ControlPipeline.step` is what the fixed-rate loop calls every tick and what tests and replay
call directly with their own times. Data flow of a tick:

1. read every input once, through its guard (``daemon.fusion``, ``daemon.sense.input_guard``);
2. read the arm's joints (a fault, stale or non-finite feedback is a fault of the daemon) and compute
   the effector pose and Jacobian (``daemon.control.robot_model``);
3. apply faults, operator commands and button presses to the state machine (``daemon.safety``);
4. while armed: advance the virtual link (``daemon.link``, the paper's Eqs. 2-6), clamp the desired
   point to the allowed space, and run the resolved-rate servo (``daemon.servo``);
5. limit the command, always, as the last stage (``daemon.limit.output_limiter``): speed,
   acceleration, joint limits, singularity, workspace; a controlled stop is its ramp to zero, aimed
   at an input's zero deadline when one is near (``daemon.limit.stop_profile``);
6. send it to the robot adapter; a finished stop ends with explicit zero speeds and ``stop()``;
7. update the task (``daemon.task``: the trial, or a study session) and hand the state message to
   every display (Zenoh, recorder, participant).

Everything a tick reads from outside comes through four doors, each observable, so that a recording
holds all of it and a replay can stand in for it: the input seam (``inputs``), the robot adapter,
the command queue, and the reports of other threads (faults, stalls, stops), drained at the start of
the tick (:attr:`ControlPipeline.on_reports`).
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable

import numpy as np

from adapters.base import JointFeedback, RobotAdapter
from common.rotations import RigidPose
from common.vocabulary import MODES, ControlMode, Status
from daemon.commands.queue import CommandQueue, CommandReply, CommandRequest, Report
from daemon.config.models import Config
from daemon.control.link_controller import LinkController
from daemon.control.robot_model import RobotModel
from daemon.decide.gate import arm_problems, input_cut_reason, input_stop_reason, robot_problem
from daemon.decide.supervisor import SafetySupervisor
from daemon.limit.output_limiter import OutputLimits, limit_command, ramp_down
from daemon.limit.stop_profile import time_to_zero_deadline_s
from daemon.report.state_message import TickSummary, build_state, vec3
from daemon.sense.input_frame import InputFrame, InputReader
from daemon.task.task import FreeTeleoperation, Task, TaskView
from daemon.task.trial import TargetResult, Trial
from protocol.state import StateMessage, TargetMessage

Display = Callable[[StateMessage], None]
log = logging.getLogger("bodylink.pipeline")
_BUTTON_COMMANDS = ("arm", "disarm", "stop", "reattach")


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
            config, self.output_limits.servo_limits, self.output_limits.allowed_space
        )
        self._last_t_s: float | None = None
        self._previous_command = np.zeros(model.joint_count)
        self._feedback: JointFeedback | None = None
        self._robot_failed = False
        self._reports: deque[Report] = deque()
        self._now_s = 0.0
        self._frame: InputFrame | None = None
        self._robot_issue: str | None = None
        self._stalled_this_tick = False
        self.stop_cuts = 0  # stops whose ramp could not reach zero by an input's zero deadline
        self._buttons_before: tuple[bool, ...] = ()
        self._stop_button = config.safety.buttons.stop is not None
        # The last finite effector position: what the display shows if the kinematics ever fail.
        self._effector_position_shown = np.zeros(3)
        self.tick = 0
        self.display_errors = 0
        self.task_errors = 0
        self.last_state: StateMessage | None = None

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
        self._reports.append(("fault", reason, immediate, 0.0))

    def report_stop(self, reason: str) -> None:
        """Ask for a controlled stop at the start of the next tick, if armed then (the end of a run,
        a shutdown). Safe from any thread."""
        self._reports.append(("stop", reason, False, 0.0))

    def report_stall(self, stall_s: float) -> None:
        """The loop watchdog found no tick for ``stall_s`` [s]. Safe from any thread: the supervisor
        decides at the start of the next tick what it means (:meth:`SafetySupervisor.loop_stalled`),
        and that tick arms no one (its inputs may have been read before the stall)."""
        self._reports.append(("stall", "", False, stall_s))

    def report_stall_end(self, stall_s: float) -> None:
        """The loop ticks again after a reported stall, which lasted ``stall_s`` [s] in all."""
        self._reports.append(("stall_end", "", False, stall_s))

    def step(self, now_s: float) -> StateMessage:
        """Run one control tick at daemon time ``now_s`` [s] and return the state message."""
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
        assert self._feedback is not None  # _read_feedback keeps the last good reading
        joint_positions = self._feedback.positions_rad
        effector_pose, jacobian = self.model.effector_pose_and_jacobian(joint_positions)
        if np.all(np.isfinite(effector_pose.position)):
            self._effector_position_shown = effector_pose.position.copy()
        status_before = self.supervisor.status

        self._apply_faults(now_s, robot_issue)
        self._apply_commands(now_s, frame, robot_issue, effector_pose)
        if self.supervisor.status == "armed":
            stop_reason = input_stop_reason(self.mode, frame)
            if stop_reason is not None:
                self.supervisor.stop(stop_reason, now_s)

        reasons = list(frame.reasons)
        if self._stalled_this_tick:
            reasons.append("loop_stalled")
        raw = np.zeros(self.model.joint_count)
        if self.supervisor.status == "armed":
            link_output, raw = self.control_law.step(
                frame, effector_pose, jacobian, joint_positions, dt_s, reasons
            )
        else:
            link_output = self.control_law.held_output(
                self._effector_position_shown, self.supervisor.status == "stopping"
            )

        status = self.supervisor.status
        inputs = self.config.inputs
        stop_time_left_s = (
            time_to_zero_deadline_s(self.mode, frame, inputs.body_age_limits, inputs.joystick_age_limits)
            if status == "stopping"
            else None
        )
        limited = limit_command(
            raw,
            self._previous_command,
            dt_s,
            joint_positions,
            jacobian,
            effector_pose.position,
            status != "armed",
            self.output_limits,
            self._jacobian_at,
            stop_time_left_s,
        )
        command = limited.joint_velocities_rad_s
        reasons.extend(limited.reasons)
        if limited.non_finite:
            self.supervisor.fault("command_non_finite", now_s, immediate=False)
            if "state_non_finite" in limited.reasons:
                # The limiter cannot judge a command without a finite Jacobian and pose: ramp the
                # previous (checked) command down in joint space instead of cutting it.
                command = ramp_down(self._previous_command, dt_s, self.output_limits, stop_time_left_s)
        if status in ("disarmed", "fault"):
            command = np.zeros(self.model.joint_count)
        elif status == "stopping":
            cut = input_cut_reason(self.mode, frame, inputs.body_age_limits, inputs.joystick_age_limits)
            if cut is not None and np.any(command):
                # The last resort: the ramp could not reach zero by the deadline within its bound.
                self.stop_cuts += 1
                log.warning(
                    "stop cut at the zero deadline (%s) from %.3f rad/s (cut %d)",
                    cut, float(np.abs(command).max()), self.stop_cuts,
                )  # fmt: skip
                command = np.zeros(self.model.joint_count)
                reasons.append("stop_cut")
        if not self._send(command, now_s):
            command = np.zeros(self.model.joint_count)  # nothing reached the robot this tick
        if self.supervisor.status == "stopping" and not np.any(command):
            self.supervisor.stop_complete(now_s)
        if status_before in ("armed", "stopping") and self.supervisor.status in ("disarmed", "fault"):
            self._after_stop()
            link_output = self.control_law.held_output(self._effector_position_shown, stopping=False)

        target = self._update_task(now_s, effector_pose.position)
        stop_reason = self.supervisor.stop_reason
        if self.supervisor.status != "armed" and stop_reason is not None:
            reasons.append(f"{'fault' if self.supervisor.status == 'fault' else 'latched'}:{stop_reason}")
        summary = TickSummary(self.supervisor.status, tuple(reasons), stop_reason, limited.condition_number)
        state = build_state(
            now_s, self.tick, self.mode, summary, frame, link_output, self._effector_position_shown,
            joint_positions, command, target,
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
                self.report_fault(f"display_failed:{type(error).__name__}", immediate=False)
        return state

    # Robot ----------------------------------------------------------------------------------
    def _read_feedback(self, now_s: float) -> str | None:
        try:
            feedback = self.robot.read_feedback(now_s)
        except Exception as error:  # any adapter failure is a fault, never an exception in the loop
            self._robot_failed = True
            self._ensure_feedback()
            return f"robot_error:{error}"
        issue = robot_problem(feedback, now_s, self.config.safety.robot_feedback_timeout_s)
        if issue != "robot_feedback_non_finite":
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
            self.supervisor.fault(f"robot_error:{error}", now_s, immediate=True)
            return False
        return True

    def _after_stop(self) -> None:
        """Every stop ends the same way: explicit zero (sent this tick), then the robot's stop."""
        self._stop_robot()
        self._previous_command = np.zeros(self.model.joint_count)
        self.inputs.require_joystick_rest()
        reason = self.supervisor.stop_reason or ""
        if reason.startswith("body_"):
            self.inputs.forget_body()

    def _jacobian_at(self, joint_positions_rad: np.ndarray) -> np.ndarray:
        return self.model.effector_pose_and_jacobian(joint_positions_rad)[1]

    # Safety state -----------------------------------------------------------------------------
    def _apply_faults(self, now_s: float, robot_issue: str | None) -> None:
        self._stalled_this_tick = False
        reports: list[Report] = []
        while self._reports:
            reports.append(self._reports.popleft())
        # Stalls first, then their ends, then faults and stops, each in arrival order (as the three
        # queues this replaced did): a stall that ended in the tick it was found still counts.
        for kind, _, _, stall_s in reports:
            if kind == "stall":
                self.supervisor.loop_stalled(stall_s, now_s)
                self._stalled_this_tick = True
        for kind, _, _, stall_s in reports:
            if kind == "stall_end":
                self.supervisor.stall_ended(stall_s)
        for kind, reason, immediate, _ in reports:
            if kind == "fault":
                self.supervisor.fault(reason, now_s, immediate)
            elif kind == "stop" and self.supervisor.status == "armed":
                self.supervisor.stop(reason, now_s)
        if reports:
            for observer in self.on_reports:
                observer(reports, now_s)
        if robot_issue is not None:
            self.supervisor.fault(robot_issue, now_s, immediate=True)

    def _apply_commands(
        self, now_s: float, frame: InputFrame, robot_issue: str | None, effector_pose: RigidPose
    ) -> None:
        requests = self.commands.drain()
        pressed = frame.buttons
        buttons = self.config.safety.buttons
        # The safety buttons, then the task's (a session's gain or next button), in that order.
        bound = [(name, getattr(buttons, name)) for name in _BUTTON_COMMANDS]
        for name, index in [*bound, *self.task.buttons.items()]:
            if index is None or index >= len(pressed) or not pressed[index]:
                continue
            if index < len(self._buttons_before) and self._buttons_before[index]:
                continue  # held, not a new press
            requests.append(CommandRequest(name, None, "button"))
        self._buttons_before = pressed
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
            problems = arm_problems(self.mode, frame, robot_issue, self._stop_button)
            pose_finite = np.all(np.isfinite(effector_pose.position)) and np.all(
                np.isfinite(effector_pose.rotation)
            )
            if not pose_finite:
                problems.append("effector_pose_non_finite")
            if self._stalled_this_tick:
                # This tick's inputs and feedback may have been read before the stall ended: the
                # next tick's checks, on fresh readings, decide.
                problems.append("loop_stalled")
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
            supervisor.stop("operator_disarm", now_s)
            return None
        if request.name == "stop":
            supervisor.stop(f"operator_stop:{request.origin}", now_s)
            return None
        if request.name == "reattach":
            self.control_law.reattach()
            return None
        if request.name in self.task.commands:
            try:
                return self.task.execute(request.name, request.argument, now_s, self)
            except Exception as error:  # never an exception inside the loop
                self._task_failed(error)
                return f"task_failed:{type(error).__name__}"
        if request.name != "mode":
            return f"unknown_command:{request.name}"
        return self._switch_mode(request.argument, frame, robot_issue)

    def _switch_mode(self, mode: str | None, frame: InputFrame, robot_issue: str | None) -> str | None:
        if mode not in MODES:
            return f"bad_mode:{mode}"
        if self.supervisor.status == "armed":
            problems = [
                p
                for p in arm_problems(mode, frame, robot_issue, self._stop_button)
                if p != "joystick_not_at_rest"
            ]
            if problems:
                return problems[0]
        self.control_law.set_mode(mode)
        return None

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
        self.report_fault(f"task_failed:{type(error).__name__}", immediate=False)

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
        return TargetMessage.model_construct(
            index=index, position_in_world=vec3(position), radius=trial.tolerance_m
        )
