"""``python -m apps.bridge body|joystick [--config PATH] [--name NAME] [--rate-hz HZ]``.

The same as ``bodylink bridge``, without the rest of the command line (tests run it as a process).
SIGINT and SIGTERM stop it cleanly. Exit status as :func:`apps.bridge.publisher.run_bridge`.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType

from apps.bridge.publisher import DEFAULT_RATE_HZ, EXIT_CONFIG, SLOTS, run_bridge
from daemon.config import ConfigError, load_config


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, install the stop signals, run the bridge; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m apps.bridge", description="publish a local input adapter's samples on Zenoh"
    )
    parser.add_argument("slot", choices=SLOTS, help="which input of the config to bridge")
    parser.add_argument("--config", help="YAML config (inputs.<slot> and zenoh are used)")
    parser.add_argument("--name", default="default", help="the bridge's name in the key (default: default)")
    parser.add_argument(
        "--rate-hz", type=float, default=DEFAULT_RATE_HZ, help=f"poll rate [Hz] (default {DEFAULT_RATE_HZ:g})"
    )
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except ConfigError as error:
        print(f"bodylink bridge: invalid config\n{error}", file=sys.stderr)
        return EXIT_CONFIG
    stop_requested = False

    def request_stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stop_requested
        stop_requested = True

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, request_stop)
    return run_bridge(config, args.slot, args.name, args.rate_hz, lambda: stop_requested)


if __name__ == "__main__":
    sys.exit(main())
