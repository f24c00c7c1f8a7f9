#!/usr/bin/env python3
"""Benchmark of the recording and the replay: the recording's cost per tick, and the replay's speed-up.

In one run (these machines are shared and noisy: compare figures of the same run):

- the cost of one tick of the loopback daemon (Gen3, dual mode, the simulated participant) on the
  simulated clock, recording every input, state and event to MCAP, against the same tick without a
  recording (the baseline, measured interleaved: the two daemons tick in turn, so a busy moment of
  the machine costs both); the difference is the recording's cost per tick; and its size;
- the replay of that recording with the recorded robot feedback (read + replay, bit for bit checked):
  recorded seconds per second of replay (the speed-up), and the time a one-hour session would take,
  at that measured rate (the replay's cost is per tick, so it scales with the session's length;
  ``--seconds 3600`` measures a whole hour).

    python scripts/bench_replay.py --json          # one JSON object on stdout
    python scripts/bench_replay.py --seconds 120   # a longer run, human-readable
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from typing import Any

import numpy as np
from bench_output import print_figures

from daemon.clock import SimulatedClock
from daemon.config import Config, parse_config
from daemon.replay import read_tape, replay
from daemon.runtime import Daemon

RATE_HZ = 200.0


def _config(path: str | None) -> Config:
    return parse_config(
        {
            "zenoh": {"enabled": False},
            "record": {"path": path},
            "control": {"mode": "dual"},
            "loop": {"rate_hz": RATE_HZ},
        },
        "<bench>",
    )


def _percentiles_us(samples_s: list[float]) -> tuple[float, float]:
    p50, p99 = np.percentile(np.array(samples_s) * 1e6, [50, 99])
    return round(float(p50), 1), round(float(p99), 1)


def bench_recording(seconds: float, path: str) -> dict[str, float]:
    """Tick cost with and without the recording, interleaved tick by tick."""
    ticks = int(seconds * RATE_HZ)
    period_s = 1.0 / RATE_HZ
    recorded_clock, plain_clock = SimulatedClock(), SimulatedClock()
    with_recording: list[float] = []
    without: list[float] = []
    with (
        Daemon(_config(path), recorded_clock) as recorded,
        Daemon(_config(None), plain_clock) as plain,
    ):
        for i in range(ticks):
            t_s = (i + 1) * period_s
            for clock, daemon, samples in (
                (recorded_clock, recorded, with_recording),
                (plain_clock, plain, without),
            ):
                clock.advance_to(t_s)
                start = time.perf_counter()
                daemon.tick(t_s)
                samples.append(time.perf_counter() - start)
        recorder = recorded.recorder
        assert recorder is not None
        messages = recorder.messages_written
    # The first 100 ticks (the participant arriving, the first arm) are left out of the figures.
    r50, r99 = _percentiles_us(with_recording[100:])
    p50, p99 = _percentiles_us(without[100:])
    size_bytes = os.path.getsize(path)
    return {
        "recorded_seconds": seconds,
        "tick_us_p50_recording": r50,
        "tick_us_p99_recording": r99,
        "tick_us_p50_baseline": p50,
        "tick_us_p99_baseline": p99,
        "recording_cost_us_p50": round(r50 - p50, 1),
        "recording_cost_us_mean": round(
            1e6 * (float(np.mean(with_recording[100:])) - float(np.mean(without[100:]))), 1
        ),
        "recording_messages_per_tick": round(messages / ticks, 2),
        "recording_bytes_per_tick": round(size_bytes / ticks, 1),
        "recording_mb_per_hour": round(size_bytes / ticks * RATE_HZ * 3600 / 1e6, 1),
    }


def bench_replay(path: str) -> dict[str, float | bool]:
    """Read and replay the recording with its robot feedback; the speed-up and an hour's projection."""
    started = time.perf_counter()
    tape = read_tape(path)
    read_s = time.perf_counter() - started
    result = replay(tape)
    total_s = read_s + result.wall_s
    speedup = result.recorded_span_s / total_s
    return {
        "replay_bit_exact": result.identical,
        "replay_read_s": round(read_s, 2),
        "replay_s": round(result.wall_s, 2),
        "replay_speedup": round(speedup, 2),
        "replay_one_hour_session_min": round(3600.0 / speedup / 60.0, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seconds", type=float, default=30.0, help="simulated seconds recorded [s]")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "bench.mcap")
        results: dict[str, Any] = {"robot": "gen3", "mode": "dual", "rate_hz": RATE_HZ}
        results.update(bench_recording(args.seconds, path))
        results.update(bench_replay(path))
    print_figures(results, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
