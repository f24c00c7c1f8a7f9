#!/usr/bin/env python3
"""Benchmark of the control loop: the servo floor, the daemon's tick, the real-time loop, the state's trip.

Everything is measured in one run (these machines are shared and noisy: compare figures of the same
run, each beside its anchor):

- ``servo_floor_us_*``: the least any servo tick costs: Pinocchio's forward kinematics + frame
  Jacobian of the daemon's arm at varying joint positions (``fk_jacobian_us_*`` alone), and one damped
  least-squares solve; Pinocchio called directly, not through the daemon's model;
- ``daemon_tick_us_*``: ``pipeline.step()`` on the simulated clock (Gen3, dual mode, armed, the
  trial running, the state published on Zenoh and the run recorded) minus the time spent inside the simulated
  participant and the fake arm (``sim_fakes_us_*``), per tick; ``state_encode_us_p50``: one state
  message encoded as the publisher does;
- the real-time loop on ``MonotonicClock`` at 1 kHz (and 200 Hz): start lateness, missed ticks and
  the process's CPU share with the full step and Zenoh publishing; the same wake-up with an empty
  step and with 200 us of busy work (the mechanism itself); the anchor: a plain ``asyncio.sleep``
  loop (``asyncio_sleep_lateness_us_p99_1000hz``);
- ``zenoh_put_us_p50`` and ``mcap_add_us_p50``: one Zenoh ``put`` and one MCAP ``add_message`` of the
  state's bytes, each its library's call alone (what publishing and recording cost at the least);
  ``daemon_tick_vs_floor_*``: the tick over the floor;
- ``state_one_way_us_p99``: from a 1 kHz tick's start to the state's receipt by a Zenoh subscriber
  in another process (``CLOCK_MONOTONIC`` is one time line for both); the anchor
  ``zenoh_one_way_us_p99``: Zenoh alone, the same message size, publisher and subscriber processes;
- ``replay_speedup`` (``scripts/bench_replay.py``'s functions) and ``sim_session_speedup``: a short
  study session (one dual trial) on the simulated clock, simulated seconds per wall second.

    python scripts/bench_loop.py --json           # one JSON object on stdout (make bench)
    python scripts/bench_loop.py --quick --json   # shorter runs
    python scripts/bench_loop.py --seconds 20     # longer real-time runs, human-readable
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pinocchio as pin
from bench_loop_parts import (
    cpu_s,
    daemon_real_time_run,
    percentiles_us,
    real_time_run,
    run_async,
    simulated_daemon,
    wrap_fakes,
    zenoh_one_way,
)
from bench_output import print_figures

from common.linalg import solve_vector
from daemon.clock import MonotonicClock
from protocol.state import encode_state

DEFAULT_SPIN_S = 0.0001  # the timerfd wakes 100 us early; the rest is spun (the wake-up's own latency)


def bench_servo_floor(ticks: int) -> dict[str, float]:
    """Pinocchio's forward kinematics and frame Jacobian of the daemon's arm at varying joint positions,
    and one damped least-squares solve (with numpy's fastest path, the one the daemon uses): nothing
    else, not even the daemon's own model wrapper (the configurations are made beforehand)."""
    with simulated_daemon(zenoh=False) as (daemon, _):
        model, damping = daemon.model, daemon.config.control.damping
        pin_model, pin_data = model.pinocchio_model_and_data
        frame_id = model.effector_frame_id
        rng = np.random.default_rng(7)
        low, high = model.lower_limits_rad, model.upper_limits_rad
        start = model.start_joint_positions_rad
        span = np.where(np.isfinite(high - low), (high - low) * 0.1, 0.3)
        angles = start + rng.uniform(-1.0, 1.0, (ticks, start.size)) * span
        configurations = [model.configuration(row) for row in angles]
        twists = rng.normal(0.0, 0.05, (ticks, 6))
        damped = damping**2 * np.eye(6)
        world_aligned = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        kinematics, durations = np.empty(ticks), np.empty(ticks)
        for i in range(ticks):
            began = time.perf_counter()
            pin.computeJointJacobians(pin_model, pin_data, configurations[i])
            pin.updateFramePlacements(pin_model, pin_data)
            jacobian = pin.getFrameJacobian(pin_model, pin_data, frame_id, world_aligned)
            kinematics[i] = time.perf_counter() - began
            jacobian.T @ solve_vector(jacobian @ jacobian.T + damped, twists[i])
            durations[i] = time.perf_counter() - began
    p50, p99 = percentiles_us(durations)
    k50, k99 = percentiles_us(kinematics)
    return {
        "servo_floor_us_p50": p50,
        "servo_floor_us_p99": p99,
        "fk_jacobian_us_p50": k50,
        "fk_jacobian_us_p99": k99,
    }


def bench_daemon_tick(ticks: int) -> dict[str, float | int | str]:
    """step() minus the fakes, per tick, armed with the trial running, the state published on Zenoh and
    the run recorded; and one state's encoding."""
    with tempfile.TemporaryDirectory() as folder, simulated_daemon(
        zenoh=True, record_path=os.path.join(folder, "tick.mcap")
    ) as (daemon, clock):
        pipeline = daemon.pipeline
        period_s = 1.0 / daemon.config.loop.rate_hz
        for _ in range(int(10.0 / period_s)):  # the participant arrives and arms (0.3 s, then retries)
            clock.advance(period_s)
            state = pipeline.step(clock.now())
            if state.status == "armed" and clock.now() > 2.0:
                break
        fakes_s = wrap_fakes(daemon)
        steps, fakes, armed = np.empty(ticks), np.empty(ticks), 0
        for i in range(ticks):
            clock.advance(period_s)
            fakes_s[0] = 0.0
            began = time.perf_counter()
            state = pipeline.step(clock.now())
            steps[i] = time.perf_counter() - began
            fakes[i] = fakes_s[0]
            armed += state.status == "armed"
        encode = np.empty(min(ticks, 2000))
        for i in range(encode.size):
            fresh = state.model_copy()  # a new message each time: encode_state keeps the last one's bytes
            began = time.perf_counter()
            encode_state(fresh)
            encode[i] = time.perf_counter() - began
    t50, t99 = percentiles_us(steps - fakes)
    f50, f99 = percentiles_us(fakes)
    s50, s99 = percentiles_us(steps)
    return {
        "daemon_tick_us_p50": t50,
        "daemon_tick_us_p99": t99,
        "sim_fakes_us_p50": f50,
        "sim_fakes_us_p99": f99,
        "step_with_fakes_us_p50": s50,
        "step_with_fakes_us_p99": s99,
        "daemon_tick_armed_share": round(armed / ticks, 3),
        "state_encode_us_p50": percentiles_us(encode)[0],
        "state_bytes": len(encode_state(state)),
    }


def bench_io_anchors(ticks: int, state: bytes) -> dict[str, float]:
    """What the tick's two outputs cost in Python at the least, beside the tick itself: one Zenoh
    ``put`` of the state's bytes (a peer on loopback, no subscriber), and one MCAP ``add_message`` of
    them into memory (the recorder's writer settings). Each is one call of its library."""
    import io

    import zenoh
    from bench_loop_parts import _zenoh_config, free_endpoint

    from daemon.record.writer import new_writer

    session: Any = zenoh.open(_zenoh_config(listen=free_endpoint()))
    try:
        publisher = session.declare_publisher("bench/anchor")
        puts = np.empty(ticks)
        for i in range(ticks):
            began = time.perf_counter()
            publisher.put(state)
            puts[i] = time.perf_counter() - began
        publisher.undeclare()
    finally:
        session.close()
    writer = new_writer(io.BytesIO())
    writer.start(profile="", library="bench")
    channel = writer.register_channel(topic="bench", message_encoding="json", schema_id=0)
    adds = np.empty(ticks)
    for i in range(ticks):
        began = time.perf_counter()
        writer.add_message(channel_id=channel, log_time=i, data=state, publish_time=i, sequence=i)
        adds[i] = time.perf_counter() - began
    writer.finish()  # type: ignore[no-untyped-call]
    return {"zenoh_put_us_p50": percentiles_us(puts)[0], "mcap_add_us_p50": percentiles_us(adds)[0]}


def _busy(duration_s: float) -> Callable[[float], None]:
    def step(now_s: float) -> None:
        end_s = time.monotonic() + duration_s
        while time.monotonic() < end_s:
            pass

    return step


async def _plain_sleep_loop(rate_hz: float, seconds: float) -> tuple[np.ndarray, float]:
    """The anchor: sleep until the next grid point with asyncio.sleep, nothing else."""
    period_s, lateness = 1.0 / rate_hz, []
    cpu0, wall0 = cpu_s(), time.monotonic()
    start_s = time.monotonic()
    for k in range(int(seconds * rate_hz)):
        deadline_s = start_s + k * period_s
        await asyncio.sleep(max(0.0, deadline_s - time.monotonic()))
        lateness.append(time.monotonic() - deadline_s)
    return np.array(lateness), (cpu_s() - cpu0) / (time.monotonic() - wall0)


@contextlib.contextmanager
def _scheduling(fifo_priority: int | None) -> Iterator[str]:
    """SCHED_FIFO at ``fifo_priority`` for the block (needs CAP_SYS_NICE), as the service file's
    CPUSchedulingPolicy=fifo (priority 20) gives the daemon; None: the scheduling as it is."""
    if fifo_priority is None:
        yield "fifo" if os.sched_getscheduler(0) == os.SCHED_FIFO else "other"
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
    try:
        yield "fifo"
    finally:
        os.sched_setscheduler(0, policy, param)


def bench_wake(seconds: float, spin_s: float, fifo_priority: int | None) -> dict[str, float | int | str]:
    """The wake-up mechanism at 1 kHz with an empty step and with 200 us of work, beside the anchor."""
    with _scheduling(fifo_priority) as policy:
        return _bench_wake(seconds, spin_s) | {"wake_sched": policy}


def _bench_wake(seconds: float, spin_s: float) -> dict[str, float | int | str]:
    results: dict[str, float | int | str] = {"wake": MonotonicClock().wake, "spin_s": spin_s}
    lateness, cpu_share = run_async(_plain_sleep_loop(1000.0, seconds))
    results["asyncio_sleep_lateness_us_p50_1000hz"], results["asyncio_sleep_lateness_us_p99_1000hz"] = (
        percentiles_us(lateness)
    )
    results["asyncio_sleep_cpu_share_1000hz"] = round(cpu_share, 3)
    for name, step in (("empty", None), ("busy200us", _busy(200e-6))):
        stats, cpu_share = run_async(real_time_run(MonotonicClock(spin_s), 1000.0, seconds, step))
        results[f"wake_{name}_lateness_us_p50_1000hz"], results[f"wake_{name}_lateness_us_p99_1000hz"] = (
            percentiles_us(stats.lateness_s)
        )
        results[f"wake_{name}_missed_ticks_1000hz"] = stats.missed_ticks
        results[f"wake_{name}_ticks_1000hz"] = stats.ticks
        results[f"wake_{name}_cpu_share_1000hz"] = round(cpu_share, 3)
    return results


def bench_real_time(seconds: float, spin_s: float) -> dict[str, float | int]:
    """The full step with Zenoh publishing at 1 kHz (the state's trip to another process) and 200 Hz."""
    results: dict[str, float | int] = {}
    for rate_hz, suffix in ((1000.0, "1000hz"), (200.0, "200hz")):
        stats, cpu_share, one_way_s = run_async(
            daemon_real_time_run(MonotonicClock(spin_s), rate_hz, seconds, subscribe=rate_hz == 1000.0)
        )
        p50, p99 = percentiles_us(stats.lateness_s)
        results[f"lateness_us_p50_{suffix}"] = p50
        results[f"lateness_us_p99_{suffix}"] = p99
        results[f"missed_ticks_{suffix}"] = stats.missed_ticks
        results[f"ticks_{suffix}"] = stats.ticks
        results[f"cpu_share_{suffix}"] = round(cpu_share, 3)
        if one_way_s is not None:
            results["state_one_way_us_p50"], results["state_one_way_us_p99"] = percentiles_us(one_way_s)
            results["state_one_way_received"] = int(one_way_s.size)
    return results


def bench_zenoh(messages: int, size_bytes: int) -> dict[str, float | int]:
    """Zenoh's own one-way time for a message of ``size_bytes``, to a subscriber in another process."""
    one_way_s = zenoh_one_way(messages, size_bytes)
    p50, p99 = percentiles_us(one_way_s)
    return {
        "zenoh_one_way_us_p50": p50,
        "zenoh_one_way_us_p99": p99,
        "zenoh_one_way_received": int(one_way_s.size),
    }


def bench_speedups(replay_seconds: float, session_targets: int) -> dict[str, float | bool]:
    """The replay's speed-up (bench_replay's own functions) and a short simulated session's."""
    import tempfile

    import bench_replay
    from bench_loop_parts import simulated_session_speedup

    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "bench.mcap")
        bench_replay.bench_recording(replay_seconds, path)
        replayed = bench_replay.bench_replay(path)
        session = simulated_session_speedup(os.path.join(folder, "session"), session_targets)
    return {
        "replay_speedup": replayed["replay_speedup"],
        "replay_bit_exact": replayed["replay_bit_exact"],
        "replay_recorded_s": replay_seconds,
        **session,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="shorter runs (a few minutes in all)")
    parser.add_argument("--ticks", type=int, help="ticks of the compute-time measurements")
    parser.add_argument("--seconds", type=float, help="duration of each real-time run [s]")
    parser.add_argument(
        "--fifo", type=int, metavar="PRIORITY", help="run the wake-up runs under SCHED_FIFO (root)"
    )
    parser.add_argument("--wake-only", action="store_true", help="only the wake-up runs beside their anchor")
    parser.add_argument("--spin-s", type=float, default=DEFAULT_SPIN_S, help="MonotonicClock's spin [s]")
    args = parser.parse_args(argv)
    ticks = args.ticks or (2000 if args.quick else 5000)
    seconds = args.seconds or (5.0 if args.quick else 10.0)
    results: dict[str, Any] = {
        "robot": "gen3",
        "mode": "dual",
        "seconds_per_run": seconds,
        "python": sys.version.split()[0],
    }
    results["sched"] = "fifo" if os.sched_getscheduler(0) == os.SCHED_FIFO else "other"
    if args.wake_only:
        print(json.dumps(results | bench_wake(seconds, args.spin_s, args.fifo)))
        return 0
    results.update(bench_servo_floor(ticks))
    results.update(bench_daemon_tick(ticks))
    with simulated_daemon(zenoh=False) as (daemon, clock):
        clock.advance(0.005)
        state_bytes = encode_state(daemon.pipeline.step(clock.now()))
    results.update(bench_io_anchors(ticks, state_bytes))
    for q in ("p50", "p99"):
        results[f"daemon_tick_vs_floor_{q}"] = round(
            float(results[f"daemon_tick_us_{q}"]) / max(float(results[f"servo_floor_us_{q}"]), 1e-3), 1
        )
    results.update(bench_wake(seconds, args.spin_s, args.fifo))
    results.update(bench_real_time(seconds, args.spin_s))
    results.update(bench_zenoh(int(seconds * 1000), int(results["state_bytes"])))
    results.update(bench_speedups(5.0 if args.quick else 30.0, 1 if args.quick else 15))
    anchor = float(results["asyncio_sleep_lateness_us_p99_1000hz"])
    results["wake_vs_asyncio_sleep_p99_ratio"] = round(
        anchor / max(float(results["wake_empty_lateness_us_p99_1000hz"]), 1.0), 1
    )
    print_figures(results, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
