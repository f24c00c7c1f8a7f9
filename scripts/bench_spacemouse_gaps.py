#!/usr/bin/env python3
"""Radio gaps of a SpaceMouse against the joystick's decelerate limit.

Without a device (``--budget``): for the config's ``inputs.joystick_age_limits.decelerate_s`` and
the adapter's ``poll_interval_s``, how many reports in a row a held deflection may lose before the
arm stops, and the jitter room left, for a Compact (8 ms) and a Wireless (16 ms).

With the configured SpaceMouse (``inputs.joystick.kind: spacemouse``): hold the cap deflected (any
direction, outside the deadband) for ``--seconds``; every new sample's stamp is kept while the value
is not at rest, and the gaps between them are summarised: median (the report period), 99th
percentile, largest, and how many would have started a controlled stop. Move about the room, put a
phone or a Wi-Fi access point near the receiver: the gaps that matter are the rare long ones.

    python scripts/bench_spacemouse_gaps.py --config config.lab.yaml --budget
    python scripts/bench_spacemouse_gaps.py --config config.lab.yaml --seconds 60 --json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from adapters.base import AdapterError
from adapters.joystick_mapping import at_rest
from adapters.registry import AdapterContext
from adapters.spacemouse.config import SpaceMouseConfig
from adapters.spacemouse.device import SpaceMouseSource
from adapters.spacemouse.report_gaps import (
    COMPACT_REPORT_PERIOD_S,
    WIRELESS_REPORT_PERIOD_S,
    gap_room_s,
    held_gap_statistics,
    lost_reports_tolerated,
)
from daemon.config import ConfigError, load_config


def budget(decelerate_s: float, poll_interval_s: float) -> dict[str, Any]:
    """Lost reports tolerated and the room left for each, per device."""
    table: dict[str, Any] = {}
    for name, period_s in (("compact", COMPACT_REPORT_PERIOD_S), ("wireless", WIRELESS_REPORT_PERIOD_S)):
        tolerated = lost_reports_tolerated(period_s, decelerate_s, poll_interval_s)
        table[name] = {
            "report_period_ms": 1e3 * period_s,
            "lost_reports_tolerated": tolerated,
            "room_ms_by_lost_reports": {
                lost: round(1e3 * gap_room_s(lost, period_s, decelerate_s, poll_interval_s), 1)
                for lost in range(max(tolerated, 0) + 2)
            },
        }
    return table


def measure(source: SpaceMouseSource, deadband: float, seconds: float) -> list[list[float]]:
    """Stamps of the samples that were not at rest during ``seconds`` of wall time, one list per run
    of held deflection: a release (a sample at rest) ends a run, so silence at rest is no gap."""
    runs: list[list[float]] = [[]]
    last: float | None = None
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        sample = source.latest(time.monotonic())
        if sample is not None and sample.receive_time_s != last:
            last = sample.receive_time_s
            if not at_rest(sample.deflection, deadband):
                runs[-1].append(sample.receive_time_s)
            elif runs[-1]:
                runs.append([])
        time.sleep(0.0005)
    return [run for run in runs if run]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", help="the daemon's YAML config (its joystick adapter and age limits)")
    parser.add_argument("--budget", action="store_true", help="only the computed budget, no device")
    parser.add_argument("--seconds", type=float, default=30.0, help="how long to hold the cap deflected")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except ConfigError as error:
        print(f"invalid config\n{error}", file=sys.stderr)
        return 2
    joystick = config.inputs.joystick
    adapter = joystick if isinstance(joystick, SpaceMouseConfig) else SpaceMouseConfig()
    decelerate_s = config.inputs.joystick_age_limits.decelerate_s
    result: dict[str, Any] = {
        "decelerate_s": decelerate_s,
        "poll_interval_s": adapter.poll_interval_s,
        "budget": budget(decelerate_s, adapter.poll_interval_s),
    }
    if not args.budget:
        source = SpaceMouseSource(adapter, AdapterContext(now_s=time.monotonic, config=config))
        try:
            source.open()
        except AdapterError as error:
            print(str(error), file=sys.stderr)
            return 1
        try:
            print(f"{source.device_description}: hold the cap deflected for {args.seconds:g} s")
            stamps = measure(source, config.inputs.joystick_mapping.deadband, args.seconds)
        finally:
            source.close()
        if sum(len(run) - 1 for run in stamps) < 1:
            print("no deflection held: nothing measured", file=sys.stderr)
            return 1
        stats = held_gap_statistics(stamps, decelerate_s, adapter.poll_interval_s)
        result["measured"] = {
            "gaps": stats.count,
            "median_ms": round(1e3 * stats.median_s, 2),
            "p99_ms": round(1e3 * stats.p99_s, 2),
            "max_ms": round(1e3 * stats.max_s, 2),
            "gaps_that_would_stop": stats.over_limit,
        }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"decelerate_s {decelerate_s:g}, poll_interval_s {adapter.poll_interval_s:g}")
    for name, entry in result["budget"].items():
        rooms = entry["room_ms_by_lost_reports"]
        room_text = ", ".join(f"{lost} lost: {room:+.1f} ms" for lost, room in rooms.items())
        tolerated = entry["lost_reports_tolerated"]
        print(f"  {name:<8} every {entry['report_period_ms']:g} ms: tolerates {tolerated} ({room_text})")
    if "measured" in result:
        measured = result["measured"]
        print(
            f"  measured: {measured['gaps']} gaps, median {measured['median_ms']} ms, "
            f"p99 {measured['p99_ms']} ms, max {measured['max_ms']} ms; "
            f"{measured['gaps_that_would_stop']} would have stopped the arm"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
