#!/usr/bin/env python3
"""Benchmark of ``bodylink analyze``: the analysis of a campaign's recordings beside merely reading them.

In one run, a few times in turn (these machines are shared and noisy: compare figures of the same
run, medians of the repeats):

- the anchor: every message of every recording iterated with the ``mcap`` library's own reader
  (``make_reader(f).iter_messages()``, in log-time order, as a user would read them; and without
  the ordering, ``log_time_order=False``, mcap's fastest), in one process, nothing decoded;
- the analysis: ``apps.analysis.analyze.analyze`` of the same session folders (reading with
  ``--jobs`` processes, metrics, statistics, CSV files, figures in PNG and PDF, the report) into a
  temporary folder; and the same with one process (the reading's share of it alone, too).

    python scripts/bench_analyze.py --sessions CAMPAIGN/sessions --json
    python scripts/bench_analyze.py --json     # makes a tiny campaign first (2 participants)
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_output import print_figures
from mcap.reader import make_reader

from apps.analysis.analyze import analyze
from apps.campaign.run import campaign


def mcap_read_s(recordings: list[Path], ordered: bool) -> tuple[float, int]:
    """Seconds to iterate every message of ``recordings`` with mcap's reader; the message count."""
    started = time.perf_counter()
    count = 0
    for path in recordings:
        with path.open("rb") as stream:
            for _ in make_reader(stream).iter_messages(log_time_order=ordered):
                count += 1
    return time.perf_counter() - started, count


def bench(sessions: list[str], repeats: int, jobs: int | None) -> dict[str, Any]:
    recordings = sorted(p for folder in sessions for p in Path(folder).glob("run-*.mcap"))
    runs: dict[str, list[float]] = {
        "mcap": [], "mcap_unordered": [], "analysis": [], "analysis_read": [], "analysis_1job": [],
        "analysis_1job_read": [],
    }  # fmt: skip
    messages = states = 0
    for _ in range(repeats):
        seconds, messages = mcap_read_s(recordings, ordered=True)
        runs["mcap"].append(seconds)
        runs["mcap_unordered"].append(mcap_read_s(recordings, ordered=False)[0])
        for key, workers in (("analysis", jobs), ("analysis_1job", 1)):
            with tempfile.TemporaryDirectory() as out:
                started = time.perf_counter()
                result = analyze(sessions, out, jobs=workers, progress=False)
                runs[key].append(time.perf_counter() - started)
                runs[key + "_read"].append(result.read_s)
                states = result.states
    median = {key: round(statistics.median(values), 2) for key, values in runs.items()}
    return {
        "participants": len(sessions),
        "recordings": len(recordings),
        "recording_mb": round(sum(p.stat().st_size for p in recordings) / 1e6, 1),
        "messages": messages,
        "state_messages": states,
        "repeats": repeats,
        "jobs": jobs or os.cpu_count(),
        "mcap_read_s": median["mcap"],
        "mcap_read_unordered_s": median["mcap_unordered"],
        "analysis_s": median["analysis"],
        "analysis_read_s": median["analysis_read"],
        "analysis_1job_s": median["analysis_1job"],
        "analysis_1job_read_s": median["analysis_1job_read"],
        "analysis_vs_mcap_read": round(median["analysis"] / median["mcap"], 2),
        "analysis_1job_vs_mcap_read": round(median["analysis_1job"] / median["mcap"], 2),
        "analysis_vs_mcap_read_unordered": round(median["analysis"] / median["mcap_unordered"], 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sessions", help="a folder of session folders (a campaign's sessions/)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--jobs", type=int, help="processes reading recordings (default: every core)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        if args.sessions is None:
            base = Path(scratch) / "base.yaml"
            base.write_text("session: {simulated_rest_s: 1.0, simulated_familiarisation_s: 3.0}\n")
            campaign(2, Path(scratch) / "campaign", sphere_targets=1, base_config=base, progress=False)
            root = Path(scratch) / "campaign" / "sessions"
        else:
            root = Path(args.sessions)
        sessions = sorted(str(p) for p in root.iterdir() if p.is_dir())
        if not sessions:
            print(f"bench_analyze: no session folders in {root}", file=sys.stderr)
            return 2
        result = bench(sessions, args.repeats, args.jobs)
    print_figures(result, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
