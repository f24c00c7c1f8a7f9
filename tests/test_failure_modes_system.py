"""Failure modes 10 to 20 of the safety catalogue, each injected into the running daemon.

Every mode has at least one test that injects it into a running loop and checks what the catalogue
says must happen: ``Daemon.run`` on a :class:`SimulatedClock` with actions at chosen daemon times
(``failure_helpers.LoopRun``), the pipeline stepped tick by tick, the loop on the real monotonic
clock, or a real ``bodylink`` process (loopback Zenoh on a free port) when the mode is about the
process itself.

Mapping (mode: tests -- injection -> what is checked).

10 bad configuration: test_fm10_bad_config_is_refused_in_process,
   test_fm10_bodylink_run_refuses_a_bad_config,
   test_fm10_a_bound_error_names_the_whole_allowed_range
   -- an unknown key, a wrong unit, a unit in the value, disordered age / singularity thresholds, a
   speed over its hard cap, an empty keep-out box -> ``run`` and ``check-config`` exit 2 naming the
   file, the key, the value and the bound; nothing starts.
11 workspace / keep-out: test_fm11_workspace_face_clamps_target_and_motion,
   test_fm11_keep_out_box_is_never_entered
   -- the stick pushes at a face 3 mm away -> ``target_workspace:z_max`` / ``target_keep_out:0:y_min``
   and ``workspace:z_max`` / ``keep_out:0:y_min``; the effector never crosses; sliding along the face
   and backing out are allowed.
12 singularity / joint limit: test_fm12_singularity_scales_on_the_way_in,
   test_fm12_singularity_halts_and_lets_the_arm_out, test_fm12_joint_limit_halts_motion_toward_it
   -- the Gen3 pushed into its stretched-out singularity, or joint 4 folded into its limit ->
   ``singularity_scaled``, ``singularity_halt``, ``joint_limit:4``; the limit is never reached;
   motion away is allowed.
13 raw command spike: test_fm13_ik_blowup_is_clamped_by_the_final_limiter,
   test_fm13_dt_glitch_is_clamped
   -- the servo returns 1e6 rad/s (three times); a tick 2 s after the previous -> every command the
   robot received is under the joint / Cartesian / angular caps and within one acceleration step.
14 overrun / blocked loop: test_fm14_overrun_skips_ticks_without_a_burst,
   test_fm14_blocked_loop_is_stopped_by_the_watchdog
   -- a step that takes 10.4 periods (simulated clock) -> ``missed_ticks`` 9, one late tick, then the
   grid, no burst; a body read that blocks 1 s (real clock) -> the watchdog thread stops the arm
   while the loop is still blocked, then fault ``watchdog_expired``.
15 robot error / fault: test_fm15_robot_error_faults_with_a_bounded_stop,
   test_fm15_after_clearing_and_rearming_it_moves_again
   -- ``fail_next`` send / read, ``inject_fault``, with a ``stop()`` that hangs 2 s -> immediate
   fault, the loop waits for the stop only ``stop_call_timeout_s``, no motion command after, the
   error in ``stop_reason``, disarm refused while the fault persists and accepted after, no re-arm
   without ``arm``.
16 SIGTERM: test_fm16_sigterm_mid_motion_is_a_clean_stop, test_fm16_second_signal_stops_at_once,
   test_fm16_second_request_sends_zero_and_records_the_stop,
   test_fm16_signals_during_teardown_do_not_kill_the_daemon
   -- signals to a moving ``bodylink run --clock real`` -> exit 0 fast, the stop reason logged, the
   recording complete and ending disarmed at zero; a second signal cuts the ramp short.
17 background death: test_fm17_background_death_is_a_fault_and_a_controlled_stop
   -- a body adapter's device thread, or an asyncio task watched by ``daemon.background``, raises ->
   ``background_task_died:<name>``, a ramp, zero, ``stop()``, fault; the traceback in the log.
18 wall-clock jumps: test_fm18_wall_clock_jumps_change_nothing,
   test_fm18_real_clock_timeouts_ignore_wall_jumps
   -- ``time.time`` / ``time_ns`` jump by hours (forward and back) -> the simulated run is the same
   tick for tick; on the real clock the stale-joystick stop comes after the same ``decelerate_s``.
19 damaged recording: test_fm19_damaged_daemon_recording_is_read_to_the_first_bad_record,
   test_fm19_a_crash_loses_at_most_one_flush_interval,
   test_fm19_sigkill_keeps_the_recording_up_to_one_flush_interval
   -- a daemon's recording truncated, corrupted, copied mid-run as a crash leaves it, and that of a
   SIGKILLed ``bodylink run`` -> a prefix up to the first bad record and its offset, ``record-info``
   exit 1, at most one flush interval lost.
20 restart loop: test_fm20_restart_after_sigkill_starts_disarmed,
   test_fm20_fresh_daemon_stops_the_arm_and_stays_still
   -- a daemon armed with ``bodylink arm``, SIGKILLed while moving and started again -> disarmed,
   zero, still for 2 s, ``bodylink status`` says disarmed; in process, an arm still running an old
   command is stopped before the first tick and only zero is sent until an arm.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from kit.failure_helpers import (
    LoopRun,
    ScriptedBody,
    ScriptedJoystick,
    deep_merge,
    loopback_config,
    speed,
    wrapping,
)
from kit.realtime import REAL_CLOCK_WATCHDOG_TIMEOUT_S, wait_until
from kit.robot_tap import RobotTap, tapping
from kit.zenoh_loopback import hermetic_config, loopback_endpoint

from adapters.base import BodyPoseSource, PoseSample
from adapters.loopback import fake_robot
from adapters.loopback.fake_robot import FakeRobot
from apps.cli import EXIT_CONFIG, EXIT_FAILURE, main
from apps.commands.client import read_state
from common.arrays import FloatArray
from daemon.clock import MonotonicClock, SimulatedClock
from daemon.config.loader import parse_config
from daemon.config.models import Config
from daemon.control.resolved_rate import ServoOutput, resolved_rate
from daemon.record import read_recording
from daemon.runtime import Daemon
from daemon.sense.input_frame import LiveInputs
from protocol.state import StateMessage, decode_state

pytestmark = pytest.mark.slow  # real-clock runs, daemon processes, simulated trials

BODYLINK = Path(sys.executable).parent / "bodylink"
TICK_S = 0.005
WAIT_S = 10.0  # bound on every wait for a subprocess or a thread (they take a fraction of it)
# Bound on the first state of a process just started (and of a restart: Zenoh's reconnect
# back-off reaches 7 s, then 11 s); only a broken daemon takes it whole.
FIRST_STATE_S = 30.0
# Bound on a short bodylink command run to its end (check-config, arm, status): a hang guard only,
# an import-heavy start on a loaded machine takes seconds.
COMMAND_S = 60.0
SLACK = 1e-9

X = (1.0, 0.0, 0.0)
REST = (0.0, 0.0, 0.0)


# -- helpers --------------------------------------------------------------------------------------------


def joystick_run(
    start_deg: tuple[float, ...] | None = None, **overrides: Any
) -> tuple[LoopRun, ScriptedJoystick]:
    """A joystick-mode loopback daemon on the simulated clock, no trial, the stick held at rest.

    The test arms it and moves the stick (``joystick.override``) at chosen times.
    """
    sections: dict[str, Any] = {"task": {"enabled": False}, **overrides}
    if start_deg is not None:
        sections["robot"] = {"start_joint_positions_deg": list(start_deg)}
    run = LoopRun.start(loopback_config("joystick", **sections), joystick=ScriptedJoystick)
    joystick: ScriptedJoystick = run.joystick
    joystick.override = REST
    return run, joystick


def push(
    run: LoopRun, joystick: ScriptedJoystick, t_s: float, deflection: tuple[float, float, float]
) -> None:
    def act() -> None:
        joystick.override = deflection

    run.at(t_s, act)


def effector(state: StateMessage) -> FloatArray:
    return np.array(state.effector_position_in_world)


def simulated_clock(run: LoopRun) -> SimulatedClock:
    clock = run.daemon.clock
    assert isinstance(clock, SimulatedClock)
    return clock


def live_inputs(daemon: Daemon) -> LiveInputs:
    inputs = daemon.pipeline.inputs
    assert isinstance(inputs, LiveInputs)
    return inputs


def speed_at(run: LoopRun, t_s: float) -> float:
    """Largest joint speed command of the first tick at or after ``t_s`` [rad/s]."""
    state = run.first(lambda s: True, t_s)
    return float(np.max(np.abs(state.joint_velocity_command)))


def linear_speed(run: LoopRun, state: StateMessage) -> float:
    """Effector speed the tick's command asks for, at the tick's measured joints [m/s]."""
    _, jacobian = run.daemon.model.effector_pose_and_jacobian(np.array(state.joint_positions))
    return float(np.linalg.norm(jacobian[:3] @ np.array(state.joint_velocity_command)))


def assert_final_limits(run: LoopRun, states: list[StateMessage]) -> None:
    """What the final limiter promises for every command the robot received in ``states``' ticks.

    Finite, under the joint, Cartesian and angular caps at the tick's joints, and one acceleration
    step at most from the previous command (a rescale by the final guard may only slow a joint down).
    """
    limits = run.pipeline.output_limits
    control = run.daemon.config.control
    bound = max(limits.joint_acceleration_rad_s2, limits.stop_deceleration_rad_s2) * limits.max_dt_s
    sent = {event.t_s: event.command_rad_s for event in run.tap.sends()}
    previous = np.zeros(run.daemon.model.joint_count)
    for state in states:
        command = sent[state.t]
        assert command is not None
        np.testing.assert_array_equal(command, state.joint_velocity_command)
        assert np.all(np.isfinite(command))
        assert np.all(np.abs(command) <= limits.joint_speed_rad_s * (1 + SLACK)), (state.t, command)
        _, jacobian = run.daemon.model.effector_pose_and_jacobian(np.array(state.joint_positions))
        twist = jacobian @ command
        assert np.linalg.norm(twist[:3]) <= control.cartesian_speed_limit_m_s * (1 + SLACK), state.t
        assert np.linalg.norm(twist[3:]) <= control.angular_speed_limit_rad_s * (1 + SLACK), state.t
        if "output_rescaled" in state.reasons:
            assert np.all(np.abs(command) <= np.abs(previous) + bound + SLACK), state.t
        else:
            assert np.max(np.abs(command - previous)) <= bound + SLACK, (state.t, command - previous)
        previous = command


def write_config(path: Path, document: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(document), encoding="utf-8")
    return path


class Bodylink:
    """A ``bodylink`` process whose stderr (the daemon's log) is read line by line as it comes."""

    def __init__(self, *args: str, cwd: Path) -> None:
        self.process = subprocess.Popen(
            [str(BODYLINK), *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        self._lines: list[str] = []
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, name="bodylink-stderr", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            with self._lock:
                self._lines.append(line)

    @property
    def log(self) -> str:
        with self._lock:
            return "".join(self._lines)

    def wait_for_log(self, text: str) -> None:
        wait_until(lambda: text in self.log, f"{text!r} in the log", WAIT_S)

    def wait(self, timeout_s: float = WAIT_S) -> int:
        """Wait for the exit (and the rest of the log); returns the exit status."""
        code = self.process.wait(timeout_s)
        self._reader.join(WAIT_S)
        return code

    def stop(self) -> str:
        """End a process a test left running (SIGTERM, then SIGKILL); returns the log."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(WAIT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
        self.wait()
        return self.log


def wait_for_state(
    config: Config,
    condition: Callable[[StateMessage], bool],
    what: str,
    daemon: Bodylink,
    timeout_s: float = WAIT_S,
) -> StateMessage:
    """Read the daemon's states over Zenoh until one satisfies ``condition`` (a ``timeout_s`` [s] wait).

    The first wait after a process start takes :data:`FIRST_STATE_S`: the process imports,
    builds and opens its Zenoh listener before anything can connect.
    """
    deadline_s = time.monotonic() + timeout_s
    while time.monotonic() < deadline_s:
        code = daemon.process.poll()
        assert code is None, f"the daemon exited ({code}) waiting for {what}:\n{daemon.log}"
        state = read_state(config.zenoh, 0.5)
        if state is None:
            # Nothing listens yet and read_state returned at once: without a pause this loop
            # opens thousands of sessions a second and starves the daemon that is starting.
            time.sleep(0.05)
        elif condition(state):
            return state
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def moving(state: StateMessage) -> bool:
    return state.status == "armed" and max(abs(v) for v in state.joint_velocity_command) > 0.02


def moving_fast(state: StateMessage) -> bool:
    return moving(state) and speed(state) > 0.15


# -- 10: bad configuration ------------------------------------------------------------------------------

BAD_CONFIGS: dict[str, tuple[dict[str, Any], list[str]]] = {
    # name: (config document, fragments the error must contain: key, value, allowed range)
    "unknown_key": (
        {"safety": {"watchdog_timeout": 0.1}},
        ["safety.watchdog_timeout: unknown key", "0.1", "watchdog_timeout_s"],
    ),
    "wrong_unit": (  # mm/s given for a key in m/s
        {"control": {"cartesian_speed_limit_m_s": 150}},
        ["control.cartesian_speed_limit_m_s = 150", "less than or equal to 0.5"],
    ),
    "unit_in_the_value": (
        {"safety": {"watchdog_timeout_s": "100 ms"}},
        ["safety.watchdog_timeout_s = '100 ms'", "must be a valid number"],
    ),
    "decelerate_not_below_zero": (
        {"inputs": {"body_age_limits": {"decelerate_s": 0.1, "zero_s": 0.1, "lost_s": 1.0}}},
        ["inputs.body_age_limits", "decelerate_s 0.1 < zero_s 0.1 < lost_s 1.0 must hold"],
    ),
    "singularity_thresholds_disordered": (
        {"safety": {"singularity_scale_from": 30.0, "singularity_halt_at": 30.0}},
        ["safety", "singularity_scale_from 30.0 must be below singularity_halt_at 30.0"],
    ),
    "speed_over_its_hard_cap": (
        {"control": {"cartesian_speed_limit_m_s": 0.3}},
        [
            "control.cartesian_speed_limit_m_s 0.3",
            "must not exceed",
            "safety.cartesian_speed_hard_cap_m_s 0.25",
        ],
    ),
    "empty_keep_out_box": (
        {"safety": {"keep_out_boxes_in_world": [{"min_m": [0.2, 0.2, 0.2], "max_m": [0.2, 0.5, 0.5]}]}},
        [
            "safety.keep_out_boxes_in_world.0",
            "min_m [0.2, 0.2, 0.2] must be below max_m [0.2, 0.5, 0.5]",
            "empty box is refused",
        ],
    ),
}


@pytest.mark.parametrize("command", ["run", "check-config"])
@pytest.mark.parametrize("name", list(BAD_CONFIGS))
def test_fm10_bad_config_is_refused_in_process(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    command: str,
    name: str,
) -> None:
    document, fragments = BAD_CONFIGS[name]
    path = write_config(tmp_path / f"{name}.yaml", document)

    def no_daemon(*args: object, **kwargs: object) -> None:
        raise AssertionError("a daemon was built from an invalid config")

    monkeypatch.setattr("daemon.runtime.Daemon", no_daemon)
    argv = [command, "--config", str(path)] + (
        ["--clock", "sim", "--duration", "1"] if command == "run" else []
    )

    assert main(argv) == EXIT_CONFIG
    captured = capsys.readouterr()
    assert f"{path}: " in captured.err, captured.err
    for fragment in fragments:
        assert fragment in captured.err, (fragment, captured.err)
    assert captured.out == "", "nothing is printed as if the config were valid"


def test_fm10_a_bound_error_names_the_whole_allowed_range(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_config(tmp_path / "mm.yaml", {"control": {"cartesian_speed_limit_m_s": 150}})
    assert main(["check-config", "--config", str(path)]) == EXIT_CONFIG
    line = capsys.readouterr().err.splitlines()[-1]
    assert "150" in line and "allowed: 0.0 < value <= 0.5" in line, line


@pytest.mark.realtime  # a bodylink process
def test_fm10_bodylink_run_refuses_a_bad_config(tmp_path: Path) -> None:
    """The installed command, two problems in one file: both named in one go, nothing started."""
    path = write_config(
        tmp_path / "bad.yaml",
        {
            "zenoh": {"enabled": False},
            "safety": {"watchdog_timeout": 0.1},
            "inputs": {"joystick_age_limits": {"decelerate_s": 0.3, "zero_s": 0.25}},
        },
    )
    result = subprocess.run(
        [str(BODYLINK), "run", "--clock", "sim", "--duration", "1", "--config", str(path)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=COMMAND_S,
    )
    assert result.returncode == EXIT_CONFIG, result
    lines = [line for line in result.stderr.splitlines() if line.startswith(f"{path}: ")]
    assert len(lines) == 2, result.stderr
    assert any("safety.watchdog_timeout: unknown key (value 0.1)" in line for line in lines)
    assert any(
        "inputs.joystick_age_limits" in line and "decelerate_s 0.3 < zero_s 0.25" in line for line in lines
    )
    assert "ticks" not in result.stdout and "armed" not in result.stderr


# -- 11: workspace and keep-out boxes ------------------------------------------------------------------

START_Z_M = 0.3917  # effector height at the Gen3 start pose (a check below keeps it true)
START_Y_M = 0.0014
# The faces are 3 mm from the start, inside the limiter's clearance band (5 mm): the target is
# clamped to the face and the limiter removes what is left of the outward motion.
Z_MAX_M = START_Z_M + 0.003


def test_fm11_workspace_face_clamps_target_and_motion() -> None:
    workspace = {"min_m": [-0.9, -0.9, 0.05], "max_m": [0.9, 0.9, Z_MAX_M]}
    run, joystick = joystick_run(safety={"workspace_box_in_world": workspace})
    with run:
        run.arm_at(0.05)
        push(run, joystick, 0.1, (0.0, 0.0, 1.0))  # straight up, into the z_max face
        push(run, joystick, 1.5, (1.0, 0.0, 1.0))  # along the face (and still into it)
        push(run, joystick, 2.5, (0.0, 0.0, -1.0))  # away from it
        run.run(4.0)

    assert run.states[0].effector_position_in_world[2] == pytest.approx(START_Z_M, abs=1e-4)
    armed = [s for s in run.between(0.05, 4.0) if s.status == "armed"]
    assert armed and armed[0].t < 0.1
    # The desired point is clamped to the face, the effector never crosses it.
    assert all(s.desired_position_in_world[2] <= Z_MAX_M + SLACK for s in run.states)
    assert all(s.effector_position_in_world[2] <= Z_MAX_M for s in run.states)
    up = run.between(0.1, 1.5)
    assert any("target_workspace:z_max" in s.reasons for s in up), "the target clamp is reported"
    assert any("workspace:z_max" in s.reasons for s in up), "the limiter removes the outward component"
    # Along the face: the tangential motion stays allowed.
    along = run.between(1.5, 2.5)
    assert effector(along[-1])[0] - effector(along[0])[0] > 0.03
    # Away from the face: allowed, and the boundary reasons go.
    away = run.between(2.5, 4.0)
    assert effector(away[0])[2] - effector(away[-1])[2] > 0.05
    assert not any(r.startswith(("workspace:", "target_workspace:")) for r in away[-1].reasons)
    assert_final_limits(run, run.between(0.0, 4.0))


def test_fm11_keep_out_box_is_never_entered() -> None:
    y_min_m = START_Y_M + 0.003  # a box around the user, just to the side of the effector
    box = {"min_m": [0.3, y_min_m, 0.0], "max_m": [0.8, 0.6, 1.0]}
    run, joystick = joystick_run(safety={"keep_out_boxes_in_world": [box]})
    with run:
        run.arm_at(0.05)
        push(run, joystick, 0.1, (0.0, 1.0, 0.0))  # toward the box
        push(run, joystick, 1.5, (0.0, -1.0, 0.0))  # away from it
        run.run(3.0)

    assert all(s.desired_position_in_world[1] <= y_min_m + SLACK for s in run.states)
    assert all(s.effector_position_in_world[1] <= y_min_m for s in run.states)
    toward = run.between(0.1, 1.5)
    assert any("target_keep_out:0:y_min" in s.reasons for s in toward)
    assert any("keep_out:0:y_min" in s.reasons for s in toward)
    away = run.between(1.5, 3.0)
    assert effector(away[0])[1] - effector(away[-1])[1] > 0.05
    assert not any("keep_out" in r for r in away[-1].reasons)
    assert_final_limits(run, run.between(0.0, 3.0))


# -- 12: singularity and joint limits -------------------------------------------------------------------

NEAR_SINGULAR_DEG = (0.0, 59.0, 180.0, -51.0, 0.0, 20.0, 90.0)  # stretched out: condition ~15
SINGULAR_DEG = (0.0, 72.0, 180.0, -24.0, 0.0, 4.0, 90.0)  # condition ~32, beyond the halt at 30
NEAR_JOINT_4_LIMIT_DEG = (0.0, 30.0, 180.0, -128.0, 0.0, 55.0, 90.0)  # joint 4 limit: -147.25 deg


def test_fm12_singularity_scales_on_the_way_in() -> None:
    run, joystick = joystick_run(NEAR_SINGULAR_DEG)
    with run:
        run.arm_at(0.05)
        push(run, joystick, 0.1, X)  # outward: toward the stretched-out singularity
        run.run(4.0)
    safety = run.daemon.config.safety
    states = run.between(0.1, 3.99)  # the run's own stop starts at 4 s
    assert states[0].condition_number < safety.singularity_scale_from
    scaled = [s for s in states if "singularity_scaled" in s.reasons]
    assert scaled, "the speed is scaled down as the condition number rises"
    assert all(s.condition_number > safety.singularity_scale_from for s in scaled)
    # It never reaches the halt: the closer it gets the slower it goes.
    assert max(s.condition_number for s in states) < safety.singularity_halt_at
    before = max(linear_speed(run, s) for s in states if s.condition_number < safety.singularity_scale_from)
    assert linear_speed(run, states[-1]) < 0.3 * before
    assert all(s.status == "armed" for s in states)


def test_fm12_singularity_halts_and_lets_the_arm_out() -> None:
    run, joystick = joystick_run(SINGULAR_DEG)
    with run:
        run.arm_at(0.05)
        push(run, joystick, 0.1, X)  # further in
        push(run, joystick, 1.0, (-1.0, 0.0, 0.0))  # back out
        run.run(2.5)
    safety = run.daemon.config.safety
    toward = run.between(0.1 + 2 * TICK_S, 1.0)  # from the first tick with a target
    assert toward[0].condition_number > safety.singularity_halt_at
    assert all("singularity_halt" in s.reasons for s in toward), [s.reasons for s in toward[:5]]
    assert all(not any(s.joint_velocity_command) for s in toward), "no motion toward the singularity"
    assert np.linalg.norm(effector(toward[-1]) - effector(toward[0])) < 1e-6
    away = run.between(1.0, 2.5)
    assert effector(away[0])[0] - effector(away[-1])[0] > 0.01, "backing out is allowed"
    assert away[-1].condition_number < safety.singularity_scale_from + 10.0
    assert "singularity_halt" not in away[-1].reasons
    assert_final_limits(run, run.between(0.0, 2.5))


def test_fm12_joint_limit_halts_motion_toward_it() -> None:
    run, joystick = joystick_run(NEAR_JOINT_4_LIMIT_DEG)
    with run:
        run.arm_at(0.05)
        push(run, joystick, 0.1, (-1.0, 0.0, 0.0))  # toward the base: folds joint 4 toward its limit
        push(run, joystick, 2.0, X)
        run.run(5.0)  # away from the limit by 16 deg by then (5 asserted)
    lower_rad = run.daemon.model.lower_limits_rad[3]
    margin_rad = run.daemon.config.control.joint_limit_margin_rad
    toward = run.between(0.1, 2.0)
    assert any("joint_limit:4" in s.reasons for s in toward), "the limiter acts on joint 4"
    joint_4 = [s.joint_positions[3] for s in run.states]
    assert min(joint_4) > lower_rad, "joint 4 never reaches its limit"
    assert min(joint_4) < lower_rad + 2 * margin_rad, "it did go close to it"
    # Once joint 4 stopped inside its margin, no command moves it further toward the limit.
    inside = [s for s in toward if s.joint_positions[3] < lower_rad + margin_rad]
    assert inside
    stopped = next(k for k, s in enumerate(inside) if s.joint_velocity_command[3] >= 0.0)
    assert all(s.joint_velocity_command[3] >= 0.0 for s in inside[stopped:])
    # Moving away from the limit is allowed.
    assert joint_4[-1] - min(joint_4) > math.radians(5.0)
    assert_final_limits(run, run.between(0.0, 5.0))


# -- 13: spikes in the raw command -----------------------------------------------------------------------


def test_fm13_ik_blowup_is_clamped_by_the_final_limiter(monkeypatch: pytest.MonkeyPatch) -> None:
    run, joystick = joystick_run()
    calls: list[float] = []
    blowups: list[int] = []

    def blowing_up(*args: Any, **kwargs: Any) -> ServoOutput:
        output = resolved_rate(*args, **kwargs)
        calls.append(0.0)
        if len(calls) in (150, 151, 300):  # once while moving steadily, twice in a row, once again
            blowups.append(len(run.states))  # the index of this tick's state
            signs = np.where(np.arange(output.joint_velocities_rad_s.size) % 2 == 0, 1.0, -1.0)
            return ServoOutput(1e6 * signs, output.twist_in_world, 1.0)
        return output

    monkeypatch.setattr("daemon.control.link_controller.resolved_rate", blowing_up)
    with run:
        run.arm_at(0.05)
        push(run, joystick, 0.1, X)
        run.run(2.0)
    assert len(blowups) == 3
    states = run.between(0.0, 2.0)
    assert_final_limits(run, states)
    for index in blowups:  # the limiter acted on the spike: capped, then one acceleration step
        assert {"joint_speed_capped", "acceleration_limited"} <= set(run.states[index].reasons)
    assert all(s.status == "armed" for s in run.between(0.1, 1.99))
    assert max(linear_speed(run, s) for s in states) > 0.05, "the arm was moving"


def test_fm13_dt_glitch_is_clamped() -> None:
    """Tick by tick: one tick comes 2 s after the previous one (a suspended process, a stalled host)."""
    run, joystick = joystick_run()
    clock = simulated_clock(run)
    pipeline = run.pipeline
    limits = pipeline.output_limits
    mapping = run.daemon.config.inputs.joystick_mapping
    with run:
        states = [pipeline.step(clock.now())]
        clock.advance(TICK_S)
        request = pipeline.request_arm("test")
        states.append(pipeline.step(clock.now()))  # armed, the stick at rest
        clock.advance(TICK_S)
        joystick.override = X
        for _ in range(200):
            states.append(pipeline.step(clock.now()))
            clock.advance(TICK_S)
        assert request.reply is not None and request.reply.accepted
        before = states[-1]
        clock.advance(2.0)  # the glitch
        after = pipeline.step(clock.now())
        states.append(after)
        for _ in range(50):
            clock.advance(TICK_S)
            states.append(pipeline.step(clock.now()))
    assert after.t - before.t > 2.0
    step_rad_s = np.abs(np.subtract(after.joint_velocity_command, before.joint_velocity_command))
    assert np.max(step_rad_s) <= limits.joint_acceleration_rad_s2 * limits.max_dt_s + SLACK
    # The link integrates at most loop.max_dt_s of the joystick's velocity.
    jump_m = np.linalg.norm(np.subtract(after.desired_position_in_world, before.desired_position_in_world))
    assert jump_m <= mapping.gain_m_s * run.daemon.config.loop.max_dt_s * (1 + 1e-6)
    assert_final_limits(run, states)
    assert all(s.status == "armed" for s in states[1:])


# -- 14: overrun and a blocked loop ----------------------------------------------------------------------


def test_fm14_overrun_skips_ticks_without_a_burst() -> None:
    run, joystick = joystick_run()
    stall_s = 10.4 * TICK_S

    def slow_step() -> None:
        simulated_clock(run).advance(stall_s)  # this step took 10.4 periods

    with run:
        run.arm_at(0.05)
        push(run, joystick, 0.1, X)
        run.at(1.0, slow_step)
        run.run(2.0)
    stats = run.daemon.stats
    assert stats.missed_ticks == 9
    times = np.array([s.t for s in run.states])
    slow = int(np.flatnonzero(np.isclose(times, 1.0))[0])
    # One late tick right after the slow one, then back on the grid: never a burst of ticks.
    assert times[slow + 1] == pytest.approx(1.0 + stall_s)
    assert times[slow + 2] == pytest.approx(1.0 + 11 * TICK_S)
    gaps = np.diff(times)
    assert np.all(gaps[:slow] == pytest.approx(TICK_S))
    assert np.all(gaps[slow + 2 :] == pytest.approx(TICK_S, abs=1e-9)), "no catch-up after the stall"
    assert len(run.tap.sends(1.0 + TICK_S / 2, 1.0 + stall_s)) == 1, "one command in the stall window"
    # The late tick integrates at most max_dt and changes the command by at most one step.
    assert_final_limits(run, run.states)


class BlockingBody:
    """A body source whose ``latest()`` blocks the loop once, for ``block_s``, when asked to."""

    def __init__(self, inner: BodyPoseSource, block_s: float) -> None:
        self.inner = inner
        self.block_s = block_s
        self.trigger = threading.Event()
        self.entered_s: float | None = None
        self.left_s: float | None = None
        self.entered = threading.Event()

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def latest(self, now_s: float) -> PoseSample | None:
        if self.trigger.is_set() and self.entered_s is None:
            self.entered_s = time.monotonic()
            self.entered.set()
            time.sleep(self.block_s)  # a blocking call inside the event loop
            self.left_s = time.monotonic()
        return self.inner.latest(now_s)

    def health(self, now_s: float) -> str | None:
        return self.inner.health(now_s)


@pytest.mark.realtime  # real clock: a 1 s block, the watchdog thread
def test_fm14_blocked_loop_is_stopped_by_the_watchdog() -> None:
    """Real clock: the loop blocks 1 s inside a body read; the watchdog thread stops the arm."""
    config = loopback_config(
        "joystick",
        task={"enabled": False},
        simulated_operator={"arm_after_s": 0.05},
        safety={"watchdog_timeout_s": 0.2},  # 2x the default: a busy test machine alone does not trip it
    )
    taps: list[RobotTap] = []
    create = wrapping(body=lambda inner: BlockingBody(inner, block_s=1.0), joystick=ScriptedJoystick)
    daemon = Daemon(config, MonotonicClock(config.loop.spin_s), create_adapter=tapping(taps, create))
    tap = taps[0]
    assert isinstance(tap.inner, FakeRobot)
    inputs = live_inputs(daemon)
    joystick: ScriptedJoystick = inputs.joystick
    joystick.override = REST
    body: BlockingBody = inputs.body
    states: list[StateMessage] = []
    daemon.pipeline.displays.append(states.append)
    errors: list[BaseException] = []

    def loop() -> None:
        try:
            asyncio.run(daemon.run(2.0))
        except BaseException as error:  # reported by the test thread
            errors.append(error)

    worker = threading.Thread(target=loop, name="fm14-loop")
    with daemon:
        worker.start()
        try:
            wait_until(lambda: bool(states) and states[-1].status == "armed", "the participant's arm", WAIT_S)
            joystick.override = X
            wait_until(lambda: moving(states[-1]), "the arm moving", WAIT_S)
            stops_before = len(tap.stop_times())
            body.trigger.set()
            assert body.entered.wait(WAIT_S)
            # The tick before the blocked one (whose state is not out yet: asserted below, with
            # left_s): its watchdog kick came after its step, so after this time.
            last_t = states[-1].t
            # From the test thread, while the loop is stuck inside latest(): the watchdog acts.
            wait_until(lambda: len(tap.stop_times()) > stops_before, "the watchdog's stop", WAIT_S)
            assert body.left_s is None, "the stop came while the loop was still blocked"
            assert not tap.inner.active_command_rad_s.any(), "the arm follows a zero command"
        finally:
            worker.join(WAIT_S)
    assert not worker.is_alive() and not errors, errors
    assert body.entered_s is not None and body.left_s is not None
    # The tap stamps stop() on the daemon's clock (time.monotonic, as are state.t and entered_s).
    # The watchdog counts from the last kick, after the step of the tick before the blocked one:
    # never sooner than the timeout after that tick began; and soon after the read blocked.
    stop_t = tap.stop_times()[stops_before]
    assert config.safety.watchdog_timeout_s < stop_t - last_t
    assert stop_t - body.entered_s < 0.8
    after = [s for s in states if s.t >= body.left_s]
    assert after and all(s.status == "fault" for s in after)
    assert after[0].stop_reason == "watchdog_expired"
    assert all(not any(s.joint_velocity_command) for s in after)
    assert daemon.stats.missed_ticks >= 150


# -- 15: robot adapter errors and faults -----------------------------------------------------------------

FAULT_AT_S = 1.0
STOP_HANG_S = 2.0  # far beyond safety.stop_call_timeout_s (0.05 s here), so the bound shows under load
LOST = "robot_error:fake: "
ROBOT_FAILURES: dict[str, tuple[Callable[[FakeRobot], None], str]] = {
    "send_error": (lambda robot: robot.fail_next("send", "connection lost"), f"{LOST}send: connection lost"),
    "read_error": (lambda robot: robot.fail_next("read", "connection lost"), f"{LOST}read: connection lost"),
    "robot_fault": (
        lambda robot: robot.inject_fault("joint 3 overcurrent"),
        "robot_fault:joint 3 overcurrent",
    ),
}


@dataclass
class RobotFailureRun:
    run: LoopRun
    robot: FakeRobot
    tick_wall_s: list[float]
    replies: dict[str, Any]


def robot_failure_run(kind: str, rearm: bool) -> RobotFailureRun:
    """Moving in joystick mode, then the robot failure at 1 s with a robot stop() that hangs 2 s.

    Then the operator: disarm at 1.5 s (the fault may persist), the robot healthy at 2.0 s, disarm
    again at 2.2 s, and (``rearm``) the stick at rest at 2.6 s, arm at 2.7 s, push again at 2.8 s.
    """
    inject, _ = ROBOT_FAILURES[kind]
    run, joystick = joystick_run(safety={"stop_call_timeout_s": 0.05})
    robot = run.tap.inner
    assert isinstance(robot, FakeRobot)
    wall: list[float] = []
    replies: dict[str, Any] = {}
    run.every_tick.append(lambda now_s: wall.append(time.perf_counter()))

    def fail() -> None:
        robot.stop_hang_s = STOP_HANG_S  # Stop() is an RPC to an arm that does not answer
        inject(robot)

    def submit(name: str) -> Callable[[], None]:
        def act() -> None:
            replies[name] = run.pipeline.commands.submit(name.split("_")[0], None, "test")

        return act

    def heal() -> None:
        robot.inject_fault(None)
        robot.stop_hang_s = 0.0

    run.arm_at(0.05)
    push(run, joystick, 0.1, X)
    run.at(FAULT_AT_S, fail)
    run.at(1.5, submit("disarm_early"))
    run.at(2.0, heal)
    run.at(2.2, submit("disarm_late"))
    if rearm:
        push(run, joystick, 2.6, REST)
        run.at(2.7, submit("arm_again"))
        push(run, joystick, 2.8, X)
    with run:
        run.run(4.0)
        robot.stop_hang_s = 0.0
    return RobotFailureRun(run, robot, wall, replies)


@pytest.mark.realtime  # the bounded stop() is timed in wall time
@pytest.mark.parametrize("kind", list(ROBOT_FAILURES))
def test_fm15_robot_error_faults_with_a_bounded_stop(kind: str) -> None:
    outcome = robot_failure_run(kind, rearm=False)
    run, replies = outcome.run, outcome.replies
    _, reason = ROBOT_FAILURES[kind]
    bound_s = run.daemon.config.safety.stop_call_timeout_s
    assert speed_at(run, FAULT_AT_S) > 0.05, "the arm was moving when the robot failed"
    fault = run.first(lambda s: s.status == "fault", FAULT_AT_S)
    assert fault.t == pytest.approx(FAULT_AT_S + TICK_S), "the fault is immediate (next tick)"
    assert fault.stop_reason == reason and f"fault:{reason}" in fault.reasons
    assert run.tap.stop_times() and run.tap.stop_times()[0] == pytest.approx(fault.t), "stop() at once"
    # The loop waited for the hanging stop() up to the bound, and no longer.
    fault_index = run.states.index(fault)
    wall_gaps_s = np.diff(outcome.tick_wall_s)
    # (Well under the 2 s hang: a loop that waited for it whole fails, a loaded machine does not.)
    assert bound_s <= wall_gaps_s[fault_index - 1] < 0.75 * STOP_HANG_S
    assert max(wall_gaps_s) < 0.75 * STOP_HANG_S
    # No further motion command: nothing but zeros (or nothing at all) after the failure.
    after_s = fault.t + TICK_S / 2
    assert all(not np.any(event.command_rad_s) for event in run.tap.sends(after_s))
    assert all(not any(s.joint_velocity_command) for s in run.between(after_s, 4.0))
    if kind == "send_error":
        # The failed adapter is not commanded again until the operator clears the fault (1.5 s);
        # from then on it gets zeros again (disarmed).
        sends_s = [e.t_s for e in run.tap.sends(FAULT_AT_S + TICK_S / 2)]
        assert [t for t in sends_s if t < 1.5] == [fault.t], "only the failed send"
        assert [t for t in sends_s if t > 1.5], "commanded again (zeros) once cleared"
    # Clearing is the operator's act: refused while the fault persists, accepted after; no re-arm.
    early, late = replies["disarm_early"].reply, replies["disarm_late"].reply
    if kind == "robot_fault":
        assert not early.accepted and early.reason == reason and early.status == "fault"
        assert all(s.status == "fault" for s in run.between(fault.t, 2.2))
    else:
        assert early.accepted and early.status == "disarmed"
    assert late.accepted and late.status == "disarmed"
    assert all(s.status == "disarmed" for s in run.between(2.2 + TICK_S, 4.0))
    assert not outcome.robot.active_command_rad_s.any()


@pytest.mark.realtime  # the bounded stop() thread gives up in wall time
@pytest.mark.parametrize(
    "kind",
    [
        "send_error",
        "read_error",
        "robot_fault",
    ],
)
def test_fm15_after_clearing_and_rearming_it_moves_again(kind: str) -> None:
    """After the fault is cleared and the operator arms again, what the state says is what the arm does."""
    outcome = robot_failure_run(kind, rearm=True)
    run = outcome.run
    assert outcome.replies["arm_again"].reply.accepted
    rearmed = run.between(2.8, 3.9)
    assert all(s.status == "armed" for s in rearmed)
    assert max(linear_speed(run, s) for s in rearmed) > 0.02, "the state shows motion"
    # Every command the state reports was sent to the robot, and the arm moves.
    sent = {event.t_s: event.command_rad_s for event in run.tap.sends(2.8, 3.9)}
    for state in rearmed:
        assert state.t in sent, f"the command of the tick at {state.t:.3f} s never reached the robot"
        np.testing.assert_array_equal(sent[state.t], state.joint_velocity_command)
    assert np.linalg.norm(effector(rearmed[-1]) - effector(rearmed[0])) > 0.01


# -- 16: SIGTERM mid-motion (a real process) -----------------------------------------------------------


@dataclass
class LiveDaemon:
    daemon: Bodylink
    config: Config
    config_path: Path
    record_path: Path


def start_daemon(folder: Path, name: str, **sections: Any) -> LiveDaemon:
    """``bodylink run --clock real`` with the loopback config, Zenoh on a free loopback port, recording."""
    record_path = folder / f"{name}.mcap"
    document: dict[str, Any] = {
        "zenoh": {"listen": [loopback_endpoint()]},
        "record": {"path": str(record_path), "flush_interval_s": 0.1},
        # Not what these tests are about: a busy test machine must not trip the loop watchdog.
        "safety": {"watchdog_timeout_s": REAL_CLOCK_WATCHDOG_TIMEOUT_S},
    }
    document = deep_merge(document, sections)
    config_path = write_config(folder / f"{name}.yaml", document)
    daemon = Bodylink("run", "--clock", "real", "--config", str(config_path), cwd=folder)
    return LiveDaemon(daemon, parse_config(document), config_path, record_path)


@pytest.mark.realtime  # a bodylink process on the real clock, signals
def test_fm16_sigterm_mid_motion_is_a_clean_stop(tmp_path: Path) -> None:
    live = start_daemon(tmp_path, "sigterm")  # the participant arms at 0.3 s
    try:
        wait_for_state(live.config, moving, "the arm moving", live.daemon, FIRST_STATE_S)
        sent_s = time.monotonic()
        live.daemon.process.send_signal(signal.SIGTERM)
        code = live.daemon.wait(5.0)
        exit_s = time.monotonic() - sent_s
    finally:
        log = live.daemon.stop()
    assert code == 0, log
    assert exit_s < 2.0, f"exit took {exit_s:.2f} s (systemd's TimeoutStopSec is 5 s)"
    assert "shutdown requested (SIGTERM): controlled stop" in log
    assert "armed -> stopping: shutdown" in log and "stopping -> disarmed: stopped:shutdown" in log
    recording = read_recording(live.record_path)
    assert recording.complete, recording.error
    assert any(moving(s) for s in recording.states), "the recording holds the motion"
    last = recording.states[-1]
    assert last.status == "disarmed" and last.stop_reason == "shutdown"
    assert not any(last.joint_velocity_command)
    stopping = [s for s in recording.states if s.status == "stopping"]
    assert stopping and stopping[-1].t - stopping[0].t <= 0.3, "cap speed to standstill within 300 ms"
    details = [event.detail for event in recording.events]
    assert "armed -> stopping: shutdown" in details and "stopping -> disarmed: stopped:shutdown" in details


@pytest.mark.realtime  # a bodylink process on the real clock, signals
def test_fm16_second_signal_stops_at_once(tmp_path: Path) -> None:
    # A slow controlled stop (a second from cap speed), so that the second signal lands in its ramp.
    live = start_daemon(tmp_path, "twice", safety={"stop_deceleration_rad_s2": 0.25})
    try:
        # Over 0.15 rad/s the ramp lasts 0.6 s or more: the check below leaves the second signal
        # 0.3 s to arrive (the log read through a pipe, a thread, a poll) and still cut it short.
        wait_for_state(live.config, moving_fast, "the arm over 0.15 rad/s", live.daemon, FIRST_STATE_S)
        live.daemon.process.send_signal(signal.SIGTERM)
        live.daemon.wait_for_log("shutdown requested (SIGTERM): controlled stop")
        sent_s = time.monotonic()
        live.daemon.process.send_signal(signal.SIGTERM)
        code = live.daemon.wait(5.0)
        exit_s = time.monotonic() - sent_s
    finally:
        log = live.daemon.stop()
    assert code == 0, log
    # Within systemd's TimeoutStopSec (5 s) with room for a loaded machine; that the stop was
    # immediate is read from the recording below, on the daemon's clock.
    assert exit_s < 3.0, f"exit took {exit_s:.2f} s after the second signal"
    assert "second shutdown request (SIGTERM): immediate stop" in log
    recording = read_recording(live.record_path)
    assert recording.complete, recording.error
    stopping = [s for s in recording.states if s.status == "stopping"]
    ramp_s = speed(stopping[0]) / live.config.safety.stop_deceleration_rad_s2
    assert stopping[-1].t - stopping[0].t < 0.5 * ramp_s, "the ramp was cut short, not finished"
    # (The zero command and the final state of an immediate stop: test_fm16_second_request_...)


@pytest.mark.parametrize("second_after_s", [0.0, 0.05], ids=["same_tick", "during_the_ramp"])
def test_fm16_second_request_sends_zero_and_records_the_stop(second_after_s: float) -> None:
    """In process, deterministic: SIGTERM then SIGINT, in the same tick or 50 ms into the ramp."""
    run = LoopRun.start(loopback_config("dual", safety={"stop_deceleration_rad_s2": 0.25}))
    run.arm_at(0.3)
    run.at(2.0, lambda: run.daemon.request_stop("SIGTERM"))
    run.at(2.0 + second_after_s, lambda: run.daemon.request_stop("SIGINT"))
    with run:
        run.run(10.0)
    assert speed_at(run, 2.0) > 0.02, "the arm was moving"
    assert run.states[-1].t < 2.2, "the loop ended at once"
    assert run.tap.events[-1].kind == "stop"
    # "A second signal: immediate zero + Stop()": a zero command, and the state/recording show it.
    sends = run.tap.sends(2.0 + second_after_s + TICK_S / 2)
    assert sends and not np.any(sends[-1].command_rad_s)
    last = run.states[-1]
    assert last.status == "fault" and last.stop_reason == "shutdown_immediate"
    assert not any(last.joint_velocity_command)


@pytest.mark.realtime  # a bodylink process on the real clock, signals
def test_fm16_signals_during_teardown_do_not_kill_the_daemon(tmp_path: Path) -> None:
    """systemd (or an impatient operator) repeats SIGTERM while the daemon is already shutting down."""
    live = start_daemon(tmp_path, "teardown")
    try:
        wait_for_state(live.config, moving, "the arm moving", live.daemon, FIRST_STATE_S)
        live.daemon.process.send_signal(signal.SIGTERM)
        live.daemon.wait_for_log("stopping -> disarmed: stopped:shutdown")
        # The loop has ended: keep signalling until the process is gone, so the teardown is covered.
        deadline_s = time.monotonic() + WAIT_S
        while live.daemon.process.poll() is None and time.monotonic() < deadline_s:
            with contextlib.suppress(ProcessLookupError):
                live.daemon.process.send_signal(signal.SIGTERM)
            time.sleep(0.001)
        code = live.daemon.wait()
    finally:
        log = live.daemon.stop()
    assert code == 0, f"exit status {code}\n{log}"
    assert read_recording(live.record_path).complete


# -- 17: a background task dies ------------------------------------------------------------------------


class DyingDeviceBody:
    """A body adapter with a device thread (like the NatNet receiver) that dies when told to."""

    THREAD_NAME = "fake-mocap-receiver"

    def __init__(self, inner: BodyPoseSource) -> None:
        self.inner = inner
        self.die = threading.Event()
        self.thread = threading.Thread(target=self._receive, name=self.THREAD_NAME, daemon=True)

    def open(self) -> None:
        self.inner.open()
        self.thread.start()

    def close(self) -> None:
        self.die.set()
        self.thread.join(WAIT_S)
        self.inner.close()

    def _receive(self) -> None:
        self.die.wait()
        raise ConnectionResetError("mocap socket reset by peer (injected)")

    def latest(self, now_s: float) -> PoseSample | None:
        return self.inner.latest(now_s)

    def health(self, now_s: float) -> str | None:
        return self.inner.health(now_s)


async def _dying_task() -> None:
    await asyncio.sleep(0)
    raise RuntimeError("state publisher crashed (injected)")


# The daemon's thread hook chains to pytest's, which warns about the (intended) thread death too.
@pytest.mark.realtime  # a device thread that dies, joined in wall time
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
@pytest.mark.parametrize("kind", ["device_thread", "asyncio_task"])
def test_fm17_background_death_is_a_fault_and_a_controlled_stop(
    kind: str, caplog: pytest.LogCaptureFixture
) -> None:
    run = LoopRun.start(loopback_config("dual"), body=DyingDeviceBody if kind == "device_thread" else None)
    die_at_s = 3.0
    if kind == "device_thread":
        body: DyingDeviceBody = run.body  # opened by the daemon: its thread runs
        name, message, where = body.THREAD_NAME, "ConnectionResetError: mocap socket reset", "_receive"

        def kill() -> None:
            body.die.set()
            body.thread.join(WAIT_S)  # dead before the next tick: the test stays deterministic

    else:
        name, message, where = "state-publisher", "RuntimeError: state publisher crashed", "_dying_task"

        def kill() -> None:
            task = asyncio.get_running_loop().create_task(_dying_task())
            run.daemon.background.watch(task, name)

    run.arm_at(0.3)
    run.at(die_at_s, kill)
    with caplog.at_level(logging.ERROR, logger="bodylink.safety"), run:
        run.run(4.0)
    reason = f"background_task_died:{name}"
    assert speed_at(run, die_at_s) > 0.02, "the arm was moving"
    assert run.statuses(die_at_s) == ["armed", "stopping", "fault"]
    stopping = [s for s in run.states if s.status == "stopping"]
    assert stopping[0].t - die_at_s <= 3.5 * TICK_S and stopping[0].stop_reason == reason
    # A controlled stop: the command ramps down, then exactly zero and stop().
    speeds = [float(np.max(np.abs(s.joint_velocity_command))) for s in stopping]
    assert len(speeds) >= 2 and all(b < a for a, b in itertools.pairwise(speeds) if a > 0)
    fault = run.first(lambda s: s.status == "fault", die_at_s)
    assert fault.stop_reason == reason and f"fault:{reason}" in fault.reasons
    assert not any(fault.joint_velocity_command)
    assert any(t == pytest.approx(fault.t) for t in run.tap.stop_times()), "stop() when the ramp ends"
    assert all(not any(s.joint_velocity_command) for s in run.between(fault.t, 4.0))
    assert_final_limits(run, run.states)
    # The traceback is in the log.
    logged = [r.getMessage() for r in caplog.records if f"background work {name!r} died" in r.getMessage()]
    assert len(logged) == 1, [r.getMessage() for r in caplog.records]
    assert message in logged[0] and "Traceback (most recent call last)" in logged[0] and where in logged[0]


# -- 18: wall-clock jumps -------------------------------------------------------------------------------


class WallClock:
    """``time.time`` / ``time.time_ns`` that jump when told to (NTP stepping, a suspend/resume)."""

    def __init__(self) -> None:
        self.offset_s = 0.0
        self._time = time.time
        self._time_ns = time.time_ns

    def time(self) -> float:
        return self._time() + self.offset_s

    def time_ns(self) -> int:
        return self._time_ns() + int(self.offset_s * 1e9)

    def jump(self, by_s: float) -> Callable[[], None]:
        def act() -> None:
            before = time.time()
            self.offset_s += by_s
            assert time.time() - before == pytest.approx(by_s, abs=1.0), "the patch is in force"

        return act


HOURS = 3600.0


def fingerprint(states: list[StateMessage]) -> list[tuple[Any, ...]]:
    return [
        (s.t, s.status, s.reasons, s.stop_reason, s.sources.body.age_s, s.joint_velocity_command, s.target)
        for s in states
    ]


def stale_body_run(wall: WallClock | None) -> list[tuple[Any, ...]]:
    """The participant moves the arm; the body stream pauses at 2.0 s (a stale-body stop)."""
    run = LoopRun.start(loopback_config("dual"), body=ScriptedBody)
    body: ScriptedBody = run.body
    run.arm_at(0.3)

    def pause() -> None:
        body.frozen = True

    run.at(2.0, pause)
    if wall is not None:
        run.at(1.0, wall.jump(3 * HOURS))
        run.at(1.9, wall.jump(-5 * HOURS))  # stepped back, just before the pause
        run.at(2.04, wall.jump(24 * HOURS))  # a resume from suspend while the sample ages
    with run:
        run.run(3.0)
    first_stale = run.first(lambda s: s.status != "armed", 2.0)
    assert first_stale.stop_reason == "body_stale"
    return fingerprint(run.states)


def test_fm18_wall_clock_jumps_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    reference = stale_body_run(None)
    wall = WallClock()
    monkeypatch.setattr(time, "time", wall.time)
    monkeypatch.setattr(time, "time_ns", wall.time_ns)
    jumped = stale_body_run(wall)
    assert wall.offset_s == 22 * HOURS
    assert jumped == reference, "the same run, tick for tick, status for status"


@dataclass
class StaleStop:
    """What a real-clock run shows of its stale-joystick stop.

    Attributes:
        delay_s: wall time from the last report to the stale stop's tick [s].
        age_before_s: the joystick's age in the state before the stop [s].
        age_at_s: the joystick's age in the stop's state [s].
        statuses: the statuses of the run, each change once.
    """

    delay_s: float
    age_before_s: float
    age_at_s: float
    statuses: list[str]


def real_clock_stale_stop(wall: WallClock | None) -> StaleStop:
    """Real clock: the stick held, then its reports stop at 0.4 s (with a wall jump then)."""
    config = loopback_config(
        "joystick", task={"enabled": False}, safety={"watchdog_timeout_s": REAL_CLOCK_WATCHDOG_TIMEOUT_S}
    )
    clock = MonotonicClock(config.loop.spin_s)
    daemon = Daemon(config, clock, create_adapter=wrapping(joystick=ScriptedJoystick))
    joystick: ScriptedJoystick = live_inputs(daemon).joystick
    joystick.override = REST
    states: list[StateMessage] = []
    daemon.pipeline.displays.append(states.append)
    start_s = daemon.clock.now()
    frozen_at: list[float] = []
    done: set[str] = set()

    def on_tick(now_s: float) -> None:
        elapsed_s = now_s - start_s
        if elapsed_s >= 0.05 and "arm" not in done:
            done.add("arm")
            daemon.pipeline.request_arm("test")
        if elapsed_s >= 0.1 and "push" not in done:
            done.add("push")
            joystick.override = X
        if elapsed_s >= 0.4 and "freeze" not in done:
            done.add("freeze")
            joystick.frozen = True
            frozen_at.append(now_s)
            if wall is not None:
                wall.jump(6 * HOURS)()

    with daemon:
        asyncio.run(daemon.run(0.7, on_tick=on_tick))
    last_report_s = frozen_at[0]
    index = next(k for k, s in enumerate(states) if s.t > last_report_s and s.status != "armed")
    before, stale = states[index - 1], states[index]
    assert stale.stop_reason == "joystick_stale"
    assert before.sources.joystick.age_s is not None and stale.sources.joystick.age_s is not None
    statuses = [s.status for s in states]
    changes = [b for a, b in zip([None, *statuses], statuses, strict=False) if a != b]
    return StaleStop(
        stale.t - last_report_s, before.sources.joystick.age_s, stale.sources.joystick.age_s, changes
    )


@pytest.mark.realtime  # real clock
def test_fm18_real_clock_timeouts_ignore_wall_jumps(monkeypatch: pytest.MonkeyPatch) -> None:
    decelerate_s = Config().inputs.joystick_age_limits.decelerate_s
    reference = real_clock_stale_stop(None)
    wall = WallClock()
    monkeypatch.setattr(time, "time", wall.time)
    monkeypatch.setattr(time, "time_ns", wall.time_ns)
    jumped = real_clock_stale_stop(wall)
    for stop in (reference, jumped):
        # The rule, exactly, on the daemon's clock: the stop comes at the first tick whose age is
        # over decelerate_s (a wall-clock age would be 0 or hours off).
        assert stop.age_before_s <= decelerate_s < stop.age_at_s, stop
        # In wall time, bounded loosely: a late tick on a loaded machine only delays it.
        assert decelerate_s <= stop.delay_s < decelerate_s + 1.0, stop
    assert jumped.statuses == reference.statuses == ["disarmed", "armed", "stopping", "disarmed"]


# -- 19: damaged recordings ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def daemon_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[StateMessage]]:
    """A closed recording of a loopback daemon run (armed at 0.3 s, moving, the run's own stop)."""
    path = tmp_path_factory.mktemp("fm19") / "run.mcap"
    run = LoopRun.start(loopback_config("dual", record={"path": str(path), "flush_interval_s": 0.1}))
    run.arm_at(0.3)
    with run:
        run.run(3.0)
    recording = read_recording(path)
    assert recording.complete, recording.error
    assert [s.seq for s in recording.states] == [s.seq for s in run.states]
    assert any(moving(s) for s in recording.states)
    return path, list(recording.states)


def record_info(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(["record-info", str(path)])
    return code, capsys.readouterr().out


@pytest.mark.realtime  # a bodylink process
def test_fm19_damaged_daemon_recording_is_read_to_the_first_bad_record(
    tmp_path: Path, daemon_recording: tuple[Path, list[StateMessage]], capsys: pytest.CaptureFixture[str]
) -> None:
    clean_path, states = daemon_recording
    data = clean_path.read_bytes()
    code, text = record_info(clean_path, capsys)
    assert code == 0 and "INCOMPLETE" not in text
    damaged: dict[str, bytes] = {
        f"cut_at_{fraction}": data[: int(len(data) * fraction)] for fraction in (0.1, 0.35, 0.6, 0.85)
    }
    damaged["cut_before_the_magic"] = data[:-1]
    middle = len(data) // 2
    damaged["flipped_bytes"] = (
        data[:middle] + bytes(b ^ 0x5A for b in data[middle : middle + 16]) + data[middle + 16 :]
    )
    damaged["zeroed_block"] = data[:middle] + bytes(512) + data[middle + 512 :]
    for name, content in damaged.items():
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(content)
        read = read_recording(path)
        assert not read.complete and read.error is not None, name
        assert read.error_offset is not None and read.error_offset <= len(content), name
        if name.startswith(("flipped", "zeroed")):
            assert read.error_offset <= middle, (name, read.error_offset)
        # A prefix of what was recorded, never a wrong message.
        assert list(read.states) == states[: len(read.states)], name
        if name != "cut_before_the_magic":
            assert len(read.states) < len(states), name
        code, text = record_info(path, capsys)
        assert code == EXIT_FAILURE, (name, text)
        assert "INCOMPLETE" in text and f"byte {read.error_offset}" in text, (name, text)
    # The installed command says the same.
    result = subprocess.run(
        [str(BODYLINK), "record-info", str(tmp_path / "cut_at_0.6.mcap")],
        capture_output=True,
        text=True,
        timeout=COMMAND_S,
    )
    assert result.returncode == EXIT_FAILURE and "INCOMPLETE" in result.stdout, result


def test_fm19_a_crash_loses_at_most_one_flush_interval(tmp_path: Path) -> None:
    """The file as the OS holds it at chosen ticks of a running daemon: what a kill -9 then leaves."""
    path = tmp_path / "crash.mcap"
    interval_s = 0.1
    run = LoopRun.start(loopback_config("dual", record={"path": str(path), "flush_interval_s": interval_s}))
    run.arm_at(0.3)
    snapshots: list[tuple[float, bytes]] = []

    def snapshot() -> None:
        snapshots.append((run.daemon.clock.now(), path.read_bytes()))

    for k in range(1, 25):
        run.at(0.123 * k, snapshot)
    with run:
        run.run(3.0)
    assert len(snapshots) == 24
    behind = []
    for k, (now_s, content) in enumerate(snapshots):
        copy = tmp_path / f"crash_{k}.mcap"
        copy.write_bytes(content)
        read = read_recording(copy)
        assert not read.complete
        assert [s.seq for s in read.states] == [s.seq for s in run.states[: len(read.states)]]
        assert read.states, f"nothing on disk at t={now_s:.3f} s"
        newest_s = read.states[-1].t
        assert newest_s >= now_s - interval_s - TICK_S, f"lost {now_s - newest_s:.3f} s at t={now_s:.3f} s"
        behind.append(now_s - newest_s)
    assert max(behind) > TICK_S, "the recorder buffers between flushes (else this shows nothing)"


# -- 20: restart loop: a kill -9 mid-motion, then a restart ------------------------------------------------


@dataclass
class KilledDaemon:
    folder: Path
    config: Config
    config_path: Path
    last_state_seen: StateMessage
    recording: Path  # a copy of the killed run's recording, as it was left


@pytest.fixture(scope="module")
def killed_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[KilledDaemon]:
    """``bodylink run`` (no participant arming), armed with ``bodylink arm``, moving, then SIGKILL."""
    folder = tmp_path_factory.mktemp("fm20")
    live = start_daemon(folder, "restart", simulated_operator={"arm_after_s": None})
    try:
        first = wait_for_state(live.config, lambda s: True, "the first state", live.daemon, FIRST_STATE_S)
        assert first.status == "disarmed" and not any(first.joint_velocity_command)
        armed = subprocess.run(
            [str(BODYLINK), "arm", "--config", str(live.config_path)],
            cwd=folder,
            capture_output=True,
            text=True,
            timeout=COMMAND_S,
        )
        assert armed.returncode == 0 and armed.stdout.strip() == "armed", armed
        last = wait_for_state(live.config, moving, "the arm moving", live.daemon)
        live.daemon.process.send_signal(signal.SIGKILL)
        assert live.daemon.wait() == -signal.SIGKILL
        copy = folder / "killed.mcap"
        shutil.copyfile(live.record_path, copy)
    finally:
        live.daemon.stop()
    yield KilledDaemon(folder, live.config, live.config_path, last, copy)


@pytest.mark.realtime  # a bodylink process on the real clock, killed
def test_fm19_sigkill_keeps_the_recording_up_to_one_flush_interval(killed_daemon: KilledDaemon) -> None:
    read = read_recording(killed_daemon.recording)
    assert not read.complete and read.error is not None and "not closed" in read.error
    assert read.error_offset == os.path.getsize(killed_daemon.recording)
    assert [s.seq for s in read.states] == list(
        range(read.states[0].seq, read.states[0].seq + len(read.states))
    )
    assert any(s.status == "armed" for s in read.states)
    # The kill came after the last state seen on Zenoh: the file holds everything up to one flush
    # interval (plus scheduling slack) before it.
    flush_s = killed_daemon.config.record.flush_interval_s
    assert read.states[-1].t >= killed_daemon.last_state_seen.t - flush_s - 0.1


@pytest.mark.realtime  # bodylink processes on the real clock
def test_fm20_restart_after_sigkill_starts_disarmed(killed_daemon: KilledDaemon) -> None:
    import zenoh

    restarted = Bodylink(
        "run", "--clock", "real", "--config", str(killed_daemon.config_path), cwd=killed_daemon.folder
    )
    received: list[StateMessage] = []
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        with lock:
            received.append(decode_state(sample.payload.to_bytes()))

    endpoint = killed_daemon.config.zenoh.listen[0]
    try:
        session: Any = zenoh.open(hermetic_config(connect=[endpoint]))
        try:
            subscriber: Any = session.declare_subscriber("bodylink/state", on_sample)
            wait_until(lambda: bool(received), "the restarted daemon's first state", FIRST_STATE_S)
            first_s = received[0].t
            wait_until(lambda: received[-1].t - first_s >= 2.0, "2 s of states", WAIT_S)
            subscriber.undeclare()
        finally:
            session.close()
        status = subprocess.run(
            [str(BODYLINK), "status", "--config", str(killed_daemon.config_path)],
            capture_output=True,
            text=True,
            timeout=COMMAND_S,
        )
    finally:
        log = restarted.stop()
    with lock:
        states = list(received)
    assert len(states) > 200, "the daemon publishes every tick"
    assert all(s.status == "disarmed" for s in states), {s.status for s in states}
    assert all(not any(s.joint_velocity_command) for s in states)
    assert all(s.stop_reason is None for s in states), "a restart starts clean, not latched"
    positions = np.array([s.effector_position_in_world for s in states])
    assert np.ptp(positions, axis=0).max() < 1e-9, "no motion without an explicit arm"
    assert status.returncode == 0 and status.stdout.startswith("disarmed"), status
    assert restarted.process.returncode == 0, log
    assert "-> armed" not in log


def test_fm20_fresh_daemon_stops_the_arm_and_stays_still(monkeypatch: pytest.MonkeyPatch) -> None:
    """In process: the arm is still running the last command of a crashed daemon (a Kinova does)."""
    created: list[FakeRobot] = []
    real_create = fake_robot.create

    def still_moving(config: Any, context: Any) -> FakeRobot:
        robot = real_create(config, context)
        robot.send_joint_velocities(np.full(robot.description.joint_count, 0.2), context.now_s())
        robot.read_feedback(context.now_s())  # the old command is in force
        assert robot.active_command_rad_s.any()
        created.append(robot)
        return robot

    monkeypatch.setattr(fake_robot, "create", still_moving)
    # An arm without lag or latency: it stops the instant it is told to (nothing coasts).
    robot_section = {"adapter": {"kind": "fake", "lag_s": 0.0, "latency_s": 0.0}}
    run = LoopRun.start(loopback_config("dual", robot=robot_section, simulated_operator={"arm_after_s": 1.0}))
    robot = created[0]
    assert robot.stops_received == 1 and not robot.active_command_rad_s.any(), "stop() before the loop"
    assert run.states == []
    with run:
        run.run(2.0)
    before_arm = [s for s in run.states if s.t < 1.0]
    assert before_arm and all(s.status == "disarmed" for s in before_arm)
    assert all(not np.any(command) for command in run.tap.commands(until_s=1.0))
    assert np.ptp(np.array([s.joint_positions for s in before_arm]), axis=0).max() < 1e-12
    armed = run.first(lambda s: s.status == "armed")
    assert armed.t >= 1.0, "only the participant's arm request (at 1 s) arms it"
