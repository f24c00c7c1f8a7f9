"""``bodylink campaign --participants N --out DIR [--seed S] [--jobs J] [--sphere-targets K]``.

(and ``--config BASE``, ``--schedule paper|extended|MODE,MODE,...``, ``--mobility default|limited``,
``--target-time-limit S``: :mod:`apps.campaign.profiles`). N simulated participants (default 14),
each a whole study session on the simulated clock, in parallel on J processes (default: every core),
then ``bodylink analyze`` of their sessions into DIR (see :mod:`apps.campaign.run` for the folder's
layout). Exit status 0; 1 when a session failed; 2 for bad arguments or a folder that holds a
campaign already.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

EXIT_FAILURE = 1
EXIT_ARGUMENTS = 2


def add_parsers(commands: Any) -> None:
    """Add ``campaign`` to the ``bodylink`` sub-commands."""
    parser = commands.add_parser(
        "campaign", help="the study in silico: simulated participants' sessions, then their analysis"
    )
    parser.add_argument("--participants", type=int, default=14, help="how many (default 14, as the paper)")
    parser.add_argument("--out", required=True, help="the campaign folder (new, or without sessions/)")
    parser.add_argument("--seed", type=int, default=0, help="the campaign's seed (default 0)")
    parser.add_argument("--jobs", type=int, help="sessions run at once (default: every core)")
    parser.add_argument(
        "--sphere-targets",
        type=int,
        help="sphere points per trial: 2x targets (default: the config's, 15: the paper's 30 targets)",
    )
    parser.add_argument("--config", help="base YAML config for every participant (default: the defaults)")
    parser.add_argument(
        "--schedule",
        help="paper (the seven trials), extended (one trial of each of the five modes) or modes separated "
        "by commas (default: the config's, the paper's)",
    )
    parser.add_argument(
        "--mobility", default="default", help="the participants' mobility profile: default or limited"
    )
    parser.add_argument(
        "--target-time-limit",
        type=float,
        help="a target not validated this long is missed [s] (default: the profile's; limited: 20)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Run ``bodylink campaign``; returns the exit status."""
    from apps.analysis.questionnaire import QuestionnaireError
    from apps.analysis.recording import RecordingReadError
    from apps.campaign.profiles import ProfileError, mobility_overrides, schedule_modes
    from apps.campaign.run import CampaignError, campaign

    if args.participants < 1 or (args.jobs is not None and args.jobs < 1):
        print("bodylink: --participants and --jobs must be at least 1", file=sys.stderr)
        return EXIT_ARGUMENTS
    if args.sphere_targets is not None and args.sphere_targets < 1:
        print("bodylink: --sphere-targets must be at least 1", file=sys.stderr)
        return EXIT_ARGUMENTS
    if args.target_time_limit is not None and not 0.0 < args.target_time_limit <= 3600.0:
        print("bodylink: --target-time-limit must be in (0, 3600] s", file=sys.stderr)
        return EXIT_ARGUMENTS
    try:
        schedule = None if args.schedule is None else schedule_modes(args.schedule)
        mobility_overrides(args.mobility)
    except ProfileError as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_ARGUMENTS
    try:
        result = campaign(
            args.participants,
            args.out,
            args.seed,
            args.jobs,
            args.sphere_targets,
            args.config,
            not args.no_progress,
            schedule,
            args.mobility,
            args.target_time_limit,
        )
    except CampaignError as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_ARGUMENTS if "holds a campaign" in str(error) else EXIT_FAILURE
    except (RecordingReadError, QuestionnaireError, OSError) as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_FAILURE
    marked = sum(1 for t in result.tests if t.test == "mann-whitney-u" and t.mark)
    print(
        f"{len(result.participants)} simulated participants, {len(result.rows)} targets, "
        f"{len(result.tests)} tests ({marked} significant); analysis: read {result.read_s:.1f} s, "
        f"computed {result.compute_s:.1f} s"
    )
    print(f"report: {args.out}/report.md")
    return 0
