"""Builds a running daemon from the config: adapters, pipeline, Zenoh output, and the loop.

Every resource is opened inside one ``ExitStack`` so that whatever fails, everything opened so far
is closed again; the robot adapter is told to stop on every exit path (normal end, exception,
cancellation) before it is closed.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import numpy as np

from adapters import registry
from adapters.base import AdapterError, RobotDescription
from daemon.clock import Clock
from daemon.config.models import Config
from daemon.fusion.input_frame import LiveInputs
from daemon.loop import LoopStats, run_fixed_rate
from daemon.output.state_publisher import StatePublisher
from daemon.output.zenoh_session import ZenohError, open_session
from daemon.pipeline import ControlPipeline, Display
from daemon.servo.robot_model import RobotModel
from daemon.task.targets import trial_targets
from daemon.task.trial import Trial
from protocol.keys import Keys


class StartupError(RuntimeError):
    """One or more adapters could not start; ``problems`` has one line per slot."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("cannot start:\n" + "\n".join(f"  - {problem}" for problem in problems))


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
    """

    def __init__(self, config: Config, clock: Clock) -> None:
        self.config = config
        self.clock = clock
        self.keys = Keys(config.zenoh.prefix)
        self.stats = LoopStats()
        self._stack = contextlib.ExitStack()
        self._zenoh: Any = None
        self._observers: list[Display] = []
        self._stop_requested = False
        self.model = RobotModel(config.robot.model)
        self.publisher: StatePublisher | None = None
        try:
            self._build()
        except BaseException:
            self._stack.close()
            raise

    def _session(self) -> Any:
        if self._zenoh is None:
            self._zenoh = open_session(self.config.zenoh)
            self._stack.callback(self._zenoh.close)
        return self._zenoh

    def _build(self) -> None:
        config = self.config
        context = registry.AdapterContext(
            now_s=self.clock.now,
            key_prefix=config.zenoh.prefix,
            zenoh_session=self._session if config.zenoh.enabled else None,
            robot=robot_description(config, self.model),
            config=config,
            observe_state=self._observers.append,
        )
        # Every slot is tried even when an earlier one failed, so that one start names every missing
        # piece (vendor library, device, server) instead of one per attempt.
        slots = (
            ("body", config.inputs.body),
            ("joystick", config.inputs.joystick),
            ("robot", config.robot.adapter),
        )
        opened: dict[str, Any] = {}
        problems: list[str] = []
        for slot, slot_config in slots:
            try:
                adapter = registry.create(slot, slot_config, context)
                adapter.open()
            except (AdapterError, ZenohError, OSError) as error:
                problems.append(f"{slot} ({slot_config.kind}): {error}")
                continue
            self._stack.callback(adapter.close)
            if slot == "robot":
                # Registered after close, so it runs first: the arm is stopped before it is let go.
                self._stack.callback(adapter.stop)
            opened[slot] = adapter
        if problems:
            raise StartupError(problems)
        body, joystick, robot = opened["body"], opened["joystick"], opened["robot"]
        self.robot = robot
        inputs = LiveInputs(
            body,
            joystick,
            config.inputs.joystick_mapping,
            config.inputs.body_timeout_s,
            config.inputs.joystick_timeout_s,
        )
        self.pipeline = ControlPipeline(
            config, self.model, inputs, robot, self._make_trial if config.task.enabled else None
        )
        if config.zenoh.enabled:
            self.publisher = StatePublisher(self._session(), self.keys, config.zenoh.state_rate_hz)
            self._stack.callback(self.publisher.close)
            self.pipeline.displays.append(self.publisher.show)
        # Adapters that watch the display (the simulated operator) registered while being created.
        self.pipeline.displays.extend(self._observers)

    def _make_trial(self, center_in_world: np.ndarray) -> Trial:
        """The paper's trial around the effector's position at t0."""
        task = self.config.task
        targets = trial_targets(center_in_world, task.sphere_radius_m, task.sphere_targets)
        return Trial(targets, task.tolerance_m, task.dwell_s)

    def request_stop(self) -> None:
        """Ask the loop to end after the current tick (signal handlers call this)."""
        self._stop_requested = True

    async def run(
        self,
        duration_s: float | None = None,
        until_trial_done: bool = False,
        on_tick: Callable[[float], None] | None = None,
    ) -> LoopStats:
        """Run the loop until stopped, ``duration_s`` has passed, or (optionally) the trial is done."""
        start_s = self.clock.now()

        def should_stop() -> bool:
            if self._stop_requested:
                return True
            if duration_s is not None and self.clock.now() - start_s >= duration_s:
                return True
            trial = self.pipeline.trial
            return until_trial_done and trial is not None and trial.done

        def step(now_s: float) -> None:
            self.pipeline.step(now_s)
            if on_tick is not None:
                on_tick(now_s)

        try:
            return await run_fixed_rate(self.clock, self.config.loop.rate_hz, step, should_stop, self.stats)
        finally:
            self.robot.stop()

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> Daemon:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
