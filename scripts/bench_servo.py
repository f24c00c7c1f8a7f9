#!/usr/bin/env python3
"""Servo tick cost: the damped pseudo-inverse beside the QP servo, in the same run.

One tick of each is what the control stage computes for the servo: the effector's pose and Jacobian
from the joints, then the servo (for the QP: the arm points' positions and Jacobians, the problem and
the solve). The Gen3 follows targets 15 cm around its start, two keep-out boxes fixed in W in the way
(one the effector must slide along, one beside the elbow), one box attached to the participant's body
beside the effector (the body swaying 1 cm at 0.3 Hz, so the box moves) and three arm points
(effector, wrist, elbow); the
arm integrates the QP's command (the fake arm's rule), and both servos are timed on the same joint
states, interleaved, so that the machine's noise falls on both alike.

    python scripts/bench_servo.py --json
    python scripts/bench_servo.py --ticks 4000
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from bench_output import print_figures

from common.rotations import RigidPose
from daemon.config.models import Config
from daemon.control.qp_servo import QpServo, Solved
from daemon.control.resolved_rate import resolved_rate
from daemon.control.robot_model import RobotModel
from daemon.limit.output_limiter import OutputLimits

TICK_S = 0.005
TARGET_EVERY = 400  # ticks (2 s) per target
# The participant in front of the arm, facing it (its x axis along -x of W), as in the loopback backend.
BODY_OFFSET_M = np.array([0.94, 0.25, 0.19])  # thorax minus the effector's start position, in W
FACING = np.diag([-1.0, -1.0, 1.0])
SWAY_M, SWAY_HZ = 0.01, 0.3


def _body_pose(start_m: np.ndarray, t_s: float) -> RigidPose:
    sway = SWAY_M * np.sin(2.0 * np.pi * SWAY_HZ * t_s)
    return RigidPose(start_m + BODY_OFFSET_M + np.array([sway, sway, 0.0]), FACING)


def _config(model: RobotModel) -> Config:
    x, y, z = model.effector_pose(model.start_joint_positions_rad).position.tolist()
    boxes = [
        {"min_m": [x + 0.10, y - 0.10, z - 0.10], "max_m": [x + 0.14, y + 0.10, z + 0.10]},
        {"min_m": [x - 0.45, y + 0.12, z + 0.10], "max_m": [x - 0.25, y + 0.30, z + 0.40]},
    ]
    # The body box, in E_H: with the body at rest it spans [x - 0.1, x + 0.1] x [y - 0.25, y - 0.13] x
    # [z - 0.1, z + 0.05] in W, beside the effector (FACING turns x and y).
    bx, by, bz = BODY_OFFSET_M.tolist()
    body_box = {"min_m": [bx - 0.1, by + 0.13, -bz - 0.1], "max_m": [bx + 0.1, by + 0.25, -bz + 0.05]}
    return Config.model_validate(
        {
            "control": {"solver": "qp", "qp": {"body_boxes": [body_box]}},
            "safety": {"keep_out_boxes_in_world": boxes},
        }
    )


def run(ticks: int) -> dict[str, float]:
    model = RobotModel("gen3")
    config = _config(model)
    limits = OutputLimits.from_config(config, model)
    servo = QpServo.from_config(config, model, limits.servo_limits, limits.allowed_space.keep_out)
    control = config.control
    q = model.start_joint_positions_rad
    start = model.effector_pose(q)
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(ticks // TARGET_EVERY + 1, 3))
    targets = start.position + 0.15 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    command = np.zeros(model.joint_count)
    dls_s: list[float] = []
    qp_s: list[float] = []
    # The thread's CPU time too: on a shared machine the wall time's p99 is mostly the scheduler
    # (another process preempting the tick), which the CPU time leaves out.
    dls_cpu_s: list[float] = []
    qp_cpu_s: list[float] = []
    iterations: list[int] = []
    solved_by: list[str] = []
    failures: dict[str, int] = {}
    body_box_ticks = 0
    for k in range(ticks):
        target = targets[k // TARGET_EVERY]
        body = _body_pose(start.position, k * TICK_S)
        started, started_cpu = time.perf_counter(), time.thread_time()
        pose, jacobian = model.effector_pose_and_jacobian(q)
        resolved_rate(
            pose,
            jacobian,
            target,
            start.rotation,
            control.gain_per_s,
            control.damping,
            limits.servo_limits,
            q,
        )
        dls_s.append(time.perf_counter() - started)
        dls_cpu_s.append(time.thread_time() - started_cpu)
        started, started_cpu = time.perf_counter(), time.thread_time()
        pose, jacobian = model.effector_pose_and_jacobian(q)
        result = servo.step(pose, jacobian, target, start.rotation, q, command, TICK_S, body)
        qp_s.append(time.perf_counter() - started)
        qp_cpu_s.append(time.thread_time() - started_cpu)
        if isinstance(result, Solved):
            command = result.joint_velocities_rad_s
            iterations.append(result.iterations)
            solved_by.append(result.solved_by)
            body_box_ticks += any(name.startswith("body_box:") for name in result.active)
        else:
            failures[result.reason] = failures.get(result.reason, 0) + 1
            command = np.zeros(model.joint_count)
        q = q + command * TICK_S
    dls_us, qp_us = np.array(dls_s) * 1e6, np.array(qp_s) * 1e6
    dls_cpu_us, qp_cpu_us = np.array(dls_cpu_s) * 1e6, np.array(qp_cpu_s) * 1e6
    figures = {
        "ticks": float(ticks),
        "dls_tick_us_p50": float(np.percentile(dls_us, 50)),
        "dls_tick_us_p99": float(np.percentile(dls_us, 99)),
        "qp_tick_us_p50": float(np.percentile(qp_us, 50)),
        "qp_tick_us_p99": float(np.percentile(qp_us, 99)),
        "dls_cpu_us_p50": float(np.percentile(dls_cpu_us, 50)),
        "dls_cpu_us_p99": float(np.percentile(dls_cpu_us, 99)),
        "qp_cpu_us_p50": float(np.percentile(qp_cpu_us, 50)),
        "qp_cpu_us_p99": float(np.percentile(qp_cpu_us, 99)),
        # ProxQP's iterations on the ticks it solved.
        "qp_iterations_p99": float(np.percentile([i for i in iterations if i], 99))
        if any(iterations)
        else 0.0,
        # How each tick was solved: the free minimiser met every constraint (no solve), the
        # certified active-set shortcut, or ProxQP.
        "qp_unconstrained_share": solved_by.count("free") / ticks,
        "qp_active_set_share": solved_by.count("active_set") / ticks,
        "qp_proxqp_share": solved_by.count("proxqp") / ticks,
        # Ticks where the body box's row bound the solution.
        "qp_body_box_active_share": body_box_ticks / ticks,
    }
    figures.update({f"qp_failures_{reason}": float(count) for reason, count in sorted(failures.items())})
    figures["p50_ratio"] = figures["qp_tick_us_p50"] / figures["dls_tick_us_p50"]
    figures["p99_ratio"] = figures["qp_tick_us_p99"] / figures["dls_tick_us_p99"]
    figures["cpu_p50_ratio"] = figures["qp_cpu_us_p50"] / figures["dls_cpu_us_p50"]
    figures["cpu_p99_ratio"] = figures["qp_cpu_us_p99"] / figures["dls_cpu_us_p99"]
    return {key: round(value, 2) for key, value in figures.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=4000, help="ticks of each servo (default 4000: 20 s)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = parser.parse_args()
    figures = run(args.ticks)
    print_figures(figures, args.json)


if __name__ == "__main__":
    main()
