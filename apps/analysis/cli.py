"""``bodylink analyze PATH... --out DIR [--questionnaires FILE] [--jobs J]``.

PATH is a session folder or a recording (several allowed). Writes into DIR: ``targets.csv``,
``trials.csv``, ``curves.csv``, ``tests.csv``, the figures (PNG and PDF) and ``report.md``.
Exit status 0; 2 when a PATH or the questionnaire file cannot be read (the message names the file,
and for the questionnaires the line and the field).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

EXIT_INPUT = 2


def add_parsers(commands: Any) -> None:
    """Add ``analyze`` to the ``bodylink`` sub-commands."""
    parser = commands.add_parser(
        "analyze", help="the paper's metrics, statistics, figures and report from session recordings"
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="a session folder or a recording (.mcap)")
    parser.add_argument("--out", required=True, help="folder for the CSV files, figures and report")
    parser.add_argument(
        "--questionnaires", help="the questionnaire CSV file (format: apps/analysis/questionnaire.py)"
    )
    parser.add_argument("--jobs", type=int, help="processes reading recordings (default: every core)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run ``bodylink analyze``; returns the exit status."""
    from apps.analysis.analyze import analyze
    from apps.analysis.questionnaire import QuestionnaireError
    from apps.analysis.recording import RecordingReadError

    if args.jobs is not None and args.jobs < 1:
        print("bodylink: --jobs must be at least 1", file=sys.stderr)
        return EXIT_INPUT
    try:
        result = analyze(args.paths, args.out, args.questionnaires, args.jobs, not args.no_progress)
    except (RecordingReadError, QuestionnaireError) as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_INPUT
    marked = sum(1 for t in result.tests if t.test == "mann-whitney-u" and t.mark)
    print(
        f"{len(result.participants)} participants, {len(result.rows)} targets, {len(result.tests)} tests "
        f"({marked} significant); read in {result.read_s:.1f} s, computed in {result.compute_s:.1f} s"
    )
    print(f"report: {args.out}/report.md")
    return 0
