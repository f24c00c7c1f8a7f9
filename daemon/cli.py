"""The ``bodylink`` command line.

    bodylink run [--config PATH] [--mode joystick|body|dual] [--clock real|sim] [--duration S]
                 [--summary PATH]
    bodylink check-config [--config PATH]
    bodylink bridge {body,joystick} [--config PATH] [--name NAME] [--rate-hz HZ]
    bodylink schema [--config PATH] [--out DIR]

Exit status: 0 on success, 2 for a bad config or bad arguments, 1 when the daemon cannot start or fails.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
import threading
from collections.abc import Coroutine
from typing import Any

import numpy as np
import yaml

from adapters.base import AdapterError
from adapters.bridge.publisher import DEFAULT_RATE_HZ
from daemon.clock import Clock, MonotonicClock, SimulatedClock
from daemon.config import Config, ConfigError, load_config
from daemon.output.zenoh_session import ZenohError
from daemon.report import summary_document, summary_table, target_line, write_summary
from daemon.runtime import StartupError
from daemon.task.trial import TargetResult

EXIT_FAILURE = 1
EXIT_CONFIG = 2


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bodylink", description="Body-to-robot virtual link teleoperation daemon"
    )
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run the daemon")
    run.add_argument("--config", help="YAML config (default: the built-in loopback config)")
    run.add_argument("--mode", choices=("joystick", "body", "dual"), help="override control.mode")
    run.add_argument(
        "--clock",
        choices=("real", "sim"),
        default="real",
        help="real: monotonic time; sim: simulated time, as fast as possible (default: real)",
    )
    run.add_argument("--duration", type=float, help="stop after this many seconds of daemon time")
    run.add_argument("--summary", help="write the trial's results as JSON to this file")
    check = commands.add_parser("check-config", help="validate a config and print the effective one")
    check.add_argument("--config", help="YAML config (default: the built-in loopback config)")
    bridge = commands.add_parser("bridge", help="run an input adapter and publish its samples on Zenoh")
    bridge.add_argument("slot", choices=("body", "joystick"), help="which input of the config to bridge")
    bridge.add_argument("--config", help="YAML config: inputs.<slot> names the adapter, zenoh the session")
    bridge.add_argument(
        "--name", default="default", help="the bridge's name: key <prefix>/input/<slot>/<name>"
    )
    bridge.add_argument("--rate-hz", type=float, default=DEFAULT_RATE_HZ, help="adapter poll rate [Hz]")
    schema = commands.add_parser("schema", help="print the JSON schema of every Zenoh message")
    schema.add_argument("--config", help="YAML config (its zenoh.prefix names the keys)")
    schema.add_argument("--out", help="write one <name>.schema.json file per message into this folder")
    return parser


def _bridge(config: Config, args: argparse.Namespace) -> int:
    from adapters.bridge.publisher import run_bridge

    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return run_bridge(config, args.slot, args.name, args.rate_hz, stop.is_set)


def _schema(config: Config, out: str | None) -> int:
    import json
    from pathlib import Path

    from protocol.schemas import message_schemas

    schemas = message_schemas(config.zenoh.prefix)
    if out is None:
        print(json.dumps(schemas, indent=2))
        return 0
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    for name, entry in schemas.items():
        (folder / f"{name}.schema.json").write_text(json.dumps(entry, indent=2) + "\n", encoding="utf-8")
        print(f"{entry['key']:<32} {folder / (name + '.schema.json')}")
    return 0


def _run_async(coroutine: Coroutine[Any, Any, Any]) -> Any:
    try:
        import uvloop
    except ImportError:  # uvloop is optional on platforms without it
        return asyncio.run(coroutine)
    return uvloop.run(coroutine)


def _check_config(config: Config) -> int:
    print(yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False), end="")
    return 0


def _run(config: Config, args: argparse.Namespace) -> int:
    from daemon.runtime import Daemon

    if args.duration is not None and args.duration <= 0:
        print("bodylink: --duration must be > 0", file=sys.stderr)
        return EXIT_CONFIG
    clock: Clock = SimulatedClock() if args.clock == "sim" else MonotonicClock(config.loop.spin_s)
    interactive = sys.stdout.isatty()
    status_every_s = 1.0 if interactive else 5.0
    with Daemon(config, clock) as daemon:
        pipeline = daemon.pipeline
        total = 2 * config.task.sphere_targets

        def reached(result: TargetResult) -> None:
            print(("\r" if interactive else "") + target_line(result, total), flush=True)

        pipeline.on_target_reached.append(reached)
        started_s = clock.now()
        next_status_s = [started_s]

        def status(now_s: float) -> None:
            if now_s < next_status_s[0]:
                return
            next_status_s[0] = now_s + status_every_s
            elapsed_s = now_s - started_s
            print(_status_line(daemon, elapsed_s), end="\r" if interactive else "\n", flush=True)

        async def main() -> None:
            loop = asyncio.get_running_loop()
            for signum in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(signum, daemon.request_stop)
            await daemon.run(args.duration, until_trial_done=args.clock == "sim", on_tick=status)

        _run_async(main())
        if interactive:
            print()
        results = (
            [] if pipeline.trial is None else pipeline.trial.results + pipeline.trial.unreached(clock.now())
        )
        print(summary_table(pipeline.mode, results))
        stats = daemon.stats
        run_time_s = clock.now() - started_s
        print(f"ticks {stats.ticks}, missed ticks {stats.missed_ticks}, run time {run_time_s:.1f} s")
        if args.summary:
            extra = {
                "clock": args.clock,
                "ticks": stats.ticks,
                "missed_ticks": stats.missed_ticks,
                "seed": config.simulated_operator.seed,
            }
            write_summary(args.summary, summary_document(pipeline.mode, config.robot.model, results, extra))
    return 0


def _status_line(daemon: Any, elapsed_s: float) -> str:
    state = daemon.pipeline.last_state
    if state is None:
        return f"[{elapsed_s:8.1f} s] starting"
    target = "no target"
    if state.target is not None:
        distance = np.linalg.norm(
            np.subtract(state.effector_position_in_world, state.target.position_in_world)
        )
        total = 2 * daemon.config.task.sphere_targets
        target = f"target {state.target.index + 1}/{total} at {100 * distance:5.1f} cm"
    reasons = f" ({', '.join(state.reasons)})" if state.reasons else ""
    return (
        f"[{elapsed_s:8.1f} s] {state.mode:<8} {state.status:<8} {target}  "
        f"ticks {daemon.stats.ticks} missed {daemon.stats.missed_ticks}{reasons}"
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``bodylink`` console script."""
    args = _parser().parse_args(argv)
    try:
        config = load_config(args.config)
        if getattr(args, "mode", None):
            config = config.model_copy(
                update={"control": config.control.model_copy(update={"mode": args.mode})}
            )
    except ConfigError as error:
        print(f"bodylink: invalid config\n{error}", file=sys.stderr)
        return EXIT_CONFIG
    if args.command == "check-config":
        return _check_config(config)
    if args.command == "bridge":
        return _bridge(config, args)
    if args.command == "schema":
        return _schema(config, args.out)
    try:
        return _run(config, args)
    except (AdapterError, ZenohError, StartupError, ValueError) as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
