#!/usr/bin/env python3
"""Stop figures of the loopback backend: how fast, and how far, the arm stops.

Two measurements, each against a baseline taken in the same run (these machines are shared and
noisy; only figures of one run compare):

1. **Body tracking lost** (in process, simulated clock, body mode, the participant reaching
   targets): at a chosen instant the body source stops delivering new samples. Measured: the
   time from the last fresh body sample to the first exactly-zero command, the effector's
   travel from that sample until the fake arm is at rest (its own lag and latency included), and
   the largest change of any joint's command between two consecutive ticks from the last armed
   command to the zero (a ramp aimed at the zero deadline: the ramp's own per-tick decrement; a cut
   at the deadline would show as a step of the speed left), with the count of stops that were cut.
   Baseline: an operator ``stop`` command at the same instant of the same run (time to zero,
   travel, largest step at the normal stop deceleration).
2. **SIGTERM** (a real ``bodylink run --clock real`` process on the loopback backend, Zenoh on a
   free loopback port, recording on): while the arm moves, SIGTERM. Measured: the time from the
   signal to the process exit (status 0), to the first zero command in the recording, and the
   effector's travel in the recording after the signal. Baseline: SIGTERM to a disarmed daemon
   (the shutdown alone).

    python scripts/bench_stop.py --json
    python scripts/bench_stop.py --losses 20 --signals 8
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from adapters.base import PoseSample
from apps.commands.client import read_state
from daemon.clock import SimulatedClock
from daemon.config import Config, parse_config
from daemon.record import read_recording
from daemon.runtime import Daemon

TICK_S = 0.005
REST_RAD_S = 1e-4  # the fake arm counts as at rest below this joint speed on every joint


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _stats(values: list[float], scale: float = 1.0, digits: int = 1) -> dict[str, float]:
    array = np.asarray(values) * scale
    return {
        "median": round(float(np.median(array)), digits),
        "p99": round(float(np.percentile(array, 99)), digits),
        "max": round(float(np.max(array)), digits),
    }


class _FrozenBody:
    """Wraps the body source: after ``freeze()``, the last sample is all it ever returns."""

    def __init__(self, source: Any) -> None:
        self.source = source
        self.frozen: PoseSample | None = None
        self.is_frozen = False

    def freeze(self, now_s: float) -> PoseSample | None:
        self.frozen = self.source.latest(now_s)
        self.is_frozen = True
        return self.frozen

    def latest(self, now_s: float) -> PoseSample | None:
        return self.frozen if self.is_frozen else self.source.latest(now_s)

    def health(self, now_s: float) -> str | None:
        health: str | None = self.source.health(now_s)
        return health

    def open(self) -> None: ...

    def close(self) -> None: ...


def _one_stop(loss_at_s: float, how: str) -> dict[str, float]:
    """Run body mode until ``loss_at_s``, then lose the body (or send ``stop``); measure to rest."""
    config = parse_config({"zenoh": {"enabled": False}, "control": {"mode": "body"}}, "<bench>")
    clock = SimulatedClock()
    with Daemon(config, clock) as daemon:
        pipeline = daemon.pipeline
        body = _FrozenBody(pipeline.inputs.body)  # type: ignore[attr-defined]
        pipeline.inputs.body = body  # type: ignore[attr-defined]
        k = 0

        def tick() -> Any:
            nonlocal k
            state = pipeline.step(k * TICK_S)
            k += 1
            clock.advance(TICK_S)
            return state

        state = tick()
        while k * TICK_S < loss_at_s:
            state = tick()
        if state.status != "armed":
            raise RuntimeError(f"not armed at {loss_at_s} s: {state.status} {state.reasons}")
        speed_m_s = float(
            np.linalg.norm(
                (daemon.model.effector_pose_and_jacobian(np.array(state.joint_positions))[1]
                 @ np.array(state.joint_velocity_command))[:3]
            )
        )
        if how == "body_lost":
            sample = body.freeze(k * TICK_S)
            assert sample is not None
            start_s = sample.receive_time_s
        else:
            pipeline.commands.submit("stop", None, "bench")
            start_s = k * TICK_S
        start_position = np.array(state.effector_position_in_world)
        cuts_before = pipeline.stop_cuts
        previous_command = np.array(state.joint_velocity_command)
        largest_step_rad_s = 0.0
        zero_at_s: float | None = None
        travel_m = 0.0
        previous = start_position
        robot = daemon.robot
        for _ in range(2000):
            state = tick()
            position = np.array(state.effector_position_in_world)
            travel_m += float(np.linalg.norm(position - previous))
            previous = position
            if zero_at_s is None:
                command = np.array(state.joint_velocity_command)
                largest_step_rad_s = max(largest_step_rad_s, float(np.abs(command - previous_command).max()))
                previous_command = command
                if not command.any():
                    zero_at_s = state.t
            feedback = robot.read_feedback(k * TICK_S)
            if zero_at_s is not None and np.all(np.abs(feedback.velocities_rad_s) < REST_RAD_S):
                break
        assert zero_at_s is not None and state.status == "disarmed", state.status
        return {
            "to_zero_s": zero_at_s - start_s,
            "travel_m": travel_m,
            "speed_m_s": speed_m_s,
            "largest_step_rad_s": largest_step_rad_s,
            "cut": float(pipeline.stop_cuts > cuts_before),
        }


def bench_body_loss(count: int) -> dict[str, Any]:
    instants = np.linspace(1.5, 12.0, count)
    lost = [_one_stop(float(t), "body_lost") for t in instants]
    commanded = [_one_stop(float(t), "operator_stop") for t in instants]
    return {
        "runs": count,
        "effector_speed_at_loss_mm_s": _stats([r["speed_m_s"] for r in lost], 1e3),
        "last_fresh_sample_to_zero_command_ms": _stats([r["to_zero_s"] for r in lost], 1e3),
        "travel_after_last_sample_mm": _stats([r["travel_m"] for r in lost], 1e3, 2),
        "stale_stop_largest_command_step_rad_s": _stats([r["largest_step_rad_s"] for r in lost], 1.0, 4),
        "stale_stops_cut": int(sum(r["cut"] for r in lost)),
        "baseline_operator_stop_to_zero_command_ms": _stats([r["to_zero_s"] for r in commanded], 1e3),
        "baseline_operator_stop_travel_mm": _stats([r["travel_m"] for r in commanded], 1e3, 2),
        "baseline_operator_stop_largest_command_step_rad_s": _stats(
            [r["largest_step_rad_s"] for r in commanded], 1.0, 4
        ),
    }


def _signal_run(folder: Path, armed: bool, index: int) -> dict[str, float]:
    port = _free_port()
    record = folder / f"run{index}.mcap"
    document = {
        "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]},
        "record": {"path": str(record), "flush_interval_s": 0.2},
        "simulated_operator": {"arm_after_s": 0.3 if armed else None},
    }
    config_path = folder / f"run{index}.yaml"
    config_path.write_text(yaml.safe_dump(document), encoding="utf-8")
    config: Config = parse_config(document, str(config_path))
    process = subprocess.Popen(
        [sys.executable, "-m", "apps.cli", "run", "--clock", "real", "--config", str(config_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            state = read_state(config.zenoh, timeout_s=0.5)
            if state is None:
                continue
            moving = max(abs(v) for v in state.joint_velocity_command) > 0.1
            if (armed and state.status == "armed" and moving) or (not armed and state.t > 0.0):
                break
        else:
            raise RuntimeError("the daemon never reached the state to signal in")
        sent_s = time.monotonic()
        process.send_signal(signal.SIGTERM)
        code = process.wait(timeout=10.0)
        exited_s = time.monotonic()
    finally:
        if process.poll() is None:
            process.kill()
        process.wait()
    if code != 0:
        raise RuntimeError(f"exit status {code}: {process.stderr.read() if process.stderr else ''}")
    recording = read_recording(record)
    after = [s for s in recording.states if s.t >= sent_s]
    positions = np.array([s.effector_position_in_world for s in after]) if after else np.zeros((1, 3))
    travel_m = float(np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1))) if len(after) > 1 else 0.0
    zero = next((s.t for s in after if not any(s.joint_velocity_command)), exited_s)
    return {
        "to_exit_s": exited_s - sent_s,
        "to_zero_command_s": zero - sent_s,
        "travel_m": travel_m,
        "complete": float(recording.complete and bool(after) and after[-1].status == "disarmed"),
    }


def bench_sigterm(count: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as folder:
        moving = [_signal_run(Path(folder), True, i) for i in range(count)]
        idle = [_signal_run(Path(folder), False, count + i) for i in range(max(2, count // 2))]
    return {
        "runs": count,
        "sigterm_to_exit_ms": _stats([r["to_exit_s"] for r in moving], 1e3),
        "sigterm_to_zero_command_ms": _stats([r["to_zero_command_s"] for r in moving], 1e3),
        "travel_after_sigterm_mm": _stats([r["travel_m"] for r in moving], 1e3, 2),
        "recordings_complete_and_disarmed": int(sum(r["complete"] for r in moving)),
        "baseline_disarmed_sigterm_to_exit_ms": _stats([r["to_exit_s"] for r in idle], 1e3),
    }


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--losses", type=int, default=20, help="body-loss instants to measure")
    parser.add_argument("--signals", type=int, default=8, help="SIGTERM runs to measure")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    result = {"body_loss": bench_body_loss(args.losses), "sigterm": bench_sigterm(args.signals)}
    if args.json:
        print(json.dumps(result))
    else:
        print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
