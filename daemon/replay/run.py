"""Replay: a recording's inputs through the same tick code, on the simulated clock.

The replayed daemon is the real one (``daemon.runtime.Daemon``), built with fake adapters that hand
each tick what the recorded tick read (``daemon.replay.sources``), its task rebuilt from the
recording, its clock set to each recorded tick's time, and the recorded commands and reports
queued before each tick as they were. Two ways to close the loop:

- ``robot="recorded"``: the recorded robot feedback is read back too. With the recording's own
  configuration every joint velocity command is the recorded one, bit for bit: the regression check
  of any change to the control code (:attr:`ReplayResult.first_difference` says where it is not).
- ``robot="fake"``: the loopback arm integrates the replayed commands, so another configuration
  (gain, mode, limits, solver) shows what it would have done with the same human input.

The replay records itself like any run (the same input channels), so it can be replayed in turn.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from adapters import registry
from adapters.loopback.config import FakeRobotConfig
from common.errors import BodylinkError
from daemon.clock import SimulatedClock
from daemon.config.models import Config
from daemon.replay.sources import Cursor, ReplayFakeArm, ReplayRobot, ReplaySource
from daemon.replay.tape import Tape
from daemon.runtime import Daemon
from daemon.task.task import EventSink, FreeTeleoperation, SingleTrial, Task

RobotChoice = Literal["recorded", "fake"]


class ReplayError(BodylinkError, ValueError):
    """The recording cannot be replayed with this choice (its task is unknown, ...)."""


@dataclass(frozen=True)
class Difference:
    """Where a replayed command first differs from the recorded one.

    Attributes:
        tick: the tick's index.
        t_s: its time [s].
        recorded / replayed: the two joint velocity commands [rad/s].
    """

    tick: int
    t_s: float
    recorded: tuple[float, ...] | None
    replayed: tuple[float, ...]


@dataclass(frozen=True)
class ReplayResult:
    """What a replay did.

    Attributes:
        ticks: ticks replayed.
        equal_ticks: ticks whose command equals the recorded one bit for bit.
        first_difference: the first tick that differs (None if none does).
        largest_difference_rad_s: the largest absolute difference of any joint's command [rad/s].
        recorded_span_s: daemon time from the first to the last replayed tick [s].
        wall_s: how long the replay took [s].
        out_path: the replay's own recording (None if it recorded nothing).
        commands: every replayed tick's command [rad/s], by tick index.
    """

    ticks: int
    equal_ticks: int
    first_difference: Difference | None
    largest_difference_rad_s: float
    recorded_span_s: float
    wall_s: float
    out_path: str | None
    commands: dict[int, tuple[float, ...]]

    @property
    def identical(self) -> bool:
        return self.first_difference is None

    @property
    def speedup(self) -> float:
        """Recorded daemon time per second of replay."""
        return self.recorded_span_s / self.wall_s if self.wall_s > 0.0 else float("inf")


TaskBuilder = Callable[[dict[str, Any], Config, EventSink], Task]


def rebuild_task(description: dict[str, Any], config: Config, emit: EventSink) -> Task:
    """The task a recording started with, from its ``Task.describe()`` document."""
    kind = description.get("kind")
    if kind == "free":
        return FreeTeleoperation()
    if kind == "single_trial":
        return SingleTrial(config.task, emit)
    if kind == "session":
        # Imported by name: the session layer sits above the task seam, and a replay of a
        # recording without a session never loads it.
        sessions = importlib.import_module("daemon.session.session_task")
        task: Task = sessions.session_task_from_description(description, config, emit, None)
        return task
    raise ReplayError(f"the recording's task {kind!r} is unknown to this version")


def replay_config(tape: Tape, config: Config | None, robot: RobotChoice, out: str | None) -> Config:
    """The configuration of the replay: the recording's own unless ``config`` is given, without
    Zenoh (a replay publishes nothing), recording to ``out``, and the loopback arm for ``fake``."""
    base = config if config is not None else Config.model_validate(tape.run["config"])
    update: dict[str, Any] = {
        "zenoh": base.zenoh.model_copy(update={"enabled": False}),
        "record": base.record.model_copy(update={"path": out}),
    }
    if robot == "fake" and not isinstance(base.robot.adapter, FakeRobotConfig):
        update["robot"] = base.robot.model_copy(update={"adapter": FakeRobotConfig()})
    return base.model_copy(update=update)


def replay(
    tape: Tape,
    *,
    robot: RobotChoice = "recorded",
    config: Config | None = None,
    out: str | None = None,
    speed: float | None = None,
) -> ReplayResult:
    """Replay ``tape`` (see the module's docstring).

    Args:
        tape: the recording (``daemon.replay.tape.read_tape``).
        robot: ``recorded`` feedback, or the ``fake`` loopback arm.
        config: another configuration; the recording's own if None.
        out: the replay's recording file; none if None.
        speed: pace the replay at this multiple of the recorded time; as fast as possible if None.
    """
    replay_cfg = replay_config(tape, config, robot, out)
    cursor = Cursor()
    cursor.reads = tape.ticks[0]
    clock = SimulatedClock(float(tape.run["t"]))

    def create_adapter(slot: str, slot_config: Any, context: registry.AdapterContext) -> Any:
        if slot in ("body", "joystick", "gaze"):
            return ReplaySource(cursor, slot)
        if robot == "recorded":
            return ReplayRobot(cursor)
        arm.append(ReplayFakeArm(registry.create(slot, slot_config, context), cursor, clock))
        return arm[0]

    def make_task(emit: EventSink) -> Task:
        return rebuild_task(tape.run["task"], replay_cfg, emit)

    arm: list[ReplayFakeArm] = []
    commands: dict[int, tuple[float, ...]] = {}
    equal = 0
    first: Difference | None = None
    largest = 0.0
    started_s = time.perf_counter()
    with Daemon(replay_cfg, clock, task_factory=make_task, create_adapter=create_adapter) as daemon:
        pipeline = daemon.pipeline
        first_t_s = tape.ticks[0].t_s
        for reads in tape.ticks:
            cursor.reads = reads
            if arm:
                arm[0].stops_before(reads)
            clock.advance_to(reads.t_s)
            for name, argument, origin in reads.commands:
                daemon.commands.submit(name, argument, origin)
            for kind, reason, immediate, stall_s in reads.reports:
                if kind == "fault":
                    pipeline.report_fault(reason, immediate)
                elif kind == "stop":
                    pipeline.report_stop(reason)
                elif kind == "stall":
                    pipeline.report_stall(stall_s)
                elif kind == "stall_end":
                    pipeline.report_stall_end(stall_s)
            daemon.tick(reads.t_s)
            state = pipeline.last_state
            assert state is not None  # tick() always leaves the tick's state
            sent = state.joint_velocity_command
            commands[reads.tick] = sent
            recorded = tape.commands_sent.get(reads.tick)
            if recorded == sent:
                equal += 1
            else:
                if first is None:
                    first = Difference(reads.tick, reads.t_s, recorded, sent)
                if recorded is not None and len(recorded) == len(sent):
                    largest = max(largest, max(abs(a - b) for a, b in zip(recorded, sent, strict=True)))
                else:
                    largest = float("inf")
            if speed is not None:
                due_s = (reads.t_s - first_t_s) / speed
                lag_s = due_s - (time.perf_counter() - started_s)
                if lag_s > 0.0:
                    time.sleep(lag_s)
        out_path = daemon.recorder.path if daemon.recorder is not None else None
    wall_s = time.perf_counter() - started_s
    return ReplayResult(
        ticks=len(tape.ticks),
        equal_ticks=equal,
        first_difference=first,
        largest_difference_rad_s=largest,
        recorded_span_s=tape.ticks[-1].t_s - first_t_s,
        wall_s=wall_s,
        out_path=out_path,
        commands=commands,
    )
