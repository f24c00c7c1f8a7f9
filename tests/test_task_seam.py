"""The task seam: a task that raises inside the tick is a fault and a controlled stop, never an
exception out of the loop (as a failed display is)."""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from daemon.clock import SimulatedClock
from daemon.config import parse_config
from daemon.runtime import Daemon
from daemon.task.task import SingleTrial, TaskControl, TaskView
from daemon.task.trial import TargetResult

FAIL_AT_S = 1.0


class _FailingTrial(SingleTrial):
    """The paper's trial, until its update raises at ``FAIL_AT_S`` (a bug in a task)."""

    buttons: Mapping[str, int] = {}

    def update(self, view: TaskView, control: TaskControl) -> TargetResult | None:
        if view.t_s >= FAIL_AT_S:
            raise RuntimeError("a bug in the task")
        return super().update(view, control)

    def describe(self) -> dict[str, Any]:
        return {"kind": "single_trial"}


@pytest.mark.slow
def test_a_task_that_raises_is_a_fault_with_a_controlled_stop() -> None:
    config = parse_config({"zenoh": {"enabled": False}, "control": {"mode": "joystick"}}, "<test>")
    clock = SimulatedClock()
    with Daemon(config, clock, task=_FailingTrial(config.task)) as daemon:
        states: list[Any] = []
        daemon.pipeline.displays.append(states.append)
        asyncio.run(daemon.run(duration_s=2.0))  # returns: nothing escaped the loop
        pipeline = daemon.pipeline
    assert pipeline.task_errors >= 1
    armed = [s for s in states if s.status == "armed"]
    assert armed and any(np.any(s.joint_velocity_command) for s in armed), "it moved before the failure"
    after = [s for s in states if s.t >= FAIL_AT_S]
    assert all(s.status != "armed" for s in after[2:]), "no longer armed once the task failed"
    assert pipeline.status == "fault" and pipeline.supervisor.stop_reason == "task_failed:RuntimeError"
    # A controlled stop, not a cut: the command goes down over several ticks, ending at zero.
    stopping = [s for s in after if s.status == "stopping"]
    assert len(stopping) > 1 and not any(after[-1].joint_velocity_command)
