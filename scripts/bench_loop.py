#!/usr/bin/env python3
"""Benchmark of the control loop: per-tick compute time and real-time tick precision.

Measures, in one run (these machines are shared and noisy: compare figures of the same run):

- the compute time of one ``ControlPipeline.step()`` on the Gen3 with the loopback fakes, against a
  baseline of Pinocchio's forward kinematics + Jacobian alone (the floor of any servo tick);
- the real-time loop (``run_fixed_rate`` on ``MonotonicClock``, the full step, state published on
  Zenoh over loopback) at 200 Hz and 1 kHz: start lateness p50/p99, missed ticks, the process CPU
  share; and the same loop with an empty step as the scheduler baseline.

    python scripts/bench_loop.py --json          # one JSON object on stdout
    python scripts/bench_loop.py --seconds 20    # longer real-time runs, human-readable
"""

from __future__ import annotations

import argparse
import asyncio
import json
import resource
import socket
import sys
import time
from typing import Any

import numpy as np

from daemon.clock import MonotonicClock, SimulatedClock
from daemon.config import Config, parse_config
from daemon.loop import LoopStats, run_fixed_rate
from daemon.runtime import Daemon


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _config(rate_hz: float, zenoh: bool) -> Config:
    return parse_config(
        {
            "loop": {"rate_hz": rate_hz},
            "zenoh": {"enabled": zenoh, "listen": [f"tcp/127.0.0.1:{_free_port()}"]},
        },
        "<bench>",
    )


def _percentiles_us(samples_s: np.ndarray) -> tuple[float, float]:
    p50, p99 = np.percentile(samples_s * 1e6, [50, 99])
    return round(float(p50), 1), round(float(p99), 1)


def bench_step(ticks: int) -> dict[str, float]:
    """Per-tick compute time of step() on the simulated clock, and the FK + Jacobian baseline."""
    clock = SimulatedClock()
    with Daemon(_config(200.0, zenoh=False), clock) as daemon:
        pipeline, period_s = daemon.pipeline, 1.0 / 200.0
        for _ in range(200):  # warm-up: first ticks build the link and the trial
            clock.advance(period_s)
            pipeline.step(clock.now())
        durations = np.empty(ticks)
        for i in range(ticks):
            clock.advance(period_s)
            start = time.perf_counter()
            pipeline.step(clock.now())
            durations[i] = time.perf_counter() - start
        model = daemon.model
        angles = model.start_joint_positions_rad
        baseline = np.empty(ticks)
        for i in range(ticks):
            start = time.perf_counter()
            model.effector_pose_and_jacobian(angles)
            baseline[i] = time.perf_counter() - start
    p50, p99 = _percentiles_us(durations)
    b50, b99 = _percentiles_us(baseline)
    return {
        "tick_compute_us_p50": p50,
        "tick_compute_us_p99": p99,
        "baseline_fk_jacobian_us_p50": b50,
        "baseline_fk_jacobian_us_p99": b99,
    }


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


async def _real_time_run(rate_hz: float, seconds: float, full_step: bool) -> tuple[LoopStats, float]:
    clock = MonotonicClock(spin_s=Config().loop.spin_s)
    stats = LoopStats()
    if full_step:
        with Daemon(_config(rate_hz, zenoh=True), clock) as daemon:
            cpu0, wall0 = _cpu_s(), time.monotonic()
            end_s = clock.now() + seconds
            await run_fixed_rate(clock, rate_hz, daemon.pipeline.step, lambda: clock.now() >= end_s, stats)
            cpu_share = (_cpu_s() - cpu0) / (time.monotonic() - wall0)
            daemon.robot.stop()
    else:
        cpu0, wall0 = _cpu_s(), time.monotonic()
        end_s = clock.now() + seconds
        await run_fixed_rate(clock, rate_hz, lambda now_s: None, lambda: clock.now() >= end_s, stats)
        cpu_share = (_cpu_s() - cpu0) / (time.monotonic() - wall0)
    return stats, cpu_share


def bench_real_time(seconds: float, baseline_seconds: float) -> dict[str, float | int]:
    """Lateness, missed ticks and CPU share of the real-time loop at 200 Hz and 1 kHz."""
    try:
        import uvloop

        runner: Any = uvloop.run
    except ImportError:
        runner = asyncio.run
    results: dict[str, float | int] = {}
    for rate_hz, suffix in ((200.0, "200hz"), (1000.0, "1000hz")):
        stats, cpu_share = runner(_real_time_run(rate_hz, seconds, full_step=True))
        p50, p99 = _percentiles_us(stats.lateness_s)
        results[f"lateness_us_p50_{suffix}"] = p50
        results[f"lateness_us_p99_{suffix}"] = p99
        results[f"missed_ticks_{suffix}"] = stats.missed_ticks
        results[f"ticks_{suffix}"] = stats.ticks
        results[f"cpu_share_{suffix}"] = round(cpu_share, 3)
        base_stats, base_cpu = runner(_real_time_run(rate_hz, baseline_seconds, full_step=False))
        _, b99 = _percentiles_us(base_stats.lateness_s)
        results[f"baseline_empty_step_lateness_us_p99_{suffix}"] = b99
        results[f"baseline_empty_step_cpu_share_{suffix}"] = round(base_cpu, 3)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--ticks", type=int, default=5000, help="ticks for the compute-time measurement")
    parser.add_argument("--seconds", type=float, default=10.0, help="duration of each real-time run [s]")
    parser.add_argument(
        "--baseline-seconds", type=float, default=3.0, help="duration of each empty-step run [s]"
    )
    args = parser.parse_args(argv)
    results: dict[str, Any] = {"robot": "gen3", "seconds_per_rate": args.seconds}
    results.update(bench_step(args.ticks))
    results.update(bench_real_time(args.seconds, args.baseline_seconds))
    if args.json:
        print(json.dumps(results))
    else:
        for key, value in results.items():
            print(f"{key:45s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
