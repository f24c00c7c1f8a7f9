#!/usr/bin/env python3
"""Benchmark: the daemon's 200 Hz real-clock loop with and without the browser view attached.

One run measures, in turns (``--rounds`` times each, so that the machine's changing load falls on
every case alike), the daemon of ``bench_loop.py``'s real-time run (Gen3, dual mode, the loopback
backend, the state published on Zenoh every tick) for ``--seconds``:

- ``none``: no viewer (the anchor);
- ``subscriber``: a plain Zenoh subscriber process on the state key (``bench_loop.py``'s), what any
  client costs the daemon, a headset too: the daemon then sends every state over TCP (the anchor of
  the viewer's own cost);
- ``viewer``: a ``bodylink view --connect`` process subscribed to the daemon's keys, serving its page
  (a browser on another machine costs the daemon nothing more);
- ``viewer_browser``: the same with headless Chromium showing the page on this machine (its WebGL in
  software: the worst case for a shared CPU), where ``/usr/bin/chromium`` exists.

For each case: the loop's start lateness p50 / p99 [us], missed ticks, ticks, and the process's CPU
share (and the viewer process's, which runs at nice 10 as ``bodylink view`` always does); the ratio
of each case's p99 to ``none``'s, and of the viewer's to ``subscriber``'s; and the viewer's own line
(the states it received, drew, and did not draw because a newer one came first).

    python scripts/bench_view.py --json                # one JSON object on stdout
    python scripts/bench_view.py --seconds 20 --rounds 3
    sudo .venv/bin/python scripts/bench_view.py --fifo 20 --json   # the loop as the service runs it
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np
from bench_loop import _scheduling
from bench_loop_parts import Subscriber, bench_config, percentiles_us, real_time_run, run_async
from bench_output import print_figures

from daemon.clock import MonotonicClock
from daemon.runtime import Daemon

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--remote-debugging-port=0", "--window-size=1280,720",
)  # fmt: skip
DEFAULT_SPIN_S = 0.0001  # as bench_loop.py: the timerfd wakes 100 us early, the rest is spun
SETTLE_S = 3.0  # the viewer subscribed and drawing, the page loaded, before the measured run
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


class _Attached:
    """The viewer process (and its browser) beside a daemon: started, then stopped with its summary."""

    def __init__(self, endpoint: str, browser: bool) -> None:
        port = _free_port()
        self.viewer = subprocess.Popen(
            [sys.executable, "-m", "apps.cli", "view", "--connect", endpoint, "--port", str(port)],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.viewer.stdout is not None
        line = self.viewer.stdout.readline()
        if not line.startswith("bodylink view: http"):
            self.viewer.kill()
            raise RuntimeError(f"the viewer did not start: {line!r} {self.viewer.communicate()}")
        self._cpu0_s = 0.0
        self.profile = tempfile.TemporaryDirectory()
        self.browser = None
        if browser:
            self.browser = subprocess.Popen(
                [CHROMIUM, *CHROMIUM_ARGS, f"--user-data-dir={self.profile.name}", f"http://127.0.0.1:{port}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
        time.sleep(SETTLE_S)
        self._cpu0_s, self._wall0_s = self._viewer_cpu_s(), time.monotonic()

    def _viewer_cpu_s(self) -> float:
        """The viewer process's CPU time so far [s] (its user and system time, from /proc)."""
        with open(f"/proc/{self.viewer.pid}/stat", encoding="ascii") as stat:
            fields = stat.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def cpu_share(self) -> float:
        """The viewer's CPU share since it settled (1.0: one core)."""
        return (self._viewer_cpu_s() - self._cpu0_s) / (time.monotonic() - self._wall0_s)

    def stop(self) -> str:
        """Stop both; the viewer's last line (its counts)."""
        if self.browser is not None:
            self.browser.terminate()
            self.browser.wait(timeout=20.0)
        self.viewer.terminate()
        output, _ = self.viewer.communicate(timeout=20.0)
        self.profile.cleanup()
        lines = [line for line in output.splitlines() if line.startswith("bodylink view:")]
        return lines[-1].removeprefix("bodylink view: ") if lines else ""


async def _measured(
    case: str, seconds: float, spin_s: float, fifo_priority: int | None
) -> tuple[Any, float, float | None, str]:
    """One run of the daemon with ``case`` beside it: its loop's counters, its CPU share, the viewer's
    CPU share (None without one) and the viewer's summary line. With ``fifo_priority`` the loop's
    thread runs under SCHED_FIFO, as the service runs it (the viewer and the browser, started before,
    keep the normal policy)."""
    clock = MonotonicClock(spin_s)
    with Daemon(bench_config(200.0, zenoh=True), clock) as daemon:
        endpoint = daemon.config.zenoh.listen[0]
        subscriber = Subscriber(endpoint, daemon.keys.state) if case == "subscriber" else None
        attached = None if case in ("none", "subscriber") else _Attached(endpoint, case == "viewer_browser")
        viewer_cpu = None
        try:
            with _scheduling(fifo_priority):
                stats, cpu_share = await real_time_run(clock, 200.0, seconds, daemon.pipeline.step)
            daemon.robot.stop()
            viewer_cpu = None if attached is None else attached.cpu_share()
        finally:
            summary = "" if attached is None else attached.stop()
            if subscriber is not None:
                subscriber.kill()
    return stats, cpu_share, viewer_cpu, summary


def bench(
    seconds: float, rounds: int, spin_s: float, browser: bool, fifo_priority: int | None = None
) -> dict[str, Any]:
    cases = ["none", "subscriber", "viewer"] + (["viewer_browser"] if browser else [])
    lateness: dict[str, list[np.ndarray]] = {case: [] for case in cases}
    missed = dict.fromkeys(cases, 0)
    ticks = dict.fromkeys(cases, 0)
    cpu: dict[str, list[float]] = {case: [] for case in cases}
    viewer_cpu: dict[str, list[float]] = {case: [] for case in cases}
    summaries: dict[str, list[str]] = {case: [] for case in cases}
    for _ in range(rounds):
        for case in cases:
            stats, cpu_share, viewer_share, summary = run_async(
                _measured(case, seconds, spin_s, fifo_priority)
            )
            if viewer_share is not None:
                viewer_cpu[case].append(viewer_share)
            lateness[case].append(stats.lateness_s)
            missed[case] += stats.missed_ticks
            ticks[case] += stats.ticks
            cpu[case].append(cpu_share)
            if summary:
                summaries[case].append(summary)
    results: dict[str, Any] = {}
    for case in cases:
        p50, p99 = percentiles_us(np.concatenate(lateness[case]))
        results[f"lateness_us_p50_{case}"] = p50
        results[f"lateness_us_p99_{case}"] = p99
        results[f"missed_ticks_{case}"] = missed[case]
        results[f"ticks_{case}"] = ticks[case]
        results[f"cpu_share_{case}"] = round(float(np.mean(cpu[case])), 3)
        if summaries[case]:
            results[f"viewer_cpu_share_{case}"] = round(float(np.mean(viewer_cpu[case])), 3)
            results[f"viewer_{case}"] = summaries[case]
    for case in cases[1:]:
        results[f"p99_ratio_{case}_vs_none"] = round(
            results[f"lateness_us_p99_{case}"] / max(results["lateness_us_p99_none"], 1e-3), 2
        )
    for case in cases[2:]:
        results[f"p99_ratio_{case}_vs_subscriber"] = round(
            results[f"lateness_us_p99_{case}"] / max(results["lateness_us_p99_subscriber"], 1e-3), 2
        )
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seconds", type=float, default=10.0, help="duration of each measured run [s]")
    parser.add_argument("--rounds", type=int, default=2, help="turns of every case")
    parser.add_argument("--spin-s", type=float, default=DEFAULT_SPIN_S, help="MonotonicClock's spin [s]")
    parser.add_argument("--no-browser", action="store_true", help="leave out the case with a local browser")
    parser.add_argument(
        "--fifo",
        type=int,
        metavar="PRIORITY",
        help="the daemon's loop under SCHED_FIFO, as the service (root)",
    )
    args = parser.parse_args(argv)
    browser = not args.no_browser and os.path.exists(CHROMIUM)
    results: dict[str, Any] = {
        "robot": "gen3",
        "mode": "dual",
        "rate_hz": 200.0,
        "seconds_per_run": args.seconds,
        "rounds": args.rounds,
        "cpus": os.cpu_count(),
        "load_average_1min_at_start": round(os.getloadavg()[0], 2),
        "sched": "other" if args.fifo is None else f"fifo {args.fifo}",
    }
    results.update(bench(args.seconds, args.rounds, args.spin_s, browser, args.fifo))
    print_figures(results, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
