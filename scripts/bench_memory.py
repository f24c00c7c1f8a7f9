#!/usr/bin/env python3
"""Benchmark of the daemon's memory: resident set size (RSS) over a long run, and where it grows.

Runs the whole daemon in this process (``daemon.runtime.Daemon``: the loopback adapters, the
pipeline, the trial, the state published on Zenoh over loopback) and samples the process's RSS
every few seconds of daemon time. Prints the median RSS of each minute, the growth from the first
to the last sample, and the growth rate [MB/h] of a least-squares line through the samples after
the warm-up (the first ticks import, compile and fill caches: not a leak).

- default: the real clock (``MonotonicClock``), as ``bodylink run --clock real`` runs it;
- ``--sim``: the simulated clock, as fast as the CPU allows, for N simulated minutes: the same
  ticks in a fraction of the time, to find growth that depends on the tick count;
- ``--trace``: tracemalloc snapshots at the end of the warm-up and at the end; prints the
  allocation sites that grew most. Python objects and numpy buffers only: Zenoh's (Rust) memory
  and lazily committed pages of a preallocated array show in the RSS, not here.

    python scripts/bench_memory.py --minutes 10 --json          # real clock, one JSON object
    python scripts/bench_memory.py --sim --minutes 60 --trace   # one simulated hour, top growers

The Zenoh endpoint of the config is replaced by a free loopback port, so that the benchmark runs
beside a daemon that holds the configured one.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tracemalloc
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from bench_loop_parts import free_endpoint, run_async  # scripts/: the benchmarks' shared parts

from daemon.clock import Clock, MonotonicClock, SimulatedClock
from daemon.config import Config, load_config, parse_config
from daemon.runtime import Daemon

_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE")
_MB = 1024.0 * 1024.0


def rss_mb() -> float:
    """The process's resident set size [MiB], from /proc/self/statm (pages)."""
    with open("/proc/self/statm", "rb") as statm:
        resident_pages = int(statm.read().split()[1])
    return resident_pages * _PAGE_BYTES / _MB


def bench_config(path: str | None, rate_hz: float | None, zenoh: bool) -> Config:
    """The config at ``path`` (the built-in one if None), at ``rate_hz``, on a free Zenoh port."""
    document = load_config(path).model_dump(mode="json")
    if rate_hz is not None:
        document["loop"]["rate_hz"] = rate_hz
    document["zenoh"]["enabled"] = zenoh
    document["zenoh"]["listen"] = [free_endpoint()]
    return parse_config(document, path or "<bench>")


@dataclass
class RssSampler:
    """Called every tick (``on_tick``): one RSS sample every ``every_s`` of daemon time, and the
    tracemalloc snapshot once ``warmup_s`` has passed (when tracing)."""

    start_s: float
    every_s: float
    warmup_s: float
    trace: bool
    times_s: list[float] = field(default_factory=list)
    rss_mb: list[float] = field(default_factory=list)
    warm_snapshot: tracemalloc.Snapshot | None = None
    _next_s: float = 0.0

    def __call__(self, now_s: float) -> None:
        elapsed_s = now_s - self.start_s
        if elapsed_s < self._next_s:
            return
        self._next_s = elapsed_s + self.every_s
        self.times_s.append(elapsed_s)
        self.rss_mb.append(rss_mb())
        if self.trace and self.warm_snapshot is None and elapsed_s >= self.warmup_s:
            self.warm_snapshot = tracemalloc.take_snapshot()

    def sample_at_end(self, now_s: float) -> None:
        """One last sample, whenever the previous one was."""
        self._next_s = 0.0
        self(now_s)


def run_daemon(config: Config, clock: Clock, sampler: RssSampler, duration_s: float) -> dict[str, Any]:
    """Run the daemon for ``duration_s`` of daemon time with ``sampler`` on every tick.

    (LoopStats' lateness window is written through when it is made, so it is resident from the start:
    a fixed cost, not growth; before that its lazily committed pages grew the RSS while it filled.)
    """
    with Daemon(config, clock) as daemon:
        sampler.start_s = clock.now()
        run_async(daemon.run(duration_s, on_tick=sampler))
        sampler.sample_at_end(clock.now())
        return {"ticks": daemon.stats.ticks, "missed_ticks": daemon.stats.missed_ticks}


def summarise(sampler: RssSampler, minutes: float) -> dict[str, Any]:
    """Start, end and growth of the RSS; the growth rate of a line fitted after the warm-up."""
    times_s, values = np.array(sampler.times_s), np.array(sampler.rss_mb)
    warm = times_s >= sampler.warmup_s
    slope_mb_s = float(np.polyfit(times_s[warm], values[warm], 1)[0]) if warm.sum() >= 3 else float("nan")
    minute = (times_s // 60.0).astype(int)
    medians = [round(float(np.median(values[minute == m])), 2) for m in np.unique(minute)]
    warm_start = float(values[warm][0]) if warm.any() else float("nan")
    return {
        "minutes": minutes,
        "samples": len(values),
        "rss_start_mb": round(float(values[0]), 2),
        "rss_warm_mb": round(warm_start, 2),
        "rss_end_mb": round(float(values[-1]), 2),
        "rss_max_mb": round(float(values.max()), 2),
        "rss_growth_mb": round(float(values[-1] - values[0]), 2),
        "rss_growth_after_warmup_mb": round(float(values[-1] - warm_start), 2),
        "growth_mb_per_hour": round(slope_mb_s * 3600.0, 2),
        "rss_median_mb_per_minute": medians,
    }


def trace_report(sampler: RssSampler, top: int) -> tuple[dict[str, Any], list[str]]:
    """The traced memory's growth after the warm-up, and the ``top`` growing allocation sites."""
    end = tracemalloc.take_snapshot()
    if sampler.warm_snapshot is None:
        return {}, ["(no snapshot: the run ended before the warm-up)"]
    ignore = [tracemalloc.Filter(False, tracemalloc.__file__), tracemalloc.Filter(False, __file__)]
    diff = end.filter_traces(ignore).compare_to(sampler.warm_snapshot.filter_traces(ignore), "lineno")
    growth_b = sum(stat.size_diff for stat in diff)
    lines = [
        f"{stat.size_diff / 1024:+10.1f} KiB {stat.count_diff:+8d} blocks  {stat.traceback[0]}"
        for stat in diff[:top]
    ]
    return {"traced_growth_after_warmup_mb": round(growth_b / _MB, 3)}, lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", help="YAML config (default: the built-in loopback config)")
    parser.add_argument("--minutes", type=float, default=2.0, help="daemon time to run [min]")
    parser.add_argument("--rate-hz", type=float, help="override loop.rate_hz [Hz]")
    parser.add_argument("--sample-s", type=float, default=5.0, help="RSS sample interval, daemon time [s]")
    parser.add_argument("--warmup-s", type=float, default=30.0, help="left out of the growth rate [s]")
    parser.add_argument("--sim", action="store_true", help="simulated clock, as fast as possible")
    parser.add_argument("--trace", action="store_true", help="tracemalloc: the top growing sites")
    parser.add_argument("--top", type=int, default=15, help="allocation sites listed with --trace")
    parser.add_argument("--no-zenoh", action="store_true", help="zenoh.enabled false (isolates Zenoh)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    config = bench_config(args.config, args.rate_hz, zenoh=not args.no_zenoh)
    clock: Clock = SimulatedClock() if args.sim else MonotonicClock(config.loop.spin_s)
    if args.trace:
        tracemalloc.start(1)
    sampler = RssSampler(0.0, args.sample_s, args.warmup_s, args.trace)
    results: dict[str, Any] = {
        "clock": "sim" if args.sim else "real",
        "rate_hz": config.loop.rate_hz,
        "zenoh": config.zenoh.enabled,
    }
    results.update(run_daemon(config, clock, sampler, args.minutes * 60.0))
    results.update(summarise(sampler, args.minutes))
    top_lines: list[str] = []
    if args.trace:
        traced, top_lines = trace_report(sampler, args.top)
        results.update(traced)
        results["top_growth_sites"] = top_lines
    if args.json:
        print(json.dumps(results))
        return 0
    for key, value in results.items():
        if key != "top_growth_sites":
            print(f"{key:32s} {value}")
    for line in top_lines:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
