#!/usr/bin/env python3
"""Pieces of ``bench_loop.py``: the daemons it measures, the fakes' timing, and the Zenoh subscriber
process (``python scripts/bench_loop_parts.py subscribe <endpoint> <key>``) that stamps every
message on receipt with ``time.monotonic()``.

On Linux ``time.monotonic()`` is ``CLOCK_MONOTONIC``, one time line for every process of the
machine; a state message carries its tick's start ``t`` on the daemon's ``MonotonicClock``, which
is that same clock, so receipt minus ``t`` is the one-way time from the tick's start.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import resource
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Coroutine, Iterator
from typing import Any

import numpy as np

from daemon.clock import MonotonicClock, SimulatedClock
from daemon.config import Config, parse_config
from daemon.loop import LoopStats, run_fixed_rate
from daemon.runtime import Daemon

SUBSCRIBER_SETTLE_S = 0.8  # for the subscriber's interest to reach the publisher's session
ANCHOR_KEY = "bench/zenoh_one_way"


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def bench_config(rate_hz: float, zenoh: bool, extra: dict[str, Any] | None = None) -> Config:
    raw: dict[str, Any] = {
        "loop": {"rate_hz": rate_hz},
        "control": {"mode": "dual"},
        "zenoh": {"enabled": zenoh, "listen": [free_endpoint()]},
    }
    raw.update(extra or {})
    return parse_config(raw, "<bench>")


def percentiles_us(samples_s: np.ndarray) -> tuple[float, float]:
    p50, p99 = np.percentile(np.asarray(samples_s) * 1e6, [50, 99])
    return round(float(p50), 1), round(float(p99), 1)


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_async(coroutine: Coroutine[Any, Any, Any]) -> Any:
    """Run on uvloop where installed, as ``bodylink run`` does; else asyncio's own loop."""
    try:
        import uvloop
    except ImportError:
        return asyncio.run(coroutine)
    return uvloop.run(coroutine)


@contextlib.contextmanager
def simulated_daemon(zenoh: bool, record_path: str | None = None) -> Iterator[tuple[Daemon, SimulatedClock]]:
    """A loopback daemon on the simulated clock at 200 Hz; publishing on Zenoh and recording to
    ``record_path`` when asked (what the daemon's own tick includes)."""
    clock = SimulatedClock()
    extra = {"record": {"path": record_path}} if record_path is not None else None
    with Daemon(bench_config(200.0, zenoh, extra), clock) as daemon:
        yield daemon, clock


def wrap_fakes(daemon: Daemon) -> list[float]:
    """Time every call into the simulated participant and the fake arm; returns the accumulator
    (``[seconds]``), which the caller zeroes before each tick. Wraps bound methods on the instances
    only (this benchmark's daemon), so the daemon's own code is what it is."""
    spent = [0.0]

    def timed(call: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            began = time.perf_counter()
            try:
                return call(*args, **kwargs)
            finally:
                spent[0] += time.perf_counter() - began

        return wrapper

    operator = daemon.adapter_context.find_shared("simulated_operator")
    if operator is None:
        raise RuntimeError("the benchmark needs the loopback backend's simulated operator")
    observe = operator.observe
    displays = daemon.pipeline.displays
    if sum(display == observe for display in displays) != 1:
        raise RuntimeError("the simulated operator no longer watches the display: update the benchmark")
    displays[:] = [timed(display) if display == observe else display for display in displays]
    for name in ("body_pose", "joystick"):
        setattr(operator, name, timed(getattr(operator, name)))
    # The fake arm itself: under a recording, daemon.robot is its tap (the tap is the daemon's work).
    robot = getattr(daemon.robot, "inner", daemon.robot)
    for name in ("read_feedback", "send_joint_velocities"):
        setattr(robot, name, timed(getattr(robot, name)))
    return spent


async def real_time_run(
    clock: MonotonicClock, rate_hz: float, seconds: float, step: Callable[[float], object] | None
) -> tuple[LoopStats, float]:
    """``run_fixed_rate`` with ``step`` (None: an empty step); the counters and the CPU share."""
    stats = LoopStats()
    cpu0, wall0 = cpu_s(), time.monotonic()
    end_s = clock.now() + seconds
    await run_fixed_rate(clock, rate_hz, step or (lambda now_s: None), lambda: clock.now() >= end_s, stats)
    return stats, (cpu_s() - cpu0) / (time.monotonic() - wall0)


async def daemon_real_time_run(
    clock: MonotonicClock, rate_hz: float, seconds: float, subscribe: bool
) -> tuple[LoopStats, float, np.ndarray | None]:
    """The full step with Zenoh publishing; with ``subscribe``, a subscriber process's one-way times."""
    with Daemon(bench_config(rate_hz, zenoh=True), clock) as daemon:
        subscriber = Subscriber(daemon.config.zenoh.listen[0], daemon.keys.state) if subscribe else None
        try:
            stats, cpu_share = await real_time_run(clock, rate_hz, seconds, daemon.pipeline.step)
            daemon.robot.stop()
            one_way_s = subscriber.finish() if subscriber is not None else None
        finally:
            if subscriber is not None:
                subscriber.kill()
    return stats, cpu_share, one_way_s


class Subscriber:
    """A subscriber process on ``key``, connected to ``endpoint``; ready when constructed."""

    def __init__(self, endpoint: str, key: str) -> None:
        self._process = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "subscribe", endpoint, key],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self._process.stdout is not None
        if self._process.stdout.readline().strip() != "ready":
            raise RuntimeError("the subscriber process did not start")
        time.sleep(SUBSCRIBER_SETTLE_S)

    def finish(self) -> np.ndarray:
        """The one-way times [s] of every message received."""
        time.sleep(0.2)  # the last messages in flight
        output, _ = self._process.communicate("done\n", timeout=30.0)
        return np.array(json.loads(output)["one_way_s"])

    def kill(self) -> None:
        if self._process.poll() is None:
            self._process.kill()
            self._process.wait()


def zenoh_one_way(messages: int, size_bytes: int, rate_hz: float = 1000.0) -> np.ndarray:
    """Zenoh alone: ``messages`` puts of ``size_bytes`` (each with its send time ``t``) at ``rate_hz``,
    with the state publisher's options, to a subscriber process; the one-way times [s]."""
    import zenoh

    endpoint = free_endpoint()
    session: Any = zenoh.open(_zenoh_config(listen=endpoint))
    try:
        publisher: Any = session.declare_publisher(
            ANCHOR_KEY,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        subscriber = Subscriber(endpoint, ANCHOR_KEY)
        try:
            padding = "x" * max(0, size_bytes - len(json.dumps({"t": time.monotonic(), "pad": ""})))
            start_s = time.monotonic()
            for k in range(messages):
                delay_s = start_s + k / rate_hz - time.monotonic()
                if delay_s > 0.0:
                    time.sleep(delay_s)
                publisher.put(json.dumps({"t": time.monotonic(), "pad": padding}).encode())
            return subscriber.finish()
        finally:
            subscriber.kill()
            publisher.undeclare()
    finally:
        session.close()


def _zenoh_config(listen: str | None = None, connect: str | None = None) -> Any:
    """A hermetic peer: multicast and gossip scouting off, only the endpoints given."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    config.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return config


def simulated_session_speedup(folder: str, targets: int) -> dict[str, float]:
    """A one-trial study session (dual, no familiarisation, ``targets`` targets) on the simulated
    clock as ``bodylink session start --clock sim`` runs it: recorded seconds per wall second."""
    import argparse

    from apps import session_cli
    from daemon.replay import read_tape

    config = bench_config(
        200.0,
        zenoh=True,
        extra={
            "session": {"schedule": ["dual"], "familiarisation": False},
            "task": {"sphere_targets": targets},
        },
    )
    args = argparse.Namespace(session_command="start", out=folder, participant="bench", clock="sim")
    sys.stdout.flush()
    saved = os.dup(1)  # the experimenter's lines go nowhere: stdout carries the benchmark's JSON
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 1)
        try:
            began = time.perf_counter()
            status = session_cli.run(config, args)
            wall_s = time.perf_counter() - began
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
    if status != 0:
        raise RuntimeError(f"the simulated session ended with status {status}")
    ticks = read_tape(os.path.join(folder, "run-001.mcap")).ticks
    simulated_s = ticks[-1].t_s - ticks[0].t_s
    return {
        "sim_session_speedup": round(simulated_s / wall_s, 2),
        "sim_session_simulated_s": round(simulated_s, 1),
        "sim_session_wall_s": round(wall_s, 2),
    }


def _subscribe(endpoint: str, key: str) -> int:
    """The subscriber process: stamp each message on receipt, report receipt minus ``t`` at the end."""
    import zenoh

    received: list[tuple[float, bytes]] = []

    def on_sample(sample: Any) -> None:
        received.append((time.monotonic(), sample.payload.to_bytes()))

    session: Any = zenoh.open(_zenoh_config(connect=endpoint))
    subscriber: Any = session.declare_subscriber(key, on_sample)
    print("ready", flush=True)
    sys.stdin.readline()
    subscriber.undeclare()
    one_way_s = [received_s - float(json.loads(payload)["t"]) for received_s, payload in list(received)]
    print(json.dumps({"one_way_s": one_way_s}), flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "subscribe":
        sys.exit(_subscribe(sys.argv[2], sys.argv[3]))
    sys.exit("usage: bench_loop_parts.py subscribe <endpoint> <key>")
