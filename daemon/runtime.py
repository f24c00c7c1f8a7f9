"""Builds a running daemon from the config: adapters, pipeline, safety guards, Zenoh, and the loop.

Every resource is opened inside one ``ExitStack`` so that whatever fails, everything opened so far
is closed again; the robot adapter is told to stop on every exit path (normal end, exception,
cancellation, signal) before it is closed, and once right after it is opened, so a restarted
daemon never inherits a motion. The daemon always starts disarmed.

Around the loop (real-time clock only): an independent watchdog thread that stops the robot
directly when the loop has not ticked for ``safety.watchdog_timeout_s`` (a fault if the arm was armed
or stopping; a stall counted, logged and recorded if it was still), and systemd's watchdog, pinged
from the loop. Background failures (a device thread dying) become faults.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from adapters import registry
from adapters.base import AdapterError, RobotDescription
from common.errors import BodylinkError
from common.reasons import StopReason
from daemon.act.bounded_call import call_with_timeout
from daemon.clock import Clock
from daemon.commands.queue import CommandQueue, CommandReply, CommandRequest
from daemon.config.models import Config
from daemon.control.robot_model import RobotModel
from daemon.decide.background_faults import BackgroundFaults
from daemon.decide.watchdog import LoopWatchdog
from daemon.loop import LoopStats, run_fixed_rate
from daemon.pipeline import ControlPipeline, Display
from daemon.record import Recorder, RecordingOpenError
from daemon.record.channels import RUN_TOPIC
from daemon.record.run_info import run_message
from daemon.record.taps import TappedRobot, TickTape, tapped_body, tapped_gaze, tapped_joystick
from daemon.report.state_publisher import StatePublisher
from daemon.report.systemd import SystemdNotifier
from daemon.report.zenoh_session import ZenohError, open_session
from daemon.sense.input_frame import LiveInputs
from daemon.sense.pointer import PointerReader
from daemon.task.task import EventSink, FreeTeleoperation, SingleTrial, Task
from protocol.keys import Keys
from protocol.state import StateMessage

log = logging.getLogger("bodylink.daemon")

SHUTDOWN_STOP_LIMIT_S = 1.0  # a controlled stop at shutdown that takes longer is cut (then Stop())
ROBOT_CLOSE_LIMIT_S = 2.0  # longest wait for the robot adapter to close (inside TimeoutStopSec=5s)


class StartupError(BodylinkError, RuntimeError):
    """One or more adapters could not start; ``problems`` has one line per slot."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__(
            "cannot start:\n" + "\n".join(f"  - {problem}" for problem in problems), problems=problems
        )


def robot_description(config: Config, model: RobotModel) -> RobotDescription:
    """The model data a robot adapter needs, with the configured start pose if any."""
    start = model.start_joint_positions_rad
    if config.robot.start_joint_positions_deg is not None:
        if len(config.robot.start_joint_positions_deg) != model.joint_count:
            raise ValueError(
                f"robot.start_joint_positions_deg has {len(config.robot.start_joint_positions_deg)} values; "
                f"{model.name} has {model.joint_count} joints"
            )
        start = np.deg2rad(np.array(config.robot.start_joint_positions_deg))
    return RobotDescription(
        model.name, model.lower_limits_rad, model.upper_limits_rad, model.velocity_limits_rad_s, start
    )


class Daemon:
    """The assembled daemon. Use as a context manager; :meth:`run` drives the loop.

    Args:
        config: the validated configuration.
        clock: the time source.
        notifier: systemd notification (from the environment if None; a no-op outside systemd).
        task: the exercise around the arm (a study session, ...); if None, the configured one:
            the paper's trial once (``task.enabled``) or free teleoperation.
        task_factory: builds the task from the daemon's event sink (its events then go to the
            recording); instead of ``task``.
        create_adapter: builds the adapter of one slot (``registry.create``; a replay passes its own).
    """

    def __init__(
        self,
        config: Config,
        clock: Clock,
        notifier: SystemdNotifier | None = None,
        task: Task | None = None,
        task_factory: Callable[[EventSink], Task] | None = None,
        create_adapter: Callable[[str, Any, registry.AdapterContext], Any] = registry.create,
    ) -> None:
        self.config = config
        self.clock = clock
        self.keys = Keys(config.zenoh.prefix)
        self.stats = LoopStats()
        self.commands = CommandQueue()
        self.notifier = notifier if notifier is not None else SystemdNotifier.from_environment()
        self.background = BackgroundFaults()
        self._stack = contextlib.ExitStack()
        self._zenoh: Any = None
        self._observers: list[Display] = []
        self._shutdown_requests = 0
        self._shutdown_started_s: float | None = None
        self._immediate_tick_done = False
        self.model = RobotModel.from_config(config.robot)
        self.publisher: StatePublisher | None = None
        self.display_publisher: StatePublisher | None = None
        self.recorder: Recorder | None = None
        self._transitions_seen = 0
        self._stalls_ended_seen = 0
        self._task = task
        self._task_factory = task_factory
        self._create_adapter = create_adapter
        self.tape: TickTape | None = None
        self._mode_seen: str = config.control.mode
        try:
            self._build()
        except BaseException:
            self._stack.close()
            raise

    def zenoh_session(self) -> Any:
        """The daemon's Zenoh session (one per process, opened on first use), for whatever else
        the run publishes (a study session's messages); ``zenoh.enabled`` must be true."""
        if self._zenoh is None:
            self._zenoh = open_session(self.config.zenoh)
            self._stack.callback(self._zenoh.close)
        return self._zenoh

    def _build(self) -> None:
        config = self.config
        self.adapter_context = context = registry.AdapterContext(
            now_s=self.clock.now,
            key_prefix=config.zenoh.prefix,
            zenoh_session=self.zenoh_session if config.zenoh.enabled else None,
            robot=robot_description(config, self.model),
            config=config,
            observe_state=self._observers.append,
            submit_command=self.commands.submit,
        )
        # Every slot is tried even when an earlier one failed, so that one start names every missing
        # piece (vendor library, device, server) instead of one per attempt.
        slots: tuple[tuple[str, Any], ...] = (
            ("body", config.inputs.body),
            ("joystick", config.inputs.joystick),
            ("robot", config.robot.adapter),
        )
        if config.inputs.gaze.kind != "none":
            slots = (*slots, ("gaze", config.inputs.gaze))
        opened: dict[str, Any] = {}
        problems: list[str] = []
        for slot, slot_config in slots:
            try:
                adapter = self._create_adapter(slot, slot_config, context)
                adapter.open()
            except (AdapterError, ZenohError, OSError) as error:
                problems.append(f"{slot} ({slot_config.kind}): {error}")
                continue
            if slot == "robot":
                self.robot = adapter  # before the callbacks below, which stop it through self.robot
                # Closing a robot adapter talks to the arm (a Kortex session ends with zero and Stop()):
                # bounded like every stop, so a dead link cannot hang the shutdown past systemd's limit.
                self._stack.callback(self._bounded, adapter.close, "robot.close", ROBOT_CLOSE_LIMIT_S)
            else:
                self._stack.callback(adapter.close)
            if slot == "robot":
                # Registered after close, so it runs first: the arm is stopped before it is let go.
                self._stack.callback(self._stop_robot_bounded)
            opened[slot] = adapter
        if problems:
            raise StartupError(problems)
        body, joystick, robot = opened["body"], opened["joystick"], opened["robot"]
        self.robot = robot
        # A restart never resumes a motion: whatever the arm was doing before we came up, stop it.
        self._stop_robot_bounded()
        self._open_recorder()
        if self.recorder is not None:
            # Every value the tick reads from the adapters goes to the recording, as it was read.
            self.tape = TickTape(self.recorder)
            body, joystick = tapped_body(body, self.tape), tapped_joystick(joystick, self.tape)
            if "gaze" in opened:
                opened["gaze"] = tapped_gaze(opened["gaze"], self.tape)
            robot = TappedRobot(robot, self.tape, self.clock.now)
            self.robot = robot  # every stop, the watchdog's too, goes through the tap
        inputs = LiveInputs(
            body,
            joystick,
            config.inputs.joystick_mapping,
            config.inputs.body_age_limits,
            config.inputs.joystick_age_limits,
            config.safety,
            config.control.orientation.rotations_gain_rad_s,
        )
        task = self._task
        if task is None and self._task_factory is not None:
            task = self._task_factory(self._task_event)
        if task is None:
            task = SingleTrial(config.task, self._task_event) if config.task.enabled else FreeTeleoperation()
        self.pipeline = ControlPipeline(
            config,
            self.model,
            inputs,
            robot,
            task,
            commands=self.commands,
            stop_robot=self._stop_robot_bounded,
            pointer=PointerReader(
                config.control.attach.pointer, opened.get("gaze"), config.control.attach.pointer_max_age_s
            ),
        )
        if config.zenoh.enabled:
            self.publisher = StatePublisher(self.zenoh_session(), self.keys, config.zenoh.state_rate_hz)
            self._stack.callback(self.publisher.close)
            self.pipeline.displays.append(self.publisher.show)
            if config.zenoh.display_rate_hz is not None:
                self.display_publisher = StatePublisher(
                    self.zenoh_session(), self.keys, config.zenoh.display_rate_hz, self.keys.state_display
                )
                self._stack.callback(self.display_publisher.close)
                self.pipeline.displays.append(self.display_publisher.show)
            from daemon.commands.zenoh_server import CommandServer

            server = CommandServer(self.zenoh_session(), self.keys, self.commands)
            self._stack.callback(server.close)
        if self.recorder is not None and self.tape is not None:
            recorder, tape = self.recorder, self.tape
            assert context.robot is not None  # the robot's description, built above for the adapters
            opened_s = self.clock.now()
            info = run_message(
                config, self.model, context.robot.start_joint_positions_rad, task.describe(), opened_s,
                self.clock.realtime,
            )  # fmt: skip
            recorder.write(tape.channel(RUN_TOPIC), info.model_dump_json().encode(), opened_s)
            recorder.flush()

            def record(state: StateMessage) -> None:
                tape.write_tick(state)
                recorder.write_state(state, state.t)

            self.pipeline.displays.append(record)
            self.pipeline.on_command.append(tape.note_command)
            self.pipeline.on_reports.append(tape.note_reports)
        self.pipeline.on_command.append(self._command_done)
        # Adapters that watch the display (the simulated operator) registered while being created.
        self.pipeline.displays.extend(self._observers)

    def _open_recorder(self) -> None:
        path = self.config.record.path
        if path is None:
            return
        path = path.replace("{start}", time.strftime("%Y%m%d-%H%M%S", time.gmtime()))
        try:
            self.recorder = Recorder(path, self.config.record.flush_interval_s, self.clock.now)
        except RecordingOpenError as error:
            raise StartupError([f"record: {error}"]) from error
        self._stack.callback(self.recorder.close)

    def _command_done(self, request: CommandRequest, reply: CommandReply) -> None:
        verdict = "accepted" if reply.accepted else f"refused: {reply.reason}"
        detail = f"{request.name}{'' if request.argument is None else ' ' + request.argument}"
        log.info("command %s from %s: %s (status %s)", detail, request.origin, verdict, reply.status)
        if self.recorder is not None:
            event = f"{detail} from {request.origin}: {verdict}"
            self.recorder.write_event("command", event, self.pipeline.tick_time_s)

    def _record_transitions(self) -> None:
        """Status changes (with the reason of every stop) go to the recording, flushed at once."""
        supervisor = self.pipeline.supervisor
        count = min(supervisor.transition_count - self._transitions_seen, len(supervisor.transitions))
        self._transitions_seen = supervisor.transition_count
        new = supervisor.transitions[-count:] if count > 0 else []
        if new:
            last = new[-1]
            self.notifier.status(f"{last.after} ({last.reason})")  # what `systemctl status` shows
        if self.recorder is None:
            return
        for transition in new:
            detail = f"{transition.before} -> {transition.after}: {transition.reason}"
            self.recorder.write_event("status", detail, transition.t_s, flush_now=transition.after != "armed")

    def _record_stalls(self) -> None:
        """Every stall that is over goes to the recording as an event (a fault also as a status)."""
        supervisor = self.pipeline.supervisor
        if supervisor.stalls_ended == self._stalls_ended_seen:
            return
        self._stalls_ended_seen = supervisor.stalls_ended
        if self.recorder is not None:
            detail = (
                f"{supervisor.stalls} loop stalls, {supervisor.still_stalls} while still (no fault), "
                f"the longest of those {supervisor.longest_still_stall_s:.3f} s"
            )
            self.recorder.write_event("stall", detail, self.pipeline.tick_time_s, flush_now=True)

    def _stop_robot_bounded(self) -> None:
        """Best-effort robot stop that never blocks the caller longer than the configured bound."""
        self._bounded(self.robot.stop, "robot.stop", self.config.safety.stop_call_timeout_s)

    @staticmethod
    def _bounded(call: Callable[[], object], name: str, limit_s: float) -> None:
        outcome = call_with_timeout(call, limit_s, name)
        if not outcome.finished:
            log.error("%s() did not return within %.2f s", name, limit_s)
        elif outcome.error is not None:
            log.error("%s() failed: %s", name, outcome.error)

    def _task_event(self, kind: str, detail: str, t_s: float) -> None:
        if self.recorder is not None:
            self.recorder.write_event(kind, detail, t_s)

    def request_stop(self, origin: str = "request") -> None:
        """A shutdown request (SIGTERM, SIGINT): the first gives a controlled stop, then the loop
        ends; a second one stops the robot at once and ends the loop after the current tick."""
        self._shutdown_requests += 1
        if self._shutdown_requests == 1:
            log.warning("shutdown requested (%s): controlled stop", origin)
            self.notifier.stopping()
        else:
            log.warning("second shutdown request (%s): immediate stop", origin)
            self._stop_robot_bounded()

    def _watchdog_expired(self, stall_s: float) -> None:
        """Runs on the watchdog thread: the loop is stuck. The robot is stopped from here, directly,
        whatever the status: the thread cannot tell race-free what the blocked loop sent last (an arm
        may have been accepted in the very tick that blocks), and ``Stop()`` to a still arm is harmless.
        Whether the stall is a fault is the supervisor's decision, at the tick that ends the stall."""
        # Reported first, so that a loop coming back during a slow stop() already sees the stall.
        self.pipeline.report_stall(stall_s)
        self._stop_robot_bounded()

    def _shutdown_done(self, now_s: float) -> bool:
        if self._shutdown_requests == 0:
            return False
        if self._shutdown_requests > 1:
            # One more tick applies the immediate stop (zero sent, state published and recorded).
            return self._immediate_tick_done
        if self._shutdown_started_s is None:
            self._shutdown_started_s = now_s
        if self.pipeline.status in ("disarmed", "fault"):
            return True
        return now_s - self._shutdown_started_s > SHUTDOWN_STOP_LIMIT_S

    def tick(self, now_s: float) -> None:
        """One control tick at daemon time ``now_s`` [s] and its records (status changes, stalls).
        :meth:`run` calls it on the loop's grid, with the run's own reports queued before it; a
        replay calls it at the recorded times, with the recorded reports and commands."""
        self.pipeline.step(now_s)
        self._record_transitions()
        self._record_stalls()
        mode = self.pipeline.mode
        if mode != self._mode_seen:
            if self.recorder is not None:
                self.recorder.write_event("mode", f"{self._mode_seen} -> {mode}", now_s)
            self._mode_seen = mode

    async def run(
        self,
        duration_s: float | None = None,
        until_trial_done: bool = False,
        on_tick: Callable[[float], None] | None = None,
    ) -> LoopStats:
        """Run the loop until shut down, ``duration_s`` has passed, or (optionally) the trial is done.

        The end of a run is always a stop: a controlled one when the arm is moving, then zero
        speeds and the robot's stop.
        """
        start_s = self.clock.now()
        pipeline = self.pipeline
        ending_since_s: list[float] = []

        def should_stop() -> bool:
            now_s = self.clock.now()
            if self._shutdown_done(now_s):
                return True
            if not ending_since_s and (
                (duration_s is not None and now_s - start_s >= duration_s)
                or (until_trial_done and pipeline.task.done)
            ):
                ending_since_s.append(now_s)
            if not ending_since_s:
                return False
            stopped = pipeline.status in ("disarmed", "fault")
            return stopped or now_s - ending_since_s[0] > SHUTDOWN_STOP_LIMIT_S

        def step(now_s: float) -> None:
            for fault in self.background.take():
                pipeline.report_fault(fault.fault, immediate=False)
            if (self._shutdown_requests or ending_since_s) and pipeline.status == "armed":
                pipeline.report_stop(StopReason.SHUTDOWN if self._shutdown_requests else StopReason.RUN_ENDED)
            if self._shutdown_requests > 1:
                if pipeline.status in ("armed", "stopping"):
                    pipeline.report_fault(StopReason.SHUTDOWN_IMMEDIATE, immediate=True)
                self._immediate_tick_done = True
            self.tick(now_s)
            stall_s = watchdog.kick()
            if stall_s is not None:
                pipeline.report_stall_end(stall_s)  # the supervisor hears it next tick
            self.notifier.watchdog(now_s)
            if on_tick is not None:
                on_tick(now_s)

        # What is built by now (the model, the adapters, the config, every module) lives as long as the
        # run: frozen out of the garbage collector, a full collection scans only what the loop makes.
        # Unfrozen, one took about 30 ms here for a loopback daemon's 55 000 objects: six ticks at
        # 200 Hz, and a stall the watchdog stops on. No collection first: in a process with many more
        # objects (a test run) it would delay the first tick by as much; what garbage is frozen with
        # the rest is collected after the run, when it is unfrozen.
        gc.freeze()
        watchdog = LoopWatchdog(self.config.safety.watchdog_timeout_s, self._watchdog_expired)
        self.background.install_thread_hook()
        if self.clock.realtime:
            watchdog.start()
        self.notifier.ready()
        try:
            return await run_fixed_rate(self.clock, self.config.loop.rate_hz, step, should_stop, self.stats)
        finally:
            gc.unfreeze()
            watchdog.stop()
            self.background.uninstall()
            self._stop_robot_bounded()

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> Daemon:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
