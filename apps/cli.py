"""The ``bodylink`` command line.

    bodylink run [--config PATH] [--mode joystick|body|dual|mixed|bubble] [--clock real|sim] [--duration S]
                 [--summary PATH]
    bodylink check-config [--config PATH]
    bodylink bridge {body,joystick} [--config PATH] [--name NAME] [--rate-hz HZ]
    bodylink schema [--config PATH] [--out DIR]
    bodylink record-info PATH [--repair [--out OUT | --in-place]]
    bodylink arm | disarm | stop | reattach | status [--config PATH] [--timeout S]
    bodylink mode {joystick,body,dual,mixed,bubble} [--config PATH] [--timeout S]
    bodylink check-joystick [--config PATH] [--timeout S] [--participant-at X Y Z]
    bodylink calibrate --backend loopback --out FILE [--config PATH] [--poses N] [--noise-m S] ...

``run`` starts disarmed; the operator arms it (``bodylink arm``, a configured joystick button, or
the simulated participant of the loopback backend). SIGTERM or SIGINT gives a controlled stop, then
a clean exit with status 0; a second signal stops the robot at once.

Exit status: 0 on success, 2 for a bad config or bad arguments, 1 when the daemon cannot start or fails
(for the operator commands: 1 when the daemon refused or did not answer).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys
import threading
from collections.abc import Coroutine
from typing import Any

import numpy as np
import yaml

from adapters.base import AdapterError
from apps.bridge.publisher import DEFAULT_RATE_HZ
from common.vocabulary import MODES
from daemon.clock import Clock, MonotonicClock, SimulatedClock
from daemon.config import Config, ConfigError, load_config
from daemon.report.zenoh_session import ZenohError
from daemon.runtime import StartupError
from daemon.task.summary import summary_document, summary_table, target_line, write_summary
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
    run.add_argument("--mode", choices=MODES, help="override control.mode")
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
    info = commands.add_parser(
        "record-info", help="summarise a recording: messages, time span, damage; --repair a killed one"
    )
    info.add_argument("path", help="the .mcap file")
    info.add_argument(
        "--repair",
        action="store_true",
        help="write a complete MCAP file of every message readable before the first damaged record",
    )
    repaired = info.add_mutually_exclusive_group()
    repaired.add_argument("--out", help="the repaired file (default: PATH.repaired.mcap); never replaced")
    repaired.add_argument(
        "--in-place", action="store_true", help="replace PATH by its repair (a temporary file, then a rename)"
    )
    from apps.session_cli import add_parsers as add_session_parsers
    from daemon.replay.cli import add_parser as add_replay_parser

    add_replay_parser(commands)
    add_session_parsers(commands)
    from apps.calibrate import add_parser as add_calibrate_parser
    from apps.commands.cli import add_parsers

    add_calibrate_parser(commands)
    from apps.range_calibrate import add_parser as add_range_calibrate_parser

    add_range_calibrate_parser(commands)
    add_parsers(commands)
    from apps.analysis.cli import add_parsers as add_analysis_parsers
    from apps.campaign.cli import add_parsers as add_campaign_parsers

    add_analysis_parsers(commands)
    add_campaign_parsers(commands)
    from apps.view.cli import add_parser as add_view_parser

    add_view_parser(commands)
    return parser


def _setup_logging(level: int = logging.INFO) -> None:
    """Log to stderr (journald under systemd, which stamps lines itself); on a fatal signal (systemd's
    watchdog sends SIGABRT) every thread's stack goes there too."""
    import contextlib
    import faulthandler
    import io

    # stderr may not be a real file (captured in tests): then there is no fault handler.
    with contextlib.suppress(io.UnsupportedOperation, ValueError):
        faulthandler.enable()
    under_journald = "JOURNAL_STREAM" in os.environ
    logging.basicConfig(
        level=level,
        stream=sys.stderr,
        format="%(levelname)s %(name)s: %(message)s"
        if under_journald
        else "%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def _bridge(config: Config, args: argparse.Namespace) -> int:
    from apps.bridge.publisher import run_bridge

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


def _run(config: Config, args: argparse.Namespace, restore_signals: bool) -> int:
    previous = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run_daemon(config, args)
    finally:
        if restore_signals:  # called as a function (tests): leave the process as it was
            for signum, handler in previous.items():
                signal.signal(signum, handler)


def _run_daemon(config: Config, args: argparse.Namespace) -> int:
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

        def on_signal(signum: int, frame: object) -> None:
            daemon.request_stop(signal.Signals(signum).name)

        # Process-wide handlers, not the event loop's: those go when the loop closes, and a signal
        # in the teardown after it would then kill the process half-way through closing.
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, on_signal)

        async def main() -> None:
            await daemon.run(args.duration, until_trial_done=args.clock == "sim", on_tick=status)

        _run_async(main())
        # The arm is stopped. A signal during the teardown (summary, closing the adapters and the
        # recording, the interpreter's own exit) must not cut it short: from here on it is ignored
        # (SIG_IGN, which Python keeps through its finalisation; systemd's SIGKILL after
        # TimeoutStopSec remains the last resort).
        logging.getLogger("bodylink.daemon").info("loop ended; closing (further signals are ignored)")
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)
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


def _record_info(args: argparse.Namespace) -> int:
    """Describe a recording (0 if complete, else 1), or repair it (0 once a complete file exists)."""
    from daemon.record import RepairError, describe, describe_repair, read_recording, repair_recording

    if not args.repair:
        if args.out is not None or args.in_place:
            print("bodylink: --out and --in-place go with --repair", file=sys.stderr)
            return EXIT_CONFIG
        recording = read_recording(args.path, decode=False)
        print(describe(args.path, recording))
        return 0 if recording.complete else EXIT_FAILURE
    try:
        result = repair_recording(args.path, args.out, in_place=args.in_place)
    except RepairError as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_FAILURE
    print(describe_repair(result))
    return 0


def main(argv: list[str] | None = None, restore_signals: bool = True) -> int:
    """Run one ``bodylink`` command and return its exit status.

    Args:
        argv: the arguments (``sys.argv[1:]`` if None).
        restore_signals: after ``run``, put back the SIGINT/SIGTERM handlers found at the start (a
            caller in the same process, such as a test); the console script keeps them ignored.
    """
    args = _parser().parse_args(argv)
    if args.command == "record-info":
        return _record_info(args)
    if args.command in ("analyze", "campaign"):  # recordings in, results out: no daemon config
        from apps.analysis.cli import run as run_analysis
        from apps.campaign.cli import run as run_campaign

        return run_analysis(args) if args.command == "analyze" else run_campaign(args)
    if args.command == "view":  # loads its own config (live), or the recording's
        from apps.view.cli import run as run_view

        return run_view(args)
    if args.command == "replay":  # the recording holds its own configuration
        from daemon.replay.cli import run as run_replay

        # The replayed run's own status log is the recorded run's again: only warnings and errors.
        _setup_logging(logging.WARNING)
        return run_replay(args)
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
    if args.command == "range-calibrate":
        from apps.range_calibrate import run as run_range_calibrate

        return run_range_calibrate(config, args)
    if args.command == "calibrate":
        from apps.calibrate import run as run_calibrate

        return run_calibrate(config, args)
    if args.command == "session":
        from apps.session_cli import run as run_session

        _setup_logging()
        return run_session(config, args, restore_signals)
    if args.command != "run":
        from apps.commands.cli import run as run_command

        return run_command(config, args)
    _setup_logging()
    try:
        return _run(config, args, restore_signals)
    except (AdapterError, ZenohError, StartupError, ValueError) as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_FAILURE


def entry() -> None:
    """The ``bodylink`` console script: like :func:`main`, but a signal that arrives after the
    daemon has stopped, while the process exits, stays ignored (the exit status stays 0)."""
    sys.exit(main(restore_signals=False))


if __name__ == "__main__":
    entry()
